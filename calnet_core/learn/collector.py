"""The rollout half of PPO: step a source with the module's policy and fill a Rollout.

To train attribute i, the earlier modules run frozen as a cascade (``frozen``) that gives
a_{i-1}; the module's output a^c_i is added with the weight w_i, and its reward is the task's
(R_0 + ... + R_i) minus ``penalty * ||a^c_i||^2``. A base module is the case with no frozen cascade.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import torch

from calnet_core.api.robot import InitMode
from calnet_core.cascade.chain import Cascade
from calnet_core.learn.config import CompensateConfig
from calnet_core.learn.peers import Alone, Peers
from calnet_core.learn.perturbation import PrevActionPerturbation
from calnet_core.learn.ppo import PPOConfig, Rollout, compute_gae
from calnet_core.learn.state import TrainState, generator_state, set_generator_state
from calnet_core.policy.module import PolicyModule
from calnet_core.policy.nets import RunningNorm, gaussian_log_prob, merge_moments
from calnet_core.tasks.episodes import Episodes
from calnet_core.tasks.snapshot import rng_state, set_rng_state
from calnet_core.tasks.spaces import flat_obs

Obs = dict[str, np.ndarray]
Collected = tuple[Rollout, torch.Tensor, torch.Tensor]  # a rollout, its advantages and value targets


class Source(Protocol):
    """What the training loop steps: a ``BatchEnv``, or an adapter that behaves like one
    (observations are a dict per instance id; same-step autoreset with ``info["final_obs"]``)."""

    num_envs: int

    def reset(self, seed: int | None = None) -> tuple[Obs, dict[str, Any]]: ...

    def step(self, action: np.ndarray) -> tuple[Obs, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]: ...

    def set_random_level(self, level: float, init_mode: InitMode | None = None) -> None: ...

    def close(self) -> None: ...


def braking(out: torch.Tensor, prev: torch.Tensor) -> torch.Tensor:
    """The size of the part of ``out`` that opposes ``prev`` (0 where it does not): what a
    compensate output takes away from a_{i-1} along a_{i-1}'s direction."""
    return (-(out * prev).sum(-1) / prev.norm(dim=-1).clamp_min(1e-6)).clamp_min(0.0)


def same_moments(a: RunningNorm, b: RunningNorm) -> bool:
    return all(torch.equal(getattr(a, k), getattr(b, k)) for k in ("mean", "var", "count"))


def value_obs(obs: Obs, instances: list[str]) -> np.ndarray:
    """The value network's observation: the instances' states side by side (no copy for one)."""
    return obs[instances[0]] if len(instances) == 1 else flat_obs(obs, instances)


class RewardScaler:
    """Training rewards divided by the running standard deviation of each environment's discounted
    return, then clipped: Stable-Baselines3's ``VecNormalize`` (``norm_reward``), step for step.
    The return of an environment restarts at zero when its episode ends."""

    EPSILON = 1e-8

    def __init__(self, num_envs: int, gamma: float, clip: float):
        self.gamma, self.clip = gamma, clip
        self.returns = np.zeros(num_envs)
        self.mean, self.var, self.count = np.zeros(()), np.ones(()), np.array(1e-4)

    def __call__(self, reward: np.ndarray, ended: np.ndarray) -> np.ndarray:
        self.returns = self.returns * self.gamma + reward
        self._update(self.returns)
        scaled = np.clip(reward / np.sqrt(self.var + self.EPSILON), -self.clip, self.clip)
        self.returns[ended] = 0.0
        return scaled

    def _update(self, x: np.ndarray) -> None:
        """The running moments of the returns, with this step's (SB3's RunningMeanStd)."""
        mean, var, count = merge_moments(self.mean, self.var, self.count, x.mean(), x.var(), x.shape[0])
        self.mean, self.var, self.count = mean, var, np.asarray(count)

    def state(self) -> dict[str, np.ndarray]:
        return {"returns": self.returns, "mean": self.mean, "var": self.var, "count": self.count}

    def set_state(self, saved: dict[str, np.ndarray]) -> None:
        self.returns = np.array(saved["returns"], dtype=np.float64)
        self.mean, self.var, self.count = (np.array(saved[k], dtype=np.float64) for k in ("mean", "var", "count"))


class Collector:
    """Keeps the source's current observation and the episodes in progress between rollouts."""

    def __init__(
        self,
        source: Source,
        module: PolicyModule,
        ppo: PPOConfig,
        compensate: CompensateConfig,
        seed: int,
        frozen: Cascade | None,
        generator: torch.Generator,
        peers: Peers | None = None,
    ):
        """``ppo`` and ``compensate``: the rollout's settings (``ppo.num_envs`` is this process's
        share of the environments); ``seed`` resets the source and seeds the perturbation;
        ``generator`` draws the action noise."""
        self.source, self.module, self.ppo, self.compensate, self.frozen = source, module, ppo, compensate, frozen
        self.peers = peers if peers is not None else Alone()  # the processes whose observations the normalizers see
        self.generator = generator  # the action noise
        self.episodes = Episodes(source.num_envs)
        self.obs = source.reset(seed=seed)[0]
        perturb = PrevActionPerturbation(compensate, source.num_envs, module.meta.action_size, seed)
        self.perturb = perturb if frozen is not None and perturb.enabled else None
        self.mode = compensate.prev_noise_mode
        # the value network sees the module's own state and its normalizer holds the policy's
        # moments (as it does from the start: both take every step's): the policy's normalizer
        # then stands for both, merged and applied once a step, and the value's copies its moments
        self.one_norm = module.meta.value_inputs == [module.meta.instance] and same_moments(module.obs_norm, module.value_norm)
        self.reward_scaler = RewardScaler(source.num_envs, ppo.gamma, ppo.reward_clip) if ppo.normalize_rewards else None

    # --- resumable state ------------------------------------------------------------------
    def save_state(self, state: TrainState) -> None:
        """The source, the current observation, the episodes in progress, the generators."""
        arrays, facts = self.source.get_state()  # type: ignore[attr-defined]  # the loop asks only sources that can
        state.put("source.", arrays)
        state.facts["source"] = facts
        state.put("obs.", self.obs)
        e = self.episodes
        state.put(
            "episodes.",
            {
                "returns": e.returns,
                "lengths": e.lengths,
                "success": e.success,
                "diverged": e.diverged,
                **{f"violated.{k}": v for k, v in e.violated.items()},
            },
        )
        state.put("generator.", {"actions": generator_state(self.generator)})
        if self.perturb is not None:
            p = self.perturb
            state.put("perturb.", {"offset": p.offset, "scale": p.scale, "active": p.active})
            state.facts["perturb_rng"] = rng_state(p.rng)
        if self.reward_scaler is not None:
            state.put("reward_scaler.", self.reward_scaler.state())

    def load_state(self, state: TrainState) -> None:
        self.source.set_state(state.take("source."), state.facts["source"])  # type: ignore[attr-defined]
        self.obs = {k: v.copy() for k, v in state.take("obs.").items()}
        e, saved = self.episodes, state.take("episodes.")
        e.returns[...], e.lengths[...], e.success[...], e.diverged[...] = (
            saved["returns"],
            saved["lengths"],
            saved["success"],
            saved["diverged"],
        )
        e.violated = {k[len("violated.") :]: v.copy() for k, v in saved.items() if k.startswith("violated.")}
        set_generator_state(self.generator, state.take("generator.")["actions"])
        if self.perturb is not None:
            p, saved = self.perturb, state.take("perturb.")
            p.offset, p.scale, p.active = saved["offset"].copy(), saved["scale"].copy(), saved["active"].copy()
            set_rng_state(p.rng, state.facts["perturb_rng"])
        if self.reward_scaler is not None:
            self.reward_scaler.set_state(state.take("reward_scaler."))

    def previous(self, obs: Obs, rows: np.ndarray | None = None) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """a_{i-1} as the module sees it, and as the robot gets it ('input' perturbs the first,
        'hidden' the second, 'chain' both)."""
        if self.frozen is None:
            return None, None
        prev = self.frozen.act(obs)
        if self.perturb is None:
            return prev, prev
        changed = self.perturb.apply(prev, rows)
        if self.mode == "chain":
            return changed, changed
        return (changed, prev) if self.mode == "input" else (prev, changed)

    def inputs(self, obs: Obs, update: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Policy input, value input and the a_{i-1} the robot gets; ``update`` feeds the normalizers."""
        module, meta = self.module, self.module.meta
        s = obs[meta.instance]
        vs = value_obs(obs, meta.value_inputs)  # the same array as s when the value sees s_i alone
        if update and self.ppo.normalize_obs:
            self.update_norms(s, vs)
        seen, prev = self.previous(obs)
        p_in = module.policy_input(torch.from_numpy(s), seen)
        return p_in, p_in if self.one_norm else module.value_input(torch.from_numpy(vs), seen), prev

    def update_norms(self, s: np.ndarray, vs: np.ndarray) -> None:
        """Fold this step's observations into the normalizers (the value's are the policy's when
        the value network sees the module's own state: their moments are taken once)."""
        module = self.module
        norms = (module.obs_norm,) if self.one_norm else (module.obs_norm, module.value_norm)
        first = norms[0].moments(s)
        mine = [first] if self.one_norm else [first, first if vs is s else norms[1].moments(vs)]
        batches = self.peers.moments(mine)
        for norm, parts in zip(norms, batches, strict=True):
            for m, v, c in parts:
                norm.merge(m, v, c)
        if self.one_norm:  # the same merges would give the same moments
            module.value_norm.copy_moments(module.obs_norm)

    def final_values(self, info: dict[str, Any], rows: np.ndarray) -> torch.Tensor:
        """V(final_obs) of the environments ``rows``, whose episodes were cut by the time limit."""
        module = self.module
        final = {k: v[rows] for k, v in info["final_obs"].items()}
        seen = self.previous(final, rows)[0]
        return module.value(module.value_input(torch.from_numpy(value_obs(final, module.meta.value_inputs)), seen))

    @torch.no_grad()
    def collect(self, weight: float, penalty: float) -> Collected:
        """One rollout of ``rollout_steps`` steps of every environment, with its GAE advantages and
        value targets. Finished episodes accumulate in ``self.episodes``."""
        ppo, comp, module = self.ppo, self.compensate, self.module
        compensate = module.meta.kind == "compensate"
        n = self.source.num_envs
        rollout = Rollout.empty(ppo.rollout_steps, n, module.meta.policy_input_size, module.value_input_width, module.meta.action_size)
        means = torch.empty_like(rollout.actions)  # log-probs and values are taken once, for the whole rollout
        # the action noise of the whole rollout in one draw, a fraction of the calls of a draw per
        # step; torch gives the same numbers when envs x action size is a multiple of 16
        noise = (module.policy.log_std.exp() * torch.randn(rollout.actions.shape, generator=self.generator)).unbind(0)
        policy_mean = module.policy.frozen_mean()  # so the layers are looked up once
        # each step is stored through numpy views of the buffers: a numpy copy costs a fraction of
        # a torch index-and-copy, and the values are the same
        policy_in, value_in, actions, means_np, rewards, dones = (
            x.numpy() for x in (rollout.policy_in, rollout.value_in, rollout.actions, means, rollout.rewards, rollout.dones)
        )
        for t in range(ppo.rollout_steps):
            p_in, v_in, prev = self.inputs(self.obs, update=True)
            mean = policy_mean(p_in)
            out = mean + noise[t]
            action = out if prev is None else prev + weight * out
            self.obs, reward, terminated, truncated, info = self.source.step(action.clamp(-1.0, 1.0).numpy().astype(np.float64))
            ended = terminated | truncated
            self.episodes.add(reward, ended, info)
            rewards[t] = reward  # float32, as torch.as_tensor(reward, dtype=torch.float32) casts it
            train_reward = torch.from_numpy(rewards[t])  # a view: the penalties and bootstraps go in place
            if compensate:
                scale = weight if comp.penalty_on == "weighted" else 1.0
                train_reward -= penalty * (scale * out).square().sum(-1)
                if comp.brake_penalty > 0 and prev is not None:
                    train_reward -= comp.brake_penalty * (scale * braking(out, prev)).square()
            if self.reward_scaler is not None:  # before the bootstrap, which is in the values' (scaled) units
                rewards[t] = self.reward_scaler(rewards[t], ended)
            cut = np.flatnonzero(truncated & ~terminated)
            if len(cut):  # time limit: the episode did not end, so bootstrap V(final_obs)
                train_reward[cut] += ppo.gamma * self.final_values(info, cut)
            policy_in[t], actions[t], means_np[t] = p_in.numpy(), out.numpy(), mean.numpy()
            value_in[t] = v_in.numpy()
            dones[t] = ended
            if self.perturb is not None:
                self.perturb.step()
                self.perturb.new_episodes(np.flatnonzero(ended))
        # the weights do not change during a rollout: one call over all T x N rows, not T calls
        rollout.log_probs[...] = gaussian_log_prob(means, module.policy.log_std, rollout.actions)
        rollout.values[...] = module.value(rollout.value_in.reshape(-1, rollout.value_in.shape[-1])).reshape(rollout.values.shape)
        _, last_v_in, _ = self.inputs(self.obs, update=False)
        advantages, returns = compute_gae(
            rollout.rewards, rollout.values, rollout.dones, module.value(last_v_in), ppo.gamma, ppo.gae_lambda
        )
        return rollout, advantages, returns
