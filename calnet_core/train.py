"""Training: the PPO loop with Algorithm 1's curriculum, for base and compensate modules alike.

A base module is the special case of a compensate module with no previous action and w = 1. To
train attribute i, the earlier modules run frozen as a cascade (the *prefix*) that gives a_{i-1};
the new module's output is added with the ramped weight w_i, and its reward is the task's
(R_0 + ... + R_i) minus ``action_penalty * ||a^c_i||^2``.

Entry points: :func:`train_base`, :func:`train_attribute`, :func:`train_gym` (plain PPO on any
Gymnasium id), :func:`finetune`. Each writes a run folder when given one: ``config.toml``,
``metrics.jsonl`` and ``metrics.csv`` (one row per iteration), ``checkpoints/`` and the final
``module.safetensors`` (plus ``cascade.safetensors`` for attribute modules).
"""

from __future__ import annotations

import copy
import csv
import json
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import tomli_w
import tomllib
import torch
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from calnet_core.cascade import Binding, Cascade, load_cascade, validate
from calnet_core.compose import compose
from calnet_core.curriculum import Curriculum, CurriculumConfig
from calnet_core.env import BatchEnv
from calnet_core.errors import ConfigError, IncompatibleError, one_line_validation
from calnet_core.module import ModuleMeta, PolicyModule, ProviderInfo
from calnet_core.nets import NetConfig, RunningNorm, ValueNet, gaussian_log_prob
from calnet_core.ppo import PPOConfig, Rollout, compute_gae, learning_rate_at, ppo_update, ramp
from calnet_core.registry import Registry, get_registry
from calnet_core.task import AttributeSpec, TaskSpec

TrainKind = Literal["base", "attribute", "ppo", "finetune"]


class CompensateConfig(BaseModel):
    """How a compensate module joins the cascade."""

    model_config = ConfigDict(extra="forbid")
    sees_prev_action: bool = Field(True, description="feed a_{i-1} to the compensate network (the paper); False: s_i only")
    weight_init: float = Field(0.1, ge=0, le=1, description="w_i at the start of training")
    weight_ramp_steps: int = Field(300_000, ge=0, description="environment steps over which w_i rises linearly to 1")
    action_penalty: float = Field(0.01, ge=0, description="c in the reward term -c ||a^c_i||^2")


class TrainConfig(BaseModel):
    """One training run. Read from TOML; any field can be overridden from the command line."""

    model_config = ConfigDict(extra="forbid")
    task: TaskSpec | None = Field(None, description="base: the task to train on; attribute: taken from --on plus `attribute`")
    attribute: AttributeSpec | None = Field(None, description="attribute training: the attribute instance to add")
    env_id: str | None = Field(None, description="plain PPO: a Gymnasium id")
    total_steps: int = Field(3_000_000, gt=0, description="environment-step budget; training stops here at the latest")
    min_steps: int = Field(0, ge=0, description="do not stop before this many steps even if the curriculum is done")
    seed: int = 0
    nthread: int = Field(1, ge=0, description="threads for mujoco.batch (0: all cores)")
    torch_threads: int = Field(1, gt=0, description="torch threads; 1 is fastest for small MLPs on few cores")
    net: NetConfig = Field(default_factory=NetConfig)
    ppo: PPOConfig = Field(default_factory=PPOConfig)
    curriculum: CurriculumConfig = Field(default_factory=CurriculumConfig)
    compensate: CompensateConfig = Field(default_factory=CompensateConfig)
    value_sees: Literal["task", "module"] = Field(
        "task", description="'task': the value network sees every instance's state (it is not part of the cascade); 'module': s_i only")
    checkpoint_every: int = Field(50, ge=0, description="save a checkpoint every this many iterations (0: never)")

    # --- files ---------------------------------------------------------------------------
    def to_toml(self) -> str:
        return tomli_w.dumps(self.model_dump(mode="json", exclude_none=True))

    @classmethod
    def load(cls, path: str | Path | None, overrides: list[str] | None = None,
             defaults: dict[str, Any] | None = None) -> TrainConfig:
        """Defaults, then the TOML file, then ``key.sub=value`` overrides, validated together."""
        data: dict[str, Any] = copy.deepcopy(defaults or {})
        where = "training config"
        if path is not None:
            path = Path(path)
            where = f"config {path}"
            try:
                loaded = tomllib.loads(path.read_text())
            except OSError as exc:
                raise ConfigError(f"cannot read config file {path}: {exc.strerror or exc}") from exc
            except tomllib.TOMLDecodeError as exc:
                raise ConfigError(f"config file {path} is not valid TOML: {exc}") from exc
            deep_update(data, loaded)
        for item in overrides or []:
            key, sep, raw = item.partition("=")
            if not sep or not key.strip():
                raise ConfigError(f"an override is KEY=VALUE, e.g. ppo.learning_rate=1e-3; found {item!r}")
            set_path(data, key.strip(), parse_value(raw.strip()))
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise ConfigError(one_line_validation(where, exc)) from exc


def deep_update(target: dict[str, Any], source: dict[str, Any]) -> None:
    for k, v in source.items():
        if isinstance(v, dict) and isinstance(target.get(k), dict):
            deep_update(target[k], v)
        else:
            target[k] = v


def set_path(data: dict[str, Any], dotted: str, value: Any) -> None:
    *parents, last = dotted.split(".")
    node = data
    for p in parents:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(f"override {dotted!r}: {p!r} is a value, not a section")
    node[last] = value


def parse_value(raw: str) -> Any:
    """A TOML value (1e-3, true, [64, 64], "text"), or the raw text when it is not one."""
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def default_base_task(robot: str = "ball2d", control: str = "position") -> TaskSpec:
    """Reaching with potential-based distance shaping, which keeps the sparse task's optimum."""
    return TaskSpec.from_dict({"robot": robot, "control": control,
                               "attributes": [{"name": "reaching", "params": {"shaping": 2.0}}]})


def defaults_for(kind: TrainKind) -> dict[str, Any]:
    """Defaults that differ by what is trained (TOML and overrides apply on top)."""
    if kind == "attribute":
        # The base already reaches from anywhere: start the curriculum wide, explore gently.
        return {"net": {"init_log_std": -1.0}, "curriculum": {"initial_level": 0.3},
                "total_steps": 3_000_000}
    if kind == "finetune":
        return {"net": {"init_log_std": -1.5}, "curriculum": {"enabled": False, "hold_iterations": 0},
                "total_steps": 500_000, "ppo": {"learning_rate": 1e-4}}
    if kind == "ppo":
        return {"curriculum": {"enabled": False, "hold_iterations": 0}, "total_steps": 1_000_000,
                "ppo": {"num_envs": 16, "rollout_steps": 128, "minibatch_size": 256}}
    return {}


# --- environments the loop can step ---------------------------------------------------------
class GymSource:
    """A Gymnasium vector env (same-step autoreset) seen the way the loop sees a BatchEnv:
    observations are a dict with one key, ``obs``, and actions in [-1, 1] are mapped to the bounds."""

    def __init__(self, env_id: str, num_envs: int, seed: int):
        try:
            self.env = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="sync",
                                    vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP})
        except gym.error.Error as exc:
            raise ConfigError(f"cannot make Gymnasium env {env_id!r}: {exc}") from exc
        space = self.env.single_action_space
        obs_space = self.env.single_observation_space
        if not isinstance(space, gym.spaces.Box) or not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
            raise IncompatibleError(f"calnet's PPO expects a Box observation (flat) and a Box action space; "
                                    f"{env_id} has {obs_space} and {space}")
        self.low, self.high = space.low.astype(np.float64), space.high.astype(np.float64)
        self.num_envs, self.seed = num_envs, seed
        self.ids = ["obs"]
        self.obs_size = int(obs_space.shape[0])
        self.action_size = int(space.shape[0])

    def reset(self, seed: int) -> dict[str, np.ndarray]:
        obs, _ = self.env.reset(seed=seed)
        return {"obs": obs.astype(np.float32)}

    def step(self, action: np.ndarray):
        scaled = self.low + (action + 1.0) * 0.5 * (self.high - self.low)
        obs, reward, terminated, truncated, info = self.env.step(scaled)
        if "final_obs" in info:
            mask = info["_final_obs"]
            final = np.zeros_like(obs, dtype=np.float32)
            for i in np.flatnonzero(mask):
                final[i] = info["final_obs"][i]
            info = {"final_obs": {"obs": final}, "_final_obs": mask}
        else:
            info = {}
        return {"obs": obs.astype(np.float32)}, reward, terminated, truncated, info

    def set_random_level(self, level: float, init_mode: str | None = None) -> None:
        pass

    def close(self) -> None:
        self.env.close()


class FlatSource:
    """A calnet task seen whole, for the paper's baseline: one policy on one observation, every
    instance's state concatenated (``all``), trained from scratch with or without curriculum."""

    def __init__(self, env: BatchEnv):
        self.env = env
        self.num_envs = env.num_envs
        self.ids = ["all"]
        self.state_fields = [(f"{i}.{f.name}", f.size) for i in env.ids for f in env.state_fields[i]]

    def _flat(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {"all": np.concatenate([obs[i] for i in self.env.ids], axis=1)}

    def reset(self, seed: int) -> dict[str, np.ndarray]:
        return self._flat(self.env.reset(seed=seed)[0])

    def step(self, action: np.ndarray):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if "final_obs" in info:
            info = {**info, "final_obs": self._flat(info["final_obs"])}
        return self._flat(obs), reward, terminated, truncated, info

    def set_random_level(self, level: float, init_mode: str | None = None) -> None:
        self.env.set_random_level(level, init_mode)  # type: ignore[arg-type]

    def close(self) -> None:
        self.env.close()


# --- the loop ------------------------------------------------------------------------------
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


@dataclass
class TrainResult:
    module: PolicyModule
    cascade: Cascade | None
    metrics: list[dict[str, Any]]
    run_dir: Path | None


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
    value_size = meta.value_input_size + (meta.action_size if meta.sees_prev_action else 0)
    episodes = Episodes(n)
    obs = env.reset(seed=config.seed)[0] if isinstance(env, BatchEnv) else env.reset(seed=config.seed)
    steps, iteration, start = 0, 0, time.perf_counter()
    weight = weight_fixed if weight_fixed is not None else 1.0

    def inputs(o: dict[str, np.ndarray], update: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        s, vs = torch.as_tensor(o[instance]), value_obs(o, value_instances)
        if update and ppo.normalize_obs:
            module.obs_norm.update(s)
            module.value_norm.update(vs)
        prev = prefix.act(o) if prefix is not None else None
        return module.policy_input(s, prev), module.value_input(vs, prev), prev

    while steps < config.total_steps:
        lr = learning_rate_at(ppo, steps, config.total_steps)
        for group in optimizer.param_groups:
            group["lr"] = lr
        if compensate and weight_fixed is None:
            weight = ramp(comp.weight_init, steps, comp.weight_ramp_steps)
        rollout = Rollout.empty(ppo.rollout_steps, n, meta.policy_input_size, value_size, meta.action_size)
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
                    train_reward -= comp.action_penalty * out.square().sum(-1)
                cut = np.flatnonzero(truncated & ~terminated)
                if len(cut):  # time limit: the episode did not end, so bootstrap V(final_obs)
                    final = {k: v[cut] for k, v in info["final_obs"].items()}
                    f_prev = prefix.act(final) if prefix is not None else None
                    f_v = module.value(module.value_input(value_obs(final, value_instances), f_prev))
                    train_reward[cut] += ppo.gamma * f_v
                rollout.policy_in[t], rollout.value_in[t], rollout.actions[t] = p_in, v_in, out
                rollout.log_probs[t] = gaussian_log_prob(mean, module.policy.log_std, out)
                rollout.values[t] = module.value(v_in)
                rollout.rewards[t] = train_reward
                rollout.dones[t] = torch.as_tensor(ended, dtype=torch.float32)
            _, last_v_in, _ = inputs(obs, update=False)
            last_values = module.value(last_v_in)
            advantages, returns = compute_gae(rollout.rewards, rollout.values, rollout.dones, last_values,
                                              ppo.gamma, ppo.gae_lambda)
        update_start = time.perf_counter()
        stats = ppo_update(module.policy, module.value, optimizer, rollout, advantages, returns, ppo, generator)
        steps += steps_per_iter
        iteration += 1
        finished = episodes.take()
        level_before = curriculum.level
        metric = "success" if config.curriculum.metric == "success" else "return"
        raised = curriculum.update([float(e[metric]) for e in finished])
        if raised:
            env.set_random_level(curriculum.level)
        now = time.perf_counter()
        row: dict[str, Any] = {"iteration": iteration, "steps": steps, "time": round(now - start, 3),
                               "random_level": level_before, "level_raised": raised,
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


# --- entry points ----------------------------------------------------------------------------
def _provider(registry: Registry, kind: str, name: str) -> ProviderInfo | None:
    table = registry.robots if kind == "robot" else registry.attributes
    entry = table.get(name)
    return None if entry is None else ProviderInfo(**entry.provider.__dict__)


def new_module(env: BatchEnv, instance: str, kind: str, config: TrainConfig, registry: Registry) -> PolicyModule:
    """A fresh module for ``instance`` of ``env``'s task, its metadata filled in from the task."""
    attribute = next(a for a in env.attributes if a.instance == instance)
    value_inputs = env.ids if config.value_sees == "task" else [instance]
    meta = ModuleMeta(
        kind=kind, robot=env.spec.robot, control=env.spec.control, attribute=attribute.name,
        attribute_params=attribute.params.model_dump(mode="json"), instance=instance,
        state_fields=[(f.name, f.size) for f in env.state_fields[instance]], action_size=env.robot.nu,
        sees_prev_action=kind == "compensate" and config.compensate.sees_prev_action, net=config.net,
        value_inputs=value_inputs,
        value_input_size=sum(env.observation_spaces[i].shape[0] for i in value_inputs),
        task=env.spec.to_dict(), train_config=config.model_dump(mode="json", exclude_none=True),
        provider=_provider(registry, "attribute", attribute.name),
        robot_provider=_provider(registry, "robot", env.spec.robot))
    return PolicyModule(meta)


def _write_config(run_dir: Path | None, config: TrainConfig, kind: str, extra: dict[str, Any] | None = None) -> None:
    if run_dir is None:
        return
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.toml").write_text(f"# calnet train {kind}\n" + config.to_toml())
    (run_dir / "run.json").write_text(json.dumps({"kind": kind, **(extra or {})}, indent=2) + "\n")


def _checkpointer(run_dir: Path | None, module: PolicyModule) -> Callable[[int], None] | None:
    if run_dir is None:
        return None
    return lambda iteration: module.save(run_dir / "checkpoints" / f"iter_{iteration:05d}.safetensors")


def _run(source: BatchEnv | GymSource | FlatSource, module: PolicyModule, config: TrainConfig, run_dir: Path | None,
         label: str, progress: bool, prefix: Cascade | None = None, weight_fixed: float | None = None) -> list[dict[str, Any]]:
    """Train with a progress bar and a run log, close the source, save the final module."""
    log = RunLog(run_dir)
    try:
        with rich_progress(config.total_steps, label, progress) as hook:
            run_ppo(source, module, config, prefix=prefix, weight_fixed=weight_fixed, log=log, progress=hook,
                    checkpoint=_checkpointer(run_dir, module))
    finally:
        log.close()
        source.close()
    if run_dir is not None:
        module.save(run_dir / "module.safetensors")
    return log.rows


def _train_on_task(task: TaskSpec, instance: str, kind: str, config: TrainConfig, run_dir: Path | None,
                   progress: bool, prefix: Cascade | None, registry: Registry | None,
                   module: PolicyModule | None = None, weight_fixed: float | None = None) -> TrainResult:
    registry = registry or get_registry()
    seed_everything(config.seed, config.torch_threads)
    env = BatchEnv(task, config.ppo.num_envs, seed=config.seed, nthread=config.nthread, registry=registry)
    if module is None:
        module = new_module(env, instance, kind, config, registry)
    else:  # fine-tuning: the module now belongs to this task and this instance
        attribute = next(a for a in env.attributes if a.instance == instance)
        meta = module.meta
        meta.task, meta.instance = task.to_dict(), instance
        meta.attribute_params = attribute.params.model_dump(mode="json")
        value_inputs = env.ids if config.value_sees == "task" else [instance]
        value_size = sum(env.observation_spaces[i].shape[0] for i in value_inputs)
        if (meta.value_inputs, meta.value_input_size) != (value_inputs, value_size):
            # another set of instances than in training: the value network starts afresh
            meta.value_inputs, meta.value_input_size = value_inputs, value_size
            module.value_norm = RunningNorm(value_size)
            module.value = ValueNet(value_size + (meta.action_size if meta.sees_prev_action else 0), meta.net)
    module.meta.train_config = config.model_dump(mode="json", exclude_none=True)
    rows = _run(env, module, config, run_dir, f"train {kind} {module.meta.attribute} on {task.robot}", progress,
                prefix, weight_fixed)
    cascade = None
    if prefix is not None:
        cascade = Cascade(task, [*prefix.modules, module],
                          [*prefix.bindings, Binding(len(prefix.modules), instance)])
        if run_dir is not None:
            cascade.save(run_dir / "cascade.safetensors")
    return TrainResult(module, cascade, rows, run_dir)


def train_base(config: TrainConfig, run_dir: str | Path | None = None, progress: bool = True,
               registry: Registry | None = None) -> TrainResult:
    """Train a base module (reaching) on ``config.task`` (default: ball2d, shaped reaching)."""
    task = config.task or default_base_task()
    config = config.model_copy(update={"task": task})
    run_dir = Path(run_dir) if run_dir is not None else None
    _write_config(run_dir, config, "base")
    return _train_on_task(task, task.attributes[0].id or "", "base", config, run_dir, progress, None, registry)


def train_attribute(config: TrainConfig, on: str | Path | Cascade, run_dir: str | Path | None = None,
                    progress: bool = True, registry: Registry | None = None) -> TrainResult:
    """Train a compensate module for ``config.attribute`` on top of a base or cascade file.

    The training task is the cascade's task with the attribute appended, or ``config.task`` when
    given: its last instance is the new attribute and the others are the cascade's, in order
    (a way to change, say, the base's reward while keeping its module)."""
    prefix = on if isinstance(on, Cascade) else load_cascade(on, registry)
    if config.task is not None:
        task = config.task
        attribute = AttributeSpec.model_validate(task.to_dict()["attributes"][-1])
        if config.attribute is not None and config.attribute.name != attribute.name:
            raise ConfigError(f"the task's last attribute is the one to train: expected {config.attribute.name!r}, "
                              f"found {attribute.name!r}")
        want = [(b.instance, prefix.modules[b.module].meta.attribute) for b in prefix.bindings]
        found = [(a.id, a.name) for a in task.attributes[:-1]]
        if want != found:
            raise IncompatibleError(f"the training task must start with the cascade's instances {want}, found {found}")
        config = config.model_copy(update={"attribute": attribute})
    else:
        if config.attribute is None:
            raise ConfigError("attribute training needs an attribute, e.g. attribute = {name = 'obstacle'}")
        data = prefix.task.to_dict()
        data["attributes"].append(config.attribute.model_dump(mode="json", exclude_none=True))
        task = TaskSpec.from_dict(data, where="training task")
    instance = task.attributes[-1].id or ""
    config = config.model_copy(update={"task": task})
    run_dir = Path(run_dir) if run_dir is not None else None
    _write_config(run_dir, config, "attribute", {"on": str(on) if not isinstance(on, Cascade) else None})
    return _train_on_task(task, instance, "compensate", config, run_dir, progress, prefix, registry)


def finetune(config: TrainConfig, cascade_path: str | Path, run_dir: str | Path | None = None,
             progress: bool = True, registry: Registry | None = None) -> TrainResult:
    """Continue training the last module of a cascade on its task (or ``config.task``), the
    earlier ones frozen. The module's weight stays at the value it reached."""
    full = load_cascade(cascade_path, registry)
    last = full.bindings[-1]
    if sum(b.module == last.module for b in full.bindings) > 1:
        raise IncompatibleError("the last module of this cascade is bound to several instances; fine-tuning "
                                "trains a module bound once (train an attribute on the cascade instead)")
    module = full.modules[last.module]
    task = config.task or full.task
    validate(full, compose(task, registry))  # the cascade must fit the task it is tuned on
    config = config.model_copy(update={"task": task})
    run_dir = Path(run_dir) if run_dir is not None else None
    _write_config(run_dir, config, "finetune", {"cascade": str(cascade_path)})
    if len(full.bindings) == 1:
        return _train_on_task(task, last.instance, "base", config, run_dir, progress, None, registry, module)
    prefix = Cascade(task, [m for k, m in enumerate(full.modules) if k != last.module],
                     [Binding(b.module - (b.module > last.module), b.instance) for b in full.bindings[:-1]])
    return _train_on_task(task, last.instance, "compensate", config, run_dir, progress, prefix, registry,
                          module, weight_fixed=module.meta.weight)


def train_flat(config: TrainConfig, run_dir: str | Path | None = None, progress: bool = True,
               registry: Registry | None = None) -> TrainResult:
    """The paper's baseline: plain PPO on a whole calnet task (``config.task``), one network seeing
    every instance's state, with the curriculum (or reverse curriculum) of ``config.curriculum``."""
    if config.task is None:
        raise ConfigError("the baseline needs a task: calnet train ppo --task FILE")
    task = config.task
    registry = registry or get_registry()
    seed_everything(config.seed, config.torch_threads)
    source = FlatSource(BatchEnv(task, config.ppo.num_envs, seed=config.seed, nthread=config.nthread, registry=registry))
    size = sum(n for _, n in source.state_fields)
    meta = ModuleMeta(kind="base", robot=task.robot, control=task.control, instance="all", state_fields=source.state_fields,
                      action_size=source.env.robot.nu, net=config.net, value_inputs=["all"], value_input_size=size,
                      task=task.to_dict(), train_config=config.model_dump(mode="json", exclude_none=True),
                      robot_provider=_provider(registry, "robot", task.robot))
    module = PolicyModule(meta)
    run_dir = Path(run_dir) if run_dir is not None else None
    _write_config(run_dir, config, "ppo")
    rows = _run(source, module, config, run_dir, f"train ppo on {task.robot} + {' + '.join(source.env.ids)}", progress)
    return TrainResult(module, None, rows, run_dir)


def train_gym(config: TrainConfig, run_dir: str | Path | None = None, progress: bool = True) -> TrainResult:
    """Plain PPO on a Gymnasium id (the paper's baseline, and a check against peer libraries)."""
    if not config.env_id:
        raise ConfigError("plain PPO needs a Gymnasium id: env_id = 'InvertedPendulum-v5'")
    seed_everything(config.seed, config.torch_threads)
    source = GymSource(config.env_id, config.ppo.num_envs, config.seed)
    meta = ModuleMeta(kind="base", env_id=config.env_id, instance="obs", state_fields=[("obs", source.obs_size)],
                      action_size=source.action_size, net=config.net, value_inputs=["obs"],
                      value_input_size=source.obs_size, action_low=source.low.tolist(),
                      action_high=source.high.tolist(), train_config=config.model_dump(mode="json", exclude_none=True))
    module = PolicyModule(meta)
    run_dir = Path(run_dir) if run_dir is not None else None
    _write_config(run_dir, config, "ppo")
    rows = _run(source, module, config, run_dir, f"train ppo {config.env_id}", progress)
    return TrainResult(module, None, rows, run_dir)
