"""Perturbed previous actions: what a compensate module meets later in a chain, met in training.

A module trained only on the base's a_{i-1} learns to correct the base; in a cascade, a_{i-1}
already carries other modules' corrections. During training, a fraction of episodes gets
a_{i-1}' = clip(scale * a_{i-1} + d_t, -1, 1), with ``scale`` drawn per episode (another module
slowing the robot down) and d_t a temporally correlated AR(1) offset (another module bending the
path). Who gets a_{i-1}' is ``compensate.prev_noise_mode``: in 'chain' the module sees it and the
robot gets a_{i-1}' + w a^c_i, so keeping its attribute under any incoming action is what the
module is rewarded for (and undoing the perturbation, which it sees); in 'input' only the module
sees it (the robot gets the true a_{i-1}); in 'hidden' only the robot gets it, an unseen push
like the one a module later in the chain gives, that the module can answer only from its state.
"""

from __future__ import annotations

import numpy as np
import torch

from calnet_core.learn.config import CompensateConfig


class PrevActionPerturbation:
    """Per-environment perturbation state; ``apply`` advances it by one step."""

    def __init__(self, config: CompensateConfig, num_envs: int, action_size: int, seed: int):
        self.config = config
        self.rng = np.random.default_rng([seed, 7])  # its own stream: the rest of training is unchanged
        self.offset = np.zeros((num_envs, action_size))
        self.scale = np.ones((num_envs, 1))
        self.active = np.zeros(num_envs, dtype=bool)
        self.new_episodes(np.arange(num_envs))

    @property
    def enabled(self) -> bool:
        c = self.config
        return c.prev_noise_prob > 0 and (c.prev_noise > 0 or c.prev_scale_min < 1)

    def new_episodes(self, ids: np.ndarray) -> None:
        c, k = self.config, len(ids)
        self.active[ids] = self.rng.random(k) < c.prev_noise_prob
        self.offset[ids] = self.rng.normal(0.0, c.prev_noise, (k, self.offset.shape[1]))  # stationary start
        self.scale[ids] = self.rng.uniform(c.prev_scale_min, 1.0, (k, 1))

    def step(self) -> None:
        c = self.config
        rho = c.prev_noise_corr
        self.offset = rho * self.offset + np.sqrt(1 - rho**2) * c.prev_noise * self.rng.normal(size=self.offset.shape)

    def apply(self, prev: torch.Tensor, rows: np.ndarray | None = None) -> torch.Tensor:
        """The perturbed a_{i-1} of the environments ``rows`` (all by default), without advancing."""
        rows = slice(None) if rows is None else rows
        active = self.active[rows][:, None]
        changed = np.clip(self.scale[rows] * prev.numpy() + self.offset[rows], -1.0, 1.0)
        return torch.as_tensor(np.where(active, changed, prev.numpy()), dtype=prev.dtype)
