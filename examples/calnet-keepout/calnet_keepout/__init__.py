"""keep_out: a rectangular zone on the plane that the end effector must stay out of.

A third-party calnet attribute, and the walk-through of docs/plugins.md. It is planar only, so
it shows how an attribute refuses a robot that does not fit. Unlike an obstacle the zone is not
solid: nothing stops the robot entering it, the reward alone says not to.
"""

from __future__ import annotations

import mujoco
import numpy as np
from pydantic import Field

from calnet_core.api import Attribute, AttributeParams, AttributeStep, IncompatibleError, StateField, hookimpl

CALNET_PLUGIN_API = "1.2"  # the calnet plugin API this plugin is written for


class KeepOutParams(AttributeParams):
    half_size: tuple[float, float] = Field((0.15, 0.3), description="half extents of the zone in x and y (m)")
    penalty: float = Field(0.5, ge=0, description="penalty for each step the end effector is inside")


class KeepOut(Attribute):
    name = "keep_out"
    episode_state = ()  # the zone is a mocap body: its placement is saved with the physics
    Params = KeepOutParams
    reward_terms = ("inside",)
    has_violation = True
    description = "a planar zone the end effector must not enter"
    params: KeepOutParams

    def check(self, robot):
        if not robot.planar:
            raise IncompatibleError(f"attribute keep_out needs a planar robot; {robot.name} moves in 3D")

    def mjcf(self):
        spec = mujoco.MjSpec()
        body = spec.worldbody.add_body(name="zone", mocap=True)
        hx, hy = self.params.half_size
        body.add_site(name="zone", type=mujoco.mjtGeom.mjGEOM_BOX, size=[hx, hy, 0.005], rgba=[1.0, 0.6, 0.0, 0.35])
        return spec

    def state_fields(self):
        return [StateField("zone_center", 2), StateField("zone_rel", 2)]

    def bind(self, sim):
        self.center = self.mocap_pos(sim, "zone")
        self.half = np.asarray(self.params.half_size)

    def initialize_episode(self, sim, ids):
        # halfway between the start and the target, where it is in the way
        self.center[ids] = sim.plane(0.5 * (sim.start[ids] + sim.goal[ids]))

    def inside(self):
        offset = np.abs(self.robot.ee_in_plane - self.center[:, :2])
        return np.all(offset <= self.half, axis=1)

    def after_step(self, sim):
        inside = self.inside()
        return AttributeStep(rewards={"inside": -self.params.penalty * inside}, violation=inside)

    def observe(self, sim):
        center = self.center[:, :2]
        return np.concatenate([center, center - self.robot.ee_in_plane], axis=1)


@hookimpl
def calnet_register_attributes(register):
    register(KeepOut)
