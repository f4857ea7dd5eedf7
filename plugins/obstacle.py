"""obstacle (position phase): a rigid ball in the workspace; touching it is penalized.

Several instances may be in one task, each its own ball with its own state. s_i is the agent
state plus this obstacle's position, its offset from the end effector and its radius; it does
not include the target.
"""

from __future__ import annotations

from typing import Annotated, Literal

import mujoco
import numpy as np
from pydantic import Field, model_validator

from calnet_core.api import Attribute, AttributeParams, AttributeStep, Position, Sim, StateField, TrainRange, hookimpl

CALNET_PLUGIN_API = "1.2"  # the calnet plugin API this plugin is written for

ASIDE = 10.0  # an obstacle with no place in an episode is put this far above its target, out of reach (m)
SOLVABLE_TOUCH = 0.05  # solvable: the end effector counts as at the target within this of its surface (m)
Fraction = Annotated[float, Field(ge=0, le=1)]


class ObstacleParams(AttributeParams):
    radius: Annotated[float, TrainRange(0.05, 0.30)] = Field(0.15, gt=0, le=5, description="radius of the obstacle ball (m)")
    collision_penalty: float = Field(1.0, ge=0, le=1e6, description="penalty for each step in contact")
    terminate_on_collision: bool = False
    solvable: bool = Field(
        False,
        description="keep only placements that leave the robot a way to the target without "
        "touching the obstacle (a joint-space roadmap, calnet_core.api.roadmap; for arms, whose links "
        "can be cut off from the target by an obstacle near the base)",
    )
    sees_target: bool = Field(
        False,
        description="add the target's position relative to the robot to the "
        "obstacle's state (its module then knows whether the obstacle lies before or past the target)",
    )
    sees_nearest: bool = Field(
        False,
        description="add the obstacle's position relative to the nearest point of the "
        "robot's surface and the gap to it (an arm's links, not only its end effector)",
    )
    presence: float = Field(
        1.0,
        ge=0,
        le=1,
        description="fraction of episodes the obstacle is there; in the others "
        "it is put aside (off the plane, as when no place is found): a training aid, with solid = false",
    )
    solid: bool = Field(
        True,
        description="False: a phantom, observed but not there (no contact, no penalty, no "
        "violation): a training aid, so that the module trained after it meets another module's pushes",
    )
    proximity_penalty: float = Field(
        0.0,
        ge=0,
        le=100,
        description="training aid: penalty per step while any "
        "part of the robot is within proximity_margin of the surface, rising linearly "
        "to this at contact (0: off)",
    )
    proximity_margin: float = Field(0.1, gt=0, le=5, description="distance from the surface where the proximity penalty starts (m)")
    margin: float = Field(
        0.0,
        ge=0,
        le=5,
        description="training aid: any part of the robot within this of the "
        "surface counts as touching for the collision penalty and terminate_on_collision, a "
        "safety margin (m; the violation stays actual contact)",
    )
    placement: Literal["between", "way", "uniform", "fixed"] = Field(
        "between",
        description="'between': on the way from the start to the target, with jitter; 'way': on the "
        "way from the robot's home to the target, the same at every random level (never moved aside: a start "
        "may fall in it); 'uniform': anywhere in the workspace; 'fixed': at `position`",
    )
    position: Position | None = Field(None, description="the position for placement='fixed'")
    between_range: tuple[Fraction, Fraction] = Field((0.3, 0.7), description="fraction of the way from start to target")
    jitter: float = Field(0.1, ge=0, le=5, description="sideways jitter for 'between' placement (m)")
    clearance: float = Field(0.05, ge=0, le=5, description="free margin kept around the start and the target (m)")

    @model_validator(mode="after")
    def _placement(self) -> ObstacleParams:
        low, high = self.between_range
        if low > high:
            raise ValueError(f"between_range must be (low, high) with low <= high, found ({low}, {high})")
        if self.placement == "fixed" and self.position is None:
            raise ValueError("placement = 'fixed' needs a position, e.g. position = [0.3, 0.2, 0.0]; found none")
        return self


class Obstacle(Attribute):
    name = "obstacle"
    episode_state = ()  # the episode's state is in the physics (positions, mocap bodies)
    Params = ObstacleParams
    reward_terms = ("collision", "proximity")
    has_violation = True
    violation_label = "collision"
    description = "a rigid ball to avoid (position phase)"
    params: ObstacleParams

    def mjcf(self) -> mujoco.MjSpec:
        spec = mujoco.MjSpec()
        body = spec.worldbody.add_body(name="obstacle", mocap=True)
        solid = self.params.solid
        body.add_geom(
            name="ball",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[self.params.radius, 0, 0],
            rgba=[0.85, 0.25, 0.2, 1.0 if solid else 0.25],
            contype=int(solid),
            conaffinity=int(solid),
        )
        return spec

    def connect(self, spec: mujoco.MjSpec) -> None:
        self.contact_sensor(spec, "contact", "ball")

    def state_fields(self) -> list[StateField]:
        d = self.robot.dim
        fields = [StateField("obstacle_pos", d), StateField("obstacle_rel", d), StateField("obstacle_radius", 1)]
        if self.params.sees_nearest:
            fields += [StateField("nearest_rel", d), StateField("nearest_gap", 1)]
        return [*fields, StateField("target_rel", d)] if self.params.sees_target else fields

    def bind(self, sim: Sim) -> None:
        self.pos = self.mocap_pos(sim, "obstacle")
        self.radius = self.value("radius")  # (n,) each episode's radius, drawn where the task ranges over it
        self.all_ids = np.arange(sim.n)

    def initialize_episode(self, sim: Sim, ids: np.ndarray) -> None:
        p, k = self.params, len(ids)
        radius = self.radius[ids]
        self.scale_geom(sim, "ball", ids, radius / p.radius)  # the ball was compiled at the parameter's radius
        if p.placement == "fixed":
            where = p.position if p.position is not None else self.robot.default_goal
            self.pos[ids] = sim.plane(np.broadcast_to(np.asarray(where, float), (k, 3)))
            return
        start, goal = sim.start[ids], sim.goal[ids]
        if p.placement == "way":  # independent of the episode's start (and so of the random level)
            home = np.broadcast_to(self.robot.home_ee(), goal.shape)
            frac = sim.rng.uniform(*p.between_range, size=(k, 1))
            self.pos[ids] = sim.plane(home + frac * (goal - home) + sim.rng.normal(0.0, p.jitter, size=(k, 3)))
            return
        keep_out = radius + self.robot.ee_radius + p.clearance
        placed = np.zeros((k, 3))
        todo = np.arange(k)
        for _ in range(20):  # rejection rounds, each over all still unplaced environments
            if p.placement == "between":
                frac = sim.rng.uniform(*p.between_range, size=(len(todo), 1))
                points = start[todo] + frac * (goal[todo] - start[todo])
                points = points + sim.rng.normal(0.0, p.jitter, size=(len(todo), 3))
            else:
                points = self.robot.workspace_points(sim.rng, len(todo))
            points = sim.plane(points)
            # clear of the whole robot as it starts (not only its end effector: an arm's links
            # would start inside the obstacle), and of the target
            ok = (self.robot.surface_distance(ids[todo], points) > radius[todo] + p.clearance) & (
                np.linalg.norm(points - goal[todo], axis=1) > keep_out[todo] - self.robot.ee_radius
            )
            if p.solvable and ok.any():
                fine = np.flatnonzero(ok)
                ok[fine] = self.robot.roadmap().reachable(
                    self.robot.qpos[ids[todo[fine]]],
                    goal[todo[fine]],
                    self.robot.ee_radius + SOLVABLE_TOUCH,
                    points[fine],
                    radius[todo[fine]][:, None],
                )
            placed[todo[ok]] = points[ok]
            todo = todo[~ok]
            if not len(todo):
                break
        absent = np.flatnonzero(sim.rng.random(k) >= p.presence) if p.presence < 1 else np.zeros(0, dtype=int)
        aside = np.union1d(todo, absent)  # and where start and target are too close for the obstacle between them
        placed[aside] = goal[aside] + np.array([0.0, 0.0, ASIDE])
        self.pos[ids] = placed

    def after_step(self, sim: Sim) -> AttributeStep:
        p = self.params
        touching = self.touching(sim, "contact")
        near = touching
        if p.proximity_penalty > 0 or p.margin > 0:
            # the gap between the obstacle and the nearest part of the robot (an arm's links too)
            gap = self.robot.surface_distance(self.all_ids, self.pos) - self.radius
            if p.margin > 0:
                near = touching | (gap < p.margin)
        rewards = {"collision": -p.collision_penalty * near}
        if p.proximity_penalty > 0:
            rewards["proximity"] = -p.proximity_penalty * np.clip(1.0 - gap / p.proximity_margin, 0.0, 1.0)
        return AttributeStep(rewards=rewards, terminated=near if self.params.terminate_on_collision else None, violation=touching)

    def present(self, sim: Sim) -> np.ndarray:
        """Put aside (no place found, or absent by ``presence``), the obstacle is not in the episode."""
        return self.pos[:, 2] < ASIDE / 2

    def observe(self, sim: Sim) -> np.ndarray:
        d = self.robot.dim
        pos = self.pos[:, :d]
        parts = [pos, pos - self.robot.ee_in_plane, self.radius[:, None]]
        if self.params.sees_nearest:
            gap, nearest = self.robot.nearest_surface(self.all_ids, self.pos)
            parts += [pos - nearest[:, :d], (gap - self.radius)[:, None]]
        if self.params.sees_target:
            parts.append(sim.goal[:, :d] - self.robot.ee_in_plane)
        return np.concatenate(parts, axis=1)


@hookimpl
def calnet_register_attributes(register):
    register(Obstacle)
