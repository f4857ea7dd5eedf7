"""PPO with GAE, as small typed pieces: the hyperparameters, the rollout buffer, GAE, the schedules.

The update is ``calnet_core.learn.lean``'s; the loop that calls them all (collect a rollout,
update, adjust the curriculum) is in ``calnet_core.learn.loop``. These pieces know nothing of
calnet's tasks and are unit-tested alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from pydantic import BaseModel, Field, model_validator

from calnet_core.util.checks import MAX_ENVS, STRICT

MAX_BATCH = 4_194_304  # transitions in one rollout: about 1 GB of float32 at 64 floats each


class PPOConfig(BaseModel):
    """PPO hyperparameters (names as in CleanRL and Stable-Baselines3)."""

    model_config = STRICT
    num_envs: int = Field(64, gt=0, le=MAX_ENVS, description="environments stepped together")
    rollout_steps: int = Field(64, gt=0, le=100_000, description="steps per environment per rollout")
    epochs: int = Field(10, gt=0, le=1000, description="passes over each rollout")
    minibatch_size: int = Field(1024, gt=0)
    gamma: float = Field(0.99, gt=0, le=1)
    gae_lambda: float = Field(0.95, ge=0, le=1)
    clip_range: float = Field(0.2, gt=0)
    clip_value: float | None = Field(None, gt=0, description="clip the value update like the policy's; None: no clipping")
    vf_coef: float = Field(0.5, ge=0)
    ent_coef: float = Field(0.0, ge=0)
    max_grad_norm: float = Field(0.5, gt=0)
    learning_rate: float = Field(3e-4, gt=0, le=1)
    lr_schedule: Literal["constant", "linear"] = Field("linear", description="'linear': anneal to 0 over the step budget")
    normalize_obs: bool = True
    normalize_rewards: bool = Field(
        False,
        description="divide each training reward by the running standard "
        "deviation of the discounted return, then clip it to +-reward_clip "
        "(Stable-Baselines3's VecNormalize, Gymnasium's NormalizeReward)",
    )
    reward_clip: float = Field(10.0, gt=0, description="the clip of normalized rewards (normalize_rewards)")
    normalize_advantages: bool = True
    target_kl: float | None = Field(None, gt=0, description="stop an update's epochs early past this KL")
    overlap: bool = Field(
        False,
        description="collect the next rollout while the learner updates (a thread; the "
        "policy that acts is one update behind); a seed still fixes the result",
    )

    @model_validator(mode="before")
    @classmethod
    def _one_update(cls, data: Any) -> Any:
        """Older configs and module files name ``update = "lean"``, once one of two updates; it is
        the only one now, and the field is accepted and dropped."""
        if isinstance(data, dict) and "update" in data:
            data = dict(data)
            if data.pop("update") != "lean":
                raise ValueError("ppo.update: the autograd update was removed, PPO has one update (the lean one); drop the field")
        return data

    @model_validator(mode="after")
    def _minibatch(self) -> PPOConfig:
        batch = self.num_envs * self.rollout_steps
        if batch > MAX_BATCH:
            raise ValueError(f"num_envs * rollout_steps (one rollout) must be at most {MAX_BATCH:,}, found {batch:,}")
        if self.minibatch_size > batch:
            raise ValueError(f"minibatch_size must be at most num_envs * rollout_steps = {batch}, found {self.minibatch_size}")
        return self

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.rollout_steps


@dataclass
class Rollout:
    """One rollout of T steps of N environments, as (T, N, ...) tensors.

    ``rewards`` already include the bootstrap ``gamma * V(final_obs)`` of time-limit truncations,
    so ``dones`` marks every episode end, terminated or truncated.
    """

    policy_in: torch.Tensor  # (T, N, P) normalized policy inputs
    value_in: torch.Tensor  # (T, N, V) normalized value inputs
    actions: torch.Tensor  # (T, N, A) sampled (unclipped) policy outputs
    log_probs: torch.Tensor  # (T, N)
    values: torch.Tensor  # (T, N)
    rewards: torch.Tensor  # (T, N)
    dones: torch.Tensor  # (T, N) 1.0 where the episode ended at this step

    @classmethod
    def empty(cls, steps: int, envs: int, policy_size: int, value_size: int, action_size: int) -> Rollout:
        z = torch.zeros
        return cls(
            z(steps, envs, policy_size),
            z(steps, envs, value_size),
            z(steps, envs, action_size),
            z(steps, envs),
            z(steps, envs),
            z(steps, envs),
            z(steps, envs),
        )


def compute_gae(
    rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor, last_values: torch.Tensor, gamma: float, lam: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalized advantage estimates and value targets (returns) over a (T, N) rollout.

    ``dones[t]`` is 1 where the episode ended after step t, so nothing of step t+1 flows back;
    ``last_values`` is V of the observation after the last step.
    """
    # every step's delta at once; only the backward recursion loops, in numpy (a torch op costs
    # several times a numpy op on one step's N values): the same float operations in the same
    # order as a loop of torch ops, so the same values bit for bit, 10x sooner
    keep = 1.0 - dones
    deltas = (rewards + gamma * torch.cat([values[1:], last_values[None]]) * keep - values).numpy()
    coefs = (gamma * lam * keep).numpy()
    advantages = np.empty_like(deltas)
    running = np.zeros_like(deltas[0])
    for t in range(rewards.shape[0] - 1, -1, -1):
        running = deltas[t] + coefs[t] * running
        advantages[t] = running
    out = torch.from_numpy(advantages)
    return out, out + values


def learning_rate_at(config: PPOConfig, steps_done: int, total_steps: int) -> float:
    if config.lr_schedule == "constant":
        return config.learning_rate
    return config.learning_rate * max(0.0, 1.0 - steps_done / max(total_steps, 1))


def ramp(initial: float, steps_done: int, ramp_steps: int) -> float:
    """The compensate weight w_i: linear from ``initial`` to 1 over ``ramp_steps`` environment steps."""
    if ramp_steps <= 0:
        return 1.0
    return initial + (1.0 - initial) * min(1.0, steps_done / ramp_steps)


def explained_variance(predicted: torch.Tensor, target: torch.Tensor) -> float:
    var = target.var()
    return float("nan") if var == 0 else float(1.0 - (target - predicted).var() / var)
