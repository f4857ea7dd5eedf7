"""The robot: what a robot plugin declares (its model, joints and workspace size).

A robot is a small typed object with a lifecycle the environment calls in order: ``build()``
(``mjcf()`` with actuators and sensors) once at build time, then ``bind(sim)`` once after
compiling, which makes the bound robot, ``robot.body`` (``calnet_core.api.body.RobotBody``):
live views, initial states, workspace points, surface geometry, the roadmap. A plugin declares
the class attributes below and implements ``mjcf`` and ``reach_radius``; the members of the bound
robot stay reachable from the robot, which is what attributes hold.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, Literal

import mujoco
import numpy as np
from pydantic import BaseModel, Field

from calnet_core.api.body import RobotBody
from calnet_core.util.checks import STRICT
from calnet_core.util.errors import IncompatibleError

if TYPE_CHECKING:
    from calnet_core.api.roadmap import JointSpaceRoadmap
    from calnet_core.api.sim import Sim

ControlMode = Literal["position", "force"]
InitMode = Literal["curriculum", "reverse"]


class RobotParams(BaseModel):
    """Parameters every robot accepts; robots extend this model."""

    model_config = STRICT
    position_step: float = Field(0.1, gt=0, le=10, description="largest joint target change per step, position mode (rad or m)")
    position_kp: float = Field(30.0, gt=0, le=10_000, description="stiffness of position actuators")
    force_scale: float = Field(1.0, gt=0, le=100, description="multiplies the force mode's gear")


@dataclass(frozen=True)
class StateField:
    """One named slice of an observation vector: what it is and how many numbers it has."""

    name: str
    size: int


class Robot(ABC):
    """Base of every robot plugin.

    Subclasses set ``name``, ``planar`` and ``home_qpos`` and implement ``mjcf`` and
    ``reach_radius``. The model they build must have a body ``base`` (the root of the robot's
    subtree, used for contact tests), a site ``ee`` (the end effector) whose geom is the one that
    touches targets, and one actuated joint per entry of ``joints``.
    """

    name: ClassVar[str]
    Params: ClassVar[type[RobotParams]] = RobotParams
    planar: ClassVar[bool]
    """True when the robot moves in the x-y plane; its end-effector state then has 2 numbers."""
    joints: ClassVar[tuple[str, ...]]
    home_qpos: ClassVar[tuple[float, ...]]
    default_goal: ClassVar[tuple[float, float, float]]
    """A reachable point: the target of a reaching task that does not name one."""
    ee_radius: ClassVar[float]
    """Radius of the end-effector geom; reaching counts a touch from its surface."""
    force_gear: ClassVar[tuple[float, ...]]
    """Largest force or torque of each joint's motor in force mode (N or N m)."""
    plane_z: ClassVar[float] = 0.0
    """Height of the plane a planar robot moves in (attributes put their objects there)."""

    view_center: ClassVar[tuple[float, float, float]] = (0.0, 0.0, 0.0)
    """Where the default camera looks."""
    view_extent: ClassVar[float] = 1.0
    """Half the width of the area the default camera shows (m)."""
    prefix: ClassVar[str] = "robot/"
    episode_state: ClassVar[tuple[str, ...] | None] = None
    """Names of the per-environment numpy arrays (first axis the environment, made in ``bind``)
    that hold this robot's episode state beyond the physics: a checkpoint saves them and a resume
    restores them in place. ``None`` (plugins written for API 1.0): every writable array attribute
    whose first axis is the environment, found by reflection."""

    def __init__(self, params: RobotParams | None = None, control: ControlMode = "position"):
        self.params = params if params is not None else self.Params()
        self.control: ControlMode = control
        self._body: RobotBody | None = None

    # --- build time -----------------------------------------------------------------------
    @abstractmethod
    def mjcf(self) -> mujoco.MjSpec:
        """The robot's own model, with local names: a body ``base`` (the root, whose subtree
        contact sensors watch), a site ``ee`` (the end effector) and one joint per entry of
        ``joints``. Actuators and the state sensors are added by ``build``."""

    def build(self) -> mujoco.MjSpec:
        """``mjcf()``, checked, with one actuator per joint for the control mode and the end
        effector's sensors (unless the robot added its own); the composer attaches it with ``prefix``."""
        spec = self.mjcf()
        missing = (
            ([] if spec.body("base") is not None else ["a body 'base'"])
            + ([] if spec.site("ee") is not None else ["a site 'ee'"])
            + [f"a joint {j!r}" for j in self.joints if spec.joint(j) is None]
        )
        if missing:
            raise IncompatibleError(
                f"robot {self.name!r}: mjcf() must define {', '.join(missing)}; found bodies {[b.name for b in spec.bodies]}"
            )
        if not list(spec.actuators):
            self.add_actuators(spec)
        if spec.sensor("ee_pos") is None:
            self.add_state_sensors(spec)
        return spec

    @property
    def dim(self) -> int:
        """Number of workspace coordinates the agent's state and objects use (2 or 3)."""
        return 2 if self.planar else 3

    @property
    def nu(self) -> int:
        return len(self.joints)

    def add_actuators(self, spec: mujoco.MjSpec) -> None:
        """Add one actuator per joint for the control mode: position servos or motors."""
        for joint, gear in zip(self.joints, self.force_gear, strict=True):
            if self.control == "position":
                act = spec.add_actuator(name=f"{joint}_servo", target=joint)
                act.trntype = mujoco.mjtTrn.mjTRN_JOINT
                act.set_to_position(kp=self.params.position_kp * gear, dampratio=1.0)
                act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
            else:
                act = spec.add_actuator(name=f"{joint}_motor", target=joint)
                act.trntype = mujoco.mjtTrn.mjTRN_JOINT
                act.set_to_motor()
                act.gear[0] = gear * self.params.force_scale
                act.ctrlrange = [-1.0, 1.0]
                act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE

    def add_state_sensors(self, spec: mujoco.MjSpec) -> None:
        spec.add_sensor(name="ee_pos", type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="ee")
        spec.add_sensor(name="ee_vel", type=mujoco.mjtSensor.mjSENS_FRAMELINVEL, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="ee")

    # --- state ----------------------------------------------------------------------------
    def state_fields(self) -> list[StateField]:
        """The agent state every attribute's observation starts with."""
        n = len(self.joints)
        return [StateField("qpos", n), StateField("qvel", n), StateField("ee_pos", self.dim), StateField("ee_vel", self.dim)]

    # --- initial states and the workspace -------------------------------------------------
    @abstractmethod
    def reach_radius(self) -> float:
        """Size of the workspace: the random level's terminal radius."""

    def sample_configs(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n joint configurations drawn uniformly over the joint ranges."""
        lo, hi = self.jnt_range[:, 0], self.jnt_range[:, 1]
        return rng.uniform(lo, hi, size=(n, len(self.joints)))

    # --- the bound robot --------------------------------------------------------------------
    def bind(self, sim: Sim) -> None:
        """Called once after compiling: make the bound robot (``body``) on the batch."""
        self._body = RobotBody(self, sim)
        self._body.survey(sim)

    @property
    def body(self) -> RobotBody:
        """The bound robot (``calnet_core.api.body``); there once ``bind`` ran."""
        if self._body is None:
            raise RuntimeError(f"robot {self.name}: not bound to a simulation yet (bind first)")
        return self._body

    # What attributes ask of the robot, answered by the bound robot (API 1.0 named them here).
    @property
    def qpos(self) -> np.ndarray:
        """(n, nu) joint positions, a live view."""
        return self.body.qpos

    @property
    def qvel(self) -> np.ndarray:
        return self.body.qvel

    @property
    def ctrl(self) -> np.ndarray:
        return self.body.ctrl

    @property
    def qfrc_applied(self) -> np.ndarray:
        return self.body.qfrc_applied

    @property
    def jnt_range(self) -> np.ndarray:
        """(nu, 2) joint ranges from the compiled model."""
        return self.body.jnt_range

    @property
    def jnt_limited(self) -> np.ndarray:
        return self.body.jnt_limited

    @property
    def root_body_name(self) -> str:
        return self.body.root_body_name

    @property
    def ee_pos(self) -> np.ndarray:
        """(n, 3) end-effector positions in the world."""
        return self.body.ee_pos

    @property
    def ee_vel(self) -> np.ndarray:
        return self.body.ee_vel

    @property
    def ee_in_plane(self) -> np.ndarray:
        """(n, dim) end-effector positions in the task's coordinates."""
        return self.body.ee_in_plane

    @property
    def ee_vel_in_plane(self) -> np.ndarray:
        return self.body.ee_vel_in_plane

    def agent_state(self) -> np.ndarray:
        return self.body.agent_state()

    def apply_action(self, action: np.ndarray) -> None:
        """Write controls for an (n, nu) action in [-1, 1]: joint targets or joint forces."""
        self.body.apply_action(action)

    def home_ee(self) -> np.ndarray:
        return self.body.home_ee()

    def workspace_points(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n reachable end-effector positions, (n, 3): where attributes may place objects."""
        return self.body.workspace_points(rng, n)

    def initial_qpos(self, rng: np.random.Generator, level: float, centers: np.ndarray, min_distance: float = 0.0) -> np.ndarray:
        """One configuration per center within level * reach_radius of it (``RobotBody.initial_qpos``)."""
        return self.body.initial_qpos(rng, level, centers, min_distance)

    def surface_distance(self, ids: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(k,) distance from each point to the robot's surface in environment ``ids[j]`` (``RobotBody``)."""
        return self.body.surface_distance(ids, points)

    def nearest_surface(self, ids: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.body.nearest_surface(ids, points)

    def geom_segments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.body.geom_segments()

    def roadmap(self) -> JointSpaceRoadmap:
        """The robot's joint-space roadmap (``calnet_core.api.roadmap``), built on first use."""
        return self.body.roadmap()
