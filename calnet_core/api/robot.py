"""The robot: the agent of every task, with its MJCF, state, action mapping and initial states.

A robot is a small typed object with a lifecycle the environment calls in order:
``mjcf()`` once at build time, ``bind(sim)`` once after compiling, ``initial_state(...)`` at each
episode start, ``apply_action(sim, action)`` before each step. Subclasses declare the model and
the joints; the rest (control modes, state, random-level sampling) is shared here.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, Literal

import mujoco
import numpy as np
from pydantic import BaseModel, Field

from calnet_core.api.roadmap import JointSpaceRoadmap, segment_offsets
from calnet_core.util.checks import STRICT
from calnet_core.util.errors import IncompatibleError

if TYPE_CHECKING:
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
    force_gear: ClassVar[tuple[float, ...]]
    """Largest force or torque of each joint's motor in force mode (N or N m)."""
    """Radius of the end-effector geom; reaching counts a touch from its surface."""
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
        self._sim: Sim | None = None
        self._roadmap: JointSpaceRoadmap | None = None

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

    def bind(self, sim: Sim) -> None:
        """Called once after compiling: keep live views of the batch's arrays."""
        model = sim.model
        if model.nq != len(self.joints) or model.nu != len(self.joints):
            raise RuntimeError(
                f"robot {self.name}: expected nq = nu = {len(self.joints)}, found nq={model.nq}, "
                f"nu={model.nu}; attributes may add only jointless (mocap) bodies"
            )
        self._sim = sim
        b = sim.batch
        self.qpos, self.qvel, self.ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self.qfrc_applied = b.bind("qfrc_applied")
        self._ee_pos = b.sensor(self.prefix + "ee_pos").data
        self._ee_vel = b.sensor(self.prefix + "ee_vel").data
        self.jnt_range = np.array([model.joint(self.prefix + j).range for j in self.joints])
        self.jnt_limited = np.array([bool(model.joint(self.prefix + j).limited) for j in self.joints])
        self.root_body_name = self.prefix + "base"
        self._configs, self._config_ee = self._reachable_table(model, sim.rng)
        self._bind_geoms(sim)
        self._home_distance = np.linalg.norm(self._config_ee - self._config_ee[0], axis=1)
        self._home_inside: tuple[float, np.ndarray] | None = None  # (radius, which rows lie within it of home)

    def _bind_geoms(self, sim: Sim) -> None:
        model = sim.model
        own = [b for b in range(model.nbody) if model.body(b).name.startswith(self.prefix)]
        geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] in own and (model.geom_contype[g] or model.geom_conaffinity[g])]
        kind = model.geom_type[geoms]
        capsule = np.isin(kind, [mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER])
        exact = capsule | (kind == mujoco.mjtGeom.mjGEOM_SPHERE)
        self._geom_ids = np.array(geoms, dtype=int)
        self._geom_half = np.where(capsule, model.geom_size[geoms, 1], 0.0)
        self._geom_radius = np.where(exact, model.geom_size[geoms, 0], model.geom_rbound[geoms])
        self._geom_xpos, self._geom_xmat = sim.batch.bind("geom_xpos"), sim.batch.bind("geom_xmat")

    def roadmap(self) -> JointSpaceRoadmap:
        """The robot's joint-space roadmap (``calnet_core.api.roadmap``), built on first use."""
        if self._roadmap is None:
            if self._sim is None:
                raise RuntimeError(f"robot {self.name}: the roadmap needs a bound simulation (bind first)")
            self._roadmap = JointSpaceRoadmap(self, self._sim.model)
        return self._roadmap

    def surface_distance(self, ids: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(k,) distance from each point (k, 3) to the robot's surface in environment ``ids[j]``,
        as of the last step or reset (negative inside): every geom of the robot that collides,
        spheres, capsules and cylinders (as capsules) exactly, other shapes by their bounding
        sphere. Attributes use it to keep objects clear of the whole robot, not only its end effector."""
        _, _, _, offset = self._geom_offsets(ids, points)
        return (np.linalg.norm(offset, axis=-1) - self._geom_radius[None, :]).min(axis=1)

    def nearest_surface(self, ids: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``surface_distance`` and, (k, 3), the point of the robot's surface nearest each point."""
        a, ab, t, offset = self._geom_offsets(ids, points)
        length = np.linalg.norm(offset, axis=-1)
        gap = length - self._geom_radius[None, :]
        best = gap.argmin(axis=1)
        rows = np.arange(len(points))
        direction = offset[rows, best] / np.maximum(length[rows, best], 1e-12)[:, None]
        nearest = a[rows, best] + t[rows, best][:, None] * ab[rows, best] + self._geom_radius[best][:, None] * direction
        return gap[rows, best], nearest

    def geom_segments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The robot's colliding geoms as capsules: model geom ids (G,), half lengths along their
        local z (G,; 0 for a sphere) and radii (G,; the bounding sphere's for other shapes)."""
        return self._geom_ids, self._geom_half, self._geom_radius

    def _geom_offsets(self, ids: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, ...]:
        """Each geom's axis segment a + t (b - a) nearest each point, and the offset from it."""
        g = self._geom_ids
        centre = self._geom_xpos[ids][:, g]  # (k, G, 3)
        axis = self._geom_xmat[ids][:, g][..., [2, 5, 8]]  # local z in the world
        half = self._geom_half[None, :, None] * axis
        a = centre - half
        ab, t, offset = segment_offsets(points[:, None, :], a, centre + half)
        return a, ab, t, offset

    @property
    def ee_pos(self) -> np.ndarray:
        """(n, 3) end-effector positions in the world."""
        return self._ee_pos

    @property
    def ee_vel(self) -> np.ndarray:
        return self._ee_vel

    @property
    def ee_in_plane(self) -> np.ndarray:
        """(n, dim) end-effector positions in the task's coordinates: x, y for a planar robot, x, y, z otherwise."""
        return self._ee_pos[:, : self.dim]

    @property
    def ee_vel_in_plane(self) -> np.ndarray:
        return self._ee_vel[:, : self.dim]

    def agent_state(self) -> np.ndarray:
        d = self.dim
        return np.concatenate([self.qpos, self.qvel, self._ee_pos[:, :d], self._ee_vel[:, :d]], axis=1)

    # --- actions --------------------------------------------------------------------------
    def apply_action(self, action: np.ndarray) -> None:
        """Write controls for an (n, nu) action in [-1, 1]: joint targets or joint forces."""
        a = np.clip(action, -1.0, 1.0)
        if self.control == "position":
            target = self.qpos + self.params.position_step * a
            lo, hi = self.jnt_range[:, 0], self.jnt_range[:, 1]
            self.ctrl[:] = np.where(self.jnt_limited, np.clip(target, lo, hi), target)
        else:
            self.ctrl[:] = a

    # --- initial states and the workspace -------------------------------------------------
    @abstractmethod
    def reach_radius(self) -> float:
        """Size of the workspace: the random level's terminal radius."""

    def sample_configs(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n joint configurations drawn uniformly over the joint ranges."""
        lo, hi = self.jnt_range[:, 0], self.jnt_range[:, 1]
        return rng.uniform(lo, hi, size=(n, len(self.joints)))

    def _reachable_table(self, model: mujoco.MjModel, rng: np.random.Generator, size: int = 4096) -> tuple[np.ndarray, np.ndarray]:
        """Joint configurations and the end-effector position of each, by forward kinematics.

        Initial states within a radius of a point are drawn from this table, which serves any
        robot without inverse kinematics. Row 0 is the home configuration.
        """
        configs = np.vstack([np.asarray(self.home_qpos), self.sample_configs(rng, size - 1)])
        data = mujoco.MjData(model)
        site = model.site(self.prefix + "ee").id
        ee = np.empty((size, 3))
        for i, q in enumerate(configs):
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            ee[i] = data.site_xpos[site]
        return configs, ee

    def home_ee(self) -> np.ndarray:
        return self._config_ee[0].copy()

    def workspace_points(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n reachable end-effector positions, (n, 3): where attributes may place objects."""
        return self._config_ee[rng.integers(0, len(self._config_ee), size=n)].copy()

    def initial_qpos(self, rng: np.random.Generator, level: float, centers: np.ndarray, min_distance: float = 0.0) -> np.ndarray:
        """One configuration per center whose end effector lies within level * reach_radius of it,
        and farther than ``min_distance`` (the reverse curriculum keeps clear of the target).

        level 0 gives the configuration nearest the center (almost fixed); level 1 covers the
        workspace. Curriculum learning centers on the home position, reverse curriculum on the
        target. When no configuration lies in that ring, the nearest one beyond ``min_distance``.
        """
        radius = max(level, 0.0) * self.reach_radius()
        keys = rng.random((len(centers), len(self._config_ee)))
        if min_distance <= 0 and np.all(centers == self._config_ee[0]):  # around home: distances computed once
            if self._home_inside is None or self._home_inside[0] != radius:  # a radius holds for many resets
                self._home_inside = (radius, self._home_distance <= radius)
            inside = self._home_inside[1]
            if inside.any():  # the same pick as below: the others' keys are -1 (a where, not a gather of the keys)
                return self._configs[np.where(inside, keys, -1.0).argmax(axis=1)]
            return self._configs[np.full(len(centers), self._home_distance.argmin())]
        d = np.linalg.norm(self._config_ee[None, :, :] - centers[:, None, :], axis=2)
        # a uniform pick among the rows inside the radius: the largest random key among them
        allowed = d > min_distance if min_distance > 0 else np.ones_like(d, dtype=bool)
        keys = np.where((d <= radius) & allowed, keys, -1.0)
        nearest = np.where(allowed, d, np.inf).argmin(axis=1)
        pick = np.where(keys.max(axis=1) >= 0, keys.argmax(axis=1), nearest)
        return self._configs[pick]  # an index array's pick is a copy already
