"""The PPO loop: collect a rollout, compute GAE, update, and apply Algorithm 1, once per iteration.

A base module is the special case of a compensate module with no previous action and w = 1. To
train attribute i, the earlier modules run frozen as a cascade (the *prefix*) that gives a_{i-1};
the new module's output is added with the ramped weight w_i, and its reward is the task's
(R_0 + ... + R_i) minus ``action_penalty * ||a^c_i||^2``.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from calnet_core.cascade import Cascade
from calnet_core.config import TrainConfig
from calnet_core.curriculum import Curriculum
from calnet_core.env import BatchEnv
from calnet_core.module import PolicyModule
from calnet_core.nets import gaussian_log_prob
from calnet_core.perturbation import PrevActionPerturbation
from calnet_core.ppo import Rollout, compute_gae, learning_rate_at, ppo_update, ramp
from calnet_core.sources import FlatSource, GymSource


@dataclass
class Episodes:
    """Per-environment running sums, and the episodes that finished this iteration."""

    num_envs: int
    returns: np.ndarray = field(init=False)
    lengths: np.ndarray = field(init=False)
    success: np.ndarray = field(init=False)
    violated: dict[str, np.ndarray] = field(init=False)
    done: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.returns = np.zeros(self.num_envs)
        self.lengths = np.zeros(self.num_envs, dtype=np.int64)
        self.success = np.zeros(self.num_envs, dtype=bool)
        self.violated = {}

    def add(self, reward: np.ndarray, ended: np.ndarray, info: dict[str, Any]) -> None:
        self.returns += reward
        self.lengths += 1
        if "success" in info:
            self.success |= info["success"]
        for inst, flag in info.get("violation", {}).items():
            self.violated.setdefault(inst, np.zeros(self.num_envs, dtype=bool))
            self.violated[inst] |= flag
        for i in np.flatnonzero(ended):
            self.done.append({"return": float(self.returns[i]), "length": int(self.lengths[i]),
                              "success": bool(self.success[i]),
                              "violation": {k: bool(v[i]) for k, v in self.violated.items()}})
        self.returns[ended] = 0.0
        self.lengths[ended] = 0
        self.success[ended] = False
        for v in self.violated.values():
            v[ended] = False

    def take(self) -> list[dict[str, Any]]:
        out, self.done = self.done, []
        return out


def summarize(episodes: list[dict[str, Any]]) -> dict[str, float]:
    if not episodes:
        return {"episodes": 0}
    out: dict[str, float] = {"episodes": len(episodes),
                             "episode_return": float(np.mean([e["return"] for e in episodes])),
                             "episode_length": float(np.mean([e["length"] for e in episodes])),
                             "success_rate": float(np.mean([e["success"] for e in episodes]))}
    for inst in episodes[0]["violation"]:
        out[f"violation_rate/{inst}"] = float(np.mean([e["violation"].get(inst, False) for e in episodes]))
    return out



class RunLog:
    """metrics.jsonl as the run goes (so a crash keeps what was done), metrics.csv at the end."""

    def __init__(self, run_dir: Path | None):
        self.run_dir = run_dir
        self.rows: list[dict[str, Any]] = []
        self._file = None
        if run_dir is not None:
            run_dir.mkdir(parents=True, exist_ok=True)
            self._file = (run_dir / "metrics.jsonl").open("w")

    def write(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        if self._file is not None:
            self._file.write(json.dumps(row) + "\n")
            self._file.flush()

    def close(self) -> None:
        if self._file is None or self.run_dir is None:
            return
        self._file.close()
        keys: list[str] = []
        for row in self.rows:
            keys += [k for k in row if k not in keys]
        with (self.run_dir / "metrics.csv").open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=keys)
            writer.writeheader()
            writer.writerows(self.rows)


ProgressHook = Callable[[dict[str, Any]], None]


@contextmanager
def rich_progress(total: int, description: str, enabled: bool = True) -> Iterator[ProgressHook]:
    """A rich progress bar over environment steps, showing the level and the success rate."""
    if not enabled:
        yield lambda row: None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.fields[status]}"), TimeElapsedColumn(), transient=False) as bar:
        task = bar.add_task(description, total=total, status="")

        def hook(row: dict[str, Any]) -> None:
            status = f"level {row['random_level']:.2f}"
            if "success_rate" in row:
                status += f"  success {row['success_rate']:.0%}"
            if "episode_return" in row:
                status += f"  return {row['episode_return']:.2f}"
            if row.get("weight", 1.0) < 1.0:
                status += f"  w {row['weight']:.2f}"
            bar.update(task, completed=min(row["steps"], total), status=status)

        yield hook


def seed_everything(seed: int, torch_threads: int) -> None:
    """Seed torch's global generator (network initialization) and set its thread count."""
    torch.manual_seed(seed)
    torch.set_num_threads(torch_threads)


def value_obs(obs: dict[str, np.ndarray], instances: list[str]) -> torch.Tensor:
    return torch.as_tensor(np.concatenate([obs[i] for i in instances], axis=1))


def run_ppo(env: BatchEnv | GymSource | FlatSource, module: PolicyModule, config: TrainConfig, *,
            prefix: Cascade | None = None, weight_fixed: float | None = None,
            log: RunLog | None = None, progress: ProgressHook | None = None,
            checkpoint: Callable[[int], None] | None = None) -> Curriculum:
    """Train ``module`` (bound to ``module.meta.instance``) on ``env`` until the curriculum is done
    or the step budget is spent. ``prefix`` (frozen) gives a_{i-1}; the module's weight ramps
    unless ``weight_fixed`` is given."""
    ppo, comp = config.ppo, config.compensate
    generator = torch.Generator().manual_seed(config.seed)  # action noise and minibatch order
    meta = module.meta
    instance, value_instances = meta.instance, meta.value_inputs
    compensate = meta.kind == "compensate"
    curriculum = Curriculum(config.curriculum)
    env.set_random_level(curriculum.level, config.curriculum.init_mode)
    module.train()
    module.requires_grad_(True)
    params = [*module.policy.parameters(), *module.value.parameters()]
    optimizer = torch.optim.Adam(params, lr=ppo.learning_rate, eps=1e-5, fused=True)  # fused: fewer small CPU ops
    n, steps_per_iter = ppo.num_envs, ppo.batch_size
    episodes = Episodes(n)
    obs = env.reset(seed=config.seed)[0] if isinstance(env, BatchEnv) else env.reset(seed=config.seed)
    steps, iteration, start = 0, 0, time.perf_counter()
    weight = weight_fixed if weight_fixed is not None else 1.0
    perturb = PrevActionPerturbation(comp, n, meta.action_size, config.seed) if prefix is not None else None
    if perturb is not None and not perturb.enabled:
        perturb = None

    chain = comp.prev_noise_mode == "chain"

    def previous(o: dict[str, np.ndarray], rows: np.ndarray | None = None) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """a_{i-1} as the module sees it, and as the robot gets it (they differ in 'input' mode)."""
        if prefix is None:
            return None, None
        prev = prefix.act(o)
        if perturb is None:
            return prev, prev
        seen = perturb.apply(prev, rows)
        return seen, seen if chain else prev

    def inputs(o: dict[str, np.ndarray], update: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        s, vs = torch.as_tensor(o[instance]), value_obs(o, value_instances)
        if update and ppo.normalize_obs:
            module.obs_norm.update(s)
            module.value_norm.update(vs)
        seen, prev = previous(o)
        return module.policy_input(s, seen), module.value_input(vs, seen), prev

    while steps < config.total_steps:
        lr = learning_rate_at(ppo, steps, config.total_steps)
        for group in optimizer.param_groups:
            group["lr"] = lr
        if compensate and weight_fixed is None:
            weight = ramp(comp.weight_init, steps, comp.weight_ramp_steps)
        penalty = comp.action_penalty
        if comp.action_penalty_end is not None:
            penalty += (comp.action_penalty_end - comp.action_penalty) * min(1.0, steps / config.total_steps)
        rollout = Rollout.empty(ppo.rollout_steps, n, meta.policy_input_size, module.value_input_width, meta.action_size)
        rollout_start = time.perf_counter()
        with torch.no_grad():
            for t in range(ppo.rollout_steps):
                p_in, v_in, prev = inputs(obs, update=True)
                mean = module.policy(p_in)
                out = mean + module.policy.log_std.exp() * torch.randn(mean.shape, generator=generator)
                action = out if prev is None else prev + weight * out
                obs, reward, terminated, truncated, info = env.step(action.clamp(-1.0, 1.0).numpy().astype(np.float64))
                ended = terminated | truncated
                episodes.add(reward, ended, info)
                train_reward = torch.as_tensor(reward, dtype=torch.float32)
                if compensate:
                    scale = weight if comp.penalty_on == "weighted" else 1.0
                    train_reward -= penalty * (scale * out).square().sum(-1)
                cut = np.flatnonzero(truncated & ~terminated)
                if len(cut):  # time limit: the episode did not end, so bootstrap V(final_obs)
                    final = {k: v[cut] for k, v in info["final_obs"].items()}
                    f_prev = previous(final, cut)[0]
                    f_v = module.value(module.value_input(value_obs(final, value_instances), f_prev))
                    train_reward[cut] += ppo.gamma * f_v
                rollout.policy_in[t], rollout.value_in[t], rollout.actions[t] = p_in, v_in, out
                rollout.log_probs[t] = gaussian_log_prob(mean, module.policy.log_std, out)
                rollout.values[t] = module.value(v_in)
                rollout.rewards[t] = train_reward
                rollout.dones[t] = torch.as_tensor(ended, dtype=torch.float32)
                if perturb is not None:
                    perturb.step()
                    perturb.new_episodes(np.flatnonzero(ended))
            _, last_v_in, _ = inputs(obs, update=False)
            last_values = module.value(last_v_in)
            advantages, returns = compute_gae(rollout.rewards, rollout.values, rollout.dones, last_values,
                                              ppo.gamma, ppo.gae_lambda)
        update_start = time.perf_counter()
        stats = ppo_update(module.policy, module.value, optimizer, rollout, advantages, returns, ppo, generator,
                           gate_sparsity=comp.gate_sparsity if compensate else 0.0,
                           output_l2=comp.output_l2 if compensate else 0.0)
        steps += steps_per_iter
        iteration += 1
        finished = episodes.take()
        level_before = curriculum.level
        raised = curriculum.update([float(e[config.curriculum.metric]) for e in finished])  # "return" or "success"
        if raised:
            env.set_random_level(curriculum.level)
        now = time.perf_counter()
        row: dict[str, Any] = {"iteration": iteration, "steps": steps, "time": round(now - start, 3),
                               "random_level": level_before, "level_raised": raised, "action_penalty": penalty,
                               "queue_average": curriculum.queue_average(), "weight": weight,
                               "learning_rate": lr, "std": float(module.policy.log_std.detach().exp().mean()),
                               "fps": round(steps_per_iter / (now - rollout_start)),
                               "rollout_seconds": round(update_start - rollout_start, 4),
                               "update_seconds": round(now - update_start, 4)}
        row.update(summarize(finished))
        row.update(stats)
        if log is not None:
            log.write(row)
        if progress is not None:
            progress(row)
        if checkpoint is not None and config.checkpoint_every and iteration % config.checkpoint_every == 0:
            meta.steps, meta.iterations, meta.random_level, meta.weight = steps, iteration, curriculum.level, weight
            checkpoint(iteration)
        weight_done = not compensate or weight_fixed is not None or weight >= 1.0
        # without a curriculum the budget is the only end; with one, its terminal level (and hold)
        if config.curriculum.enabled and curriculum.finished and weight_done and steps >= config.min_steps:
            break
    module.eval()
    module.requires_grad_(False)
    meta.steps, meta.iterations, meta.random_level, meta.weight = steps, iteration, curriculum.level, weight
    meta.init_mode, meta.seed = config.curriculum.init_mode, config.seed
    return curriculum

