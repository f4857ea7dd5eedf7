"""speed_limit (velocity phase): a time-variant limit on the end effector's speed.

limit(t) = base + amplitude * sin(2 pi (t / period + phase)). Exceeding it is penalized; going too
slowly may not finish the task in one episode. s_i is the agent state plus the current limit, its
rate of change and the margin between the limit and the current speed.
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import Field, model_validator

from calnet_core.api import Attribute, AttributeParams, AttributeStep, Sim, StateField, TrainRange, hookimpl
from calnet_plugins.schedule import random_phase

CALNET_PLUGIN_API = "1.2"  # the calnet plugin API this plugin is written for


class SpeedLimitParams(AttributeParams):
    base: Annotated[float, TrainRange(0.25, 1.0)] = Field(0.6, gt=0, le=100, description="mean speed limit (m/s)")
    amplitude: Annotated[float, TrainRange(0.0, 0.5, of="base")] = Field(
        0.3, ge=0, le=100, description="amplitude of the limit's variation (m/s)"
    )
    period: Annotated[float, TrainRange(2.0, 8.0)] = Field(4.0, gt=0, le=1e4, description="seconds per cycle of the limit")
    randomize_phase: bool = True
    penalty: float = Field(0.1, ge=0, le=1e6, description="penalty for each step over the limit")
    excess_penalty: float = Field(1.0, ge=0, le=1e6, description="penalty per m/s over the limit, each step")
    margin: float = Field(
        0.0,
        ge=0,
        le=100,
        description="the penalties start this far (m/s) below the limit, a "
        "safety margin learnt in training; a violation is still a speed over the limit itself",
    )

    @model_validator(mode="after")
    def _positive(self) -> SpeedLimitParams:
        if self.amplitude >= self.base:
            raise ValueError(f"amplitude must be below base so the limit stays positive, found {self.amplitude} >= {self.base}")
        if self.margin >= self.base - self.amplitude:
            raise ValueError(
                f"margin must be below the lowest limit (base - amplitude = {self.base - self.amplitude:g}), found {self.margin}"
            )
        return self


class SpeedLimit(Attribute):
    name = "speed_limit"
    episode_state = ("phase",)
    Params = SpeedLimitParams
    reward_terms = ("over_limit",)
    has_violation = True
    violation_label = "over the speed limit"
    description = "a time-variant limit on the end effector's speed (velocity phase)"
    params: SpeedLimitParams

    def state_fields(self) -> list[StateField]:
        return [StateField("speed_limit", 1), StateField("speed_limit_rate", 1), StateField("speed_margin", 1)]

    def bind(self, sim: Sim) -> None:
        self.phase = np.zeros(sim.n)
        # (n,) each episode's limit, drawn where the task ranges over it
        self.base, self.amplitude, self.period = (self.value(k) for k in ("base", "amplitude", "period"))

    def initialize_episode(self, sim: Sim, ids: np.ndarray) -> None:
        self.phase[ids] = random_phase(sim.rng, len(ids), self.params.randomize_phase)

    def limit(self, sim: Sim) -> tuple[np.ndarray, np.ndarray]:
        angle = 2 * np.pi * (sim.time / self.period + self.phase)
        return self.base + self.amplitude * np.sin(angle), self.amplitude * 2 * np.pi / self.period * np.cos(angle)

    def speed(self) -> np.ndarray:
        return np.linalg.norm(self.robot.ee_vel, axis=1)

    def after_step(self, sim: Sim) -> AttributeStep:
        p = self.params
        limit, _ = self.limit(sim)
        speed = self.speed()
        excess = np.maximum(speed - limit, 0.0)
        penalized = np.maximum(speed - (limit - p.margin), 0.0)  # = excess without a margin
        return AttributeStep(
            rewards={"over_limit": -(p.penalty * (penalized > 0) + p.excess_penalty * penalized)},
            violation=excess > 0,
            info={"excess": excess},
        )

    def observe(self, sim: Sim) -> np.ndarray:
        limit, rate = self.limit(sim)
        return np.stack([limit, rate, limit - self.speed()], axis=1)


@hookimpl
def calnet_register_attributes(register):
    register(SpeedLimit)
