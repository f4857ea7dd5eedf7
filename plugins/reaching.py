"""reaching: the base attribute. Touch a target; the reward is sparse, with optional shaping."""

from __future__ import annotations

import mujoco
import numpy as np
from pydantic import Field

from calnet_core.api import Attribute, AttributeParams, AttributeStep, Position, Sim, StateField, hookimpl

CALNET_PLUGIN_API = "1.2"  # the calnet plugin API this plugin is written for


class ReachingParams(AttributeParams):
    target: Position | None = Field(None, description="target position; default: the robot's default goal")
    randomize_target: bool = Field(False, description="draw the target anywhere in the workspace each episode")
    target_radius: float = Field(0.08, gt=0, le=5, description="radius of the target ball (m)")
    success_reward: float = Field(10.0, ge=-1e6, le=1e6, description="reward on touching the target (the paper's sparse reward)")
    shaping: float = Field(0.0, ge=0, le=1e6, description="coefficient of a potential-based distance shaping term; 0: purely sparse")
    terminate_on_success: bool = True


class Reaching(Attribute):
    """Target reaching, the base attribute: s_0 is the agent state plus the target position."""

    name = "reaching"
    episode_state = ("last_distance",)
    Params = ReachingParams
    is_base = True
    reward_terms = ("success", "shaping")
    description = "touch a target ball (base attribute)"
    params: ReachingParams

    def mjcf(self) -> mujoco.MjSpec:
        spec = mujoco.MjSpec()
        body = spec.worldbody.add_body(name="target", mocap=True)
        geom = body.add_geom(
            name="target", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[self.params.target_radius, 0, 0], rgba=[0.2, 0.8, 0.3, 0.8]
        )
        geom.contype = 0  # a goal, not an obstacle
        geom.conaffinity = 0
        return spec

    def state_fields(self) -> list[StateField]:
        return [StateField("target_pos", self.robot.dim), StateField("target_rel", self.robot.dim)]

    def bind(self, sim: Sim) -> None:
        self.target_pos = self.mocap_pos(sim, "target")
        fixed = self.params.target if self.params.target is not None else self.robot.default_goal
        self.fixed_target = sim.plane(np.asarray(fixed, dtype=float))
        self.touch_distance = self.params.target_radius + self.robot.ee_radius
        self.last_distance = np.zeros(sim.n)

    def initialize_episode(self, sim: Sim, ids: np.ndarray) -> None:
        if self.params.randomize_target:
            goal = sim.plane(self.robot.workspace_points(sim.rng, len(ids)))
        else:
            goal = np.broadcast_to(self.fixed_target, (len(ids), 3))
        sim.goal[ids] = goal
        self.target_pos[ids] = goal
        self.last_distance[ids] = np.inf  # set from the first observation's distance below

    def goal_clearance(self) -> float:
        return self.params.target_radius + self.robot.ee_radius

    def distance(self) -> np.ndarray:
        return np.linalg.norm(self.robot.ee_pos - self.target_pos, axis=1)

    def after_step(self, sim: Sim) -> AttributeStep:
        distance = self.distance()
        reached = distance <= self.touch_distance
        shaping = np.zeros(sim.n)
        if self.params.shaping:
            previous = np.where(np.isinf(self.last_distance), distance, self.last_distance)
            shaping = self.params.shaping * (previous - distance)
        self.last_distance = distance
        return AttributeStep(
            rewards={"success": self.params.success_reward * reached, "shaping": shaping},
            terminated=reached if self.params.terminate_on_success else None,
            success=reached,
            info={"distance": distance},
        )

    def observe(self, sim: Sim) -> np.ndarray:
        d = self.robot.dim
        target = self.target_pos[:, :d]
        return np.concatenate([target, target - self.robot.ee_in_plane], axis=1)


@hookimpl
def calnet_register_attributes(register):
    register(Reaching)
