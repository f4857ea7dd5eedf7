"""force_disturbance (acceleration phase): a time-variant generalized force on every joint.

For the ball the joints are its x and y slides, so the force pushes the ball; for the arms it is
a torque on each joint. Each joint's force is amplitude * gear * sin(2 pi (t / period + phase_j)),
a fraction of what its motor can give, with phases (and optionally a scale) drawn each episode.
The attribute has no reward of its own: the base reward under the disturbance is what is measured.
s_i is the agent state plus the current disturbance, per joint, relative to each joint's gear.
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import Field

from calnet_core.api import Attribute, AttributeParams, AttributeStep, Sim, StateField, TrainRange, hookimpl
from calnet_plugins.schedule import random_phase

CALNET_PLUGIN_API = "1.2"  # the calnet plugin API this plugin is written for


class ForceDisturbanceParams(AttributeParams):
    amplitude: Annotated[float, TrainRange(0.5, 3.0)] = Field(
        0.4, ge=0, le=10, description="peak force as a fraction of each joint's motor gear"
    )
    period: Annotated[float, TrainRange(1.5, 6.0)] = Field(3.0, gt=0, le=1e4, description="seconds per cycle")
    randomize_phase: bool = True
    randomize_scale: bool = Field(True, description="scale each episode's amplitude by a draw from [0.5, 1]")


class ForceDisturbance(Attribute):
    name = "force_disturbance"
    episode_state = ("phase", "scale", "current")
    Params = ForceDisturbanceParams
    reward_terms = ()
    description = "a time-variant force on each joint (acceleration phase)"
    params: ForceDisturbanceParams

    def state_fields(self) -> list[StateField]:
        return [StateField("disturbance", self.robot.nu)]

    def bind(self, sim: Sim) -> None:
        nu = self.robot.nu
        self.gear = np.asarray(self.robot.force_gear, dtype=float)
        self.phase = np.zeros((sim.n, nu))
        self.scale = np.ones((sim.n, 1))
        self.current = np.zeros((sim.n, nu))
        # (n, 1) each episode's amplitude and period, drawn where the task ranges over them (views)
        self.amplitude, self.period = (self.value(k)[:, None] for k in ("amplitude", "period"))

    def initialize_episode(self, sim: Sim, ids: np.ndarray) -> None:
        p = self.params
        self.phase[ids] = random_phase(sim.rng, len(ids), p.randomize_phase, (self.robot.nu,))
        self.scale[ids] = sim.rng.uniform(0.5, 1.0, (len(ids), 1)) if p.randomize_scale else 1.0
        self.current[ids] = self.force_at(sim)[ids]  # the force at t = 0, which s_i shows

    def force_at(self, sim: Sim) -> np.ndarray:
        """The disturbance of every environment at its episode's time, as a fraction of each gear."""
        return self.amplitude * self.scale * np.sin(2 * np.pi * (sim.time[:, None] / self.period + self.phase))

    def before_step(self, sim: Sim) -> None:
        self.current[:] = self.force_at(sim)
        sim.add_joint_force(self.current * self.gear)  # added: a second instance adds its own

    def after_step(self, sim: Sim) -> AttributeStep:
        return AttributeStep(rewards={}, info={"magnitude": np.linalg.norm(self.current, axis=1)})

    def observe(self, sim: Sim) -> np.ndarray:
        return self.current.copy()


@hookimpl
def calnet_register_attributes(register):
    register(ForceDisturbance)
