"""door (time phase): a door closes the target off and opens only at certain times.

The door is a solid box around the target. It is open for ``open_duration`` seconds of every
``period``, from a phase drawn each episode; while it is closed the target cannot be touched, and
hitting the door is penalized. Going the right way at the wrong time is punished, which makes this
attribute harder than an obstacle (paper, section IV-A). s_i is the agent state plus the door's
position, its offset from the end effector, whether it is open and how long until it toggles.
"""

from __future__ import annotations

from typing import Annotated

import mujoco
import numpy as np
from pydantic import Field, model_validator

from calnet_core.api import Attribute, AttributeParams, AttributeStep, Sim, StateField, TrainRange, hookimpl
from calnet_plugins.schedule import cycle_position, random_phase

CALNET_PLUGIN_API = "1.2"  # the calnet plugin API this plugin is written for

OPEN_LIFT = 5.0  # an open door is moved this far up, out of every robot's reach
DOORWAY = 0.02  # the robot is in the doorway when its surface comes within this of the box (m)


class DoorParams(AttributeParams):
    half_size: Annotated[float, TrainRange(0.08, 0.25)] = Field(
        0.16, gt=0, le=5, description="half the edge of the box around the target (m)"
    )
    period: Annotated[float, TrainRange(2.0, 8.0)] = Field(4.0, gt=0, le=1e4, description="seconds between openings")
    open_duration: Annotated[float, TrainRange(0.8, 3.0)] = Field(1.5, gt=0, le=1e4, description="seconds the door stays open each period")
    randomize_phase: bool = Field(True, description="draw the opening time each episode")
    hit_penalty: float = Field(1.0, ge=0, le=1e6, description="penalty for each step touching the closed door")
    margin: float = Field(
        0.0,
        ge=0,
        le=1e4,
        description="training aid: the hit penalty also applies to each step "
        "inside the door's box in the last `margin` seconds before it closes, a safety margin "
        "in time; a violation is still touching the closed door",
    )
    margin_robot: bool = Field(
        False,
        description="the margin watches the part of the robot's surface nearest "
        "the box's centre (an arm's links too), not the end effector's centre",
    )
    sees_nearest: bool = Field(
        False,
        description="add the door's position relative to the nearest point of the "
        "robot's surface and that point's distance to the box (an arm's links, not only "
        "its end effector, can touch the closed door)",
    )
    sees_size: bool = Field(
        False,
        description="add the box's half size to s_i (for a module trained over a range of sizes; "
        "the period and open time are in the time to the next toggle)",
    )
    clear_start: bool = Field(
        True,
        description="an episode whose robot starts in the doorway (touching or inside "
        "the box) starts with the door just opened: closed on the robot at t = 0, it is a hit "
        "no policy can avoid",
    )

    @model_validator(mode="after")
    def _fits(self) -> DoorParams:
        if self.open_duration >= self.period:
            raise ValueError(f"open_duration must be shorter than period, found {self.open_duration} >= {self.period}")
        if self.margin >= self.open_duration:
            raise ValueError(f"margin must be shorter than open_duration, found {self.margin} >= {self.open_duration}")
        return self


class Door(Attribute):
    name = "door"
    episode_state = ("home", "phase")
    Params = DoorParams
    reward_terms = ("hit",)
    has_violation = True
    violation_label = "door hit"
    description = "a time-controlled door closing off the target (time phase)"
    params: DoorParams

    def mjcf(self) -> mujoco.MjSpec:
        spec = mujoco.MjSpec()
        body = spec.worldbody.add_body(name="door", mocap=True)
        h = self.params.half_size
        body.add_geom(name="panel", type=mujoco.mjtGeom.mjGEOM_BOX, size=[h, h, h], rgba=[0.25, 0.45, 0.95, 0.45])
        return spec

    def connect(self, spec: mujoco.MjSpec) -> None:
        self.contact_sensor(spec, "contact", "panel")

    def state_fields(self) -> list[StateField]:
        d = self.robot.dim
        fields = [StateField("door_pos", d), StateField("door_rel", d), StateField("door_open", 1), StateField("door_time_to_toggle", 1)]
        if self.params.sees_nearest:
            fields += [StateField("nearest_rel", d), StateField("nearest_gap", 1)]
        if self.params.sees_size:
            fields.append(StateField("door_half_size", 1))
        return fields

    def bind(self, sim: Sim) -> None:
        self.mocap = self.mocap_pos(sim, "door")
        self.home = np.zeros((sim.n, 3))
        self.phase = np.zeros(sim.n)
        self.lift = np.array([0.0, 0.0, OPEN_LIFT])
        self.all_ids = np.arange(sim.n)
        # (n,) each episode's size, period and open time, drawn where the task ranges over them
        self.half_size, self.period, self.open_duration = (self.value(k) for k in ("half_size", "period", "open_duration"))

    def initialize_episode(self, sim: Sim, ids: np.ndarray) -> None:
        self.scale_geom(sim, "panel", ids, self.half_size[ids] / self.params.half_size)  # compiled at the parameter's size
        self.home[ids] = sim.goal[ids]
        self.phase[ids] = random_phase(sim.rng, len(ids), self.params.randomize_phase)
        if self.params.clear_start:
            self.phase[ids[self.in_doorway(ids)]] = 0.0  # the start of an opening
        self.mocap[ids] = self.home[ids] + self.is_open(sim)[ids, None] * self.lift  # where it is at t = 0

    def in_doorway(self, ids: np.ndarray) -> np.ndarray:
        """(k,) whether the robot's surface nearest the box's centre is in the box (or within DOORWAY of it)."""
        _, nearest = self.robot.nearest_surface(ids, self.home[ids])
        return np.abs(nearest - self.home[ids]).max(axis=1) < self.half_size[ids] + DOORWAY

    def seconds_into_period(self, sim: Sim) -> np.ndarray:
        return cycle_position(sim.time, self.period, self.phase) * self.period

    def is_open(self, sim: Sim) -> np.ndarray:
        return self.seconds_into_period(sim) < self.open_duration

    def before_step(self, sim: Sim) -> None:
        self.mocap[:] = self.home + self.is_open(sim)[:, None] * self.lift

    def after_step(self, sim: Sim) -> AttributeStep:
        p = self.params
        hit = self.touching(sim, "contact")
        penalized = hit
        if p.margin > 0:  # inside the box while it is about to close
            cycle = self.seconds_into_period(sim)
            closing = (cycle > self.open_duration - p.margin) & (cycle < self.open_duration)
            if p.margin_robot:  # the nearest part of the robot's surface to the box's centre is in the box
                _, nearest = self.robot.nearest_surface(self.all_ids, self.home)
                inside = np.abs(nearest - self.home).max(axis=1) < self.half_size
            else:
                d = self.robot.dim
                inside = np.abs(self.robot.ee_in_plane - self.home[:, :d]).max(axis=1) < self.half_size
            penalized = hit | (closing & inside)
        return AttributeStep(rewards={"hit": -p.hit_penalty * penalized}, violation=hit)

    def observe(self, sim: Sim) -> np.ndarray:
        d, p = self.robot.dim, self.params
        cycle = self.seconds_into_period(sim)
        is_open = cycle < self.open_duration
        to_toggle = np.where(is_open, self.open_duration - cycle, self.period - cycle)
        home = self.home[:, :d]
        parts = [home, home - self.robot.ee_in_plane, is_open[:, None], to_toggle[:, None]]
        if p.sees_nearest:
            _, nearest = self.robot.nearest_surface(self.all_ids, self.home)
            # the gap from that point to the box (0 inside it)
            gap = np.linalg.norm(np.maximum(np.abs(nearest - self.home) - self.half_size[:, None], 0.0), axis=1)
            parts += [home - nearest[:, :d], gap[:, None]]
        if p.sees_size:
            parts.append(self.half_size[:, None])
        return np.concatenate(parts, axis=1)


@hookimpl
def calnet_register_attributes(register):
    register(Door)
