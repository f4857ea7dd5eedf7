"""The attribute: one property of a task (paper, section III-A) with its own state, reward and model.

An attribute instance lives inside one composed environment and works on the whole batch at
once: every array has a leading environment dimension ``n``, and no method loops over
environments. The environment calls the lifecycle in this order, every hook a no-op by default:

- ``check(robot)`` at composition: raise :class:`IncompatibleError` if the robot does not fit;
- ``mjcf()`` then ``connect(spec)`` at build time: the attribute's own bodies (attached with the
  instance's prefix), then sensors that link them to the robot;
- ``bind(sim)`` once after compiling: keep views of the batch's arrays;
- ``initialize_episode(sim, ids)`` at each reset of the environments ``ids``, the reset-time hook:
  draw the episode's randomness and leave the state of ``ids`` as it is at t = 0 (where a moving
  body starts, the force at t = 0);
- ``before_step(sim)`` once per step, before physics, for all environments (it need not be
  idempotent; forces added with ``sim.add_joint_force`` last one step); ``after_step(sim)`` after
  physics, returning an :class:`AttributeStep`;
- ``observe(sim)``: the attribute's own part of its state s_i, laid out as ``state_fields()``.

A parameter that changes the task (an obstacle's radius, a door's period) declares the range its
modules are trained over with :class:`TrainRange`; run time code reads it per environment with
``self.value(name)``, since a task may draw it per episode.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar

import mujoco
import numpy as np
from pydantic import BaseModel

from calnet_core.api.robot import Robot, StateField
from calnet_core.util.checks import STRICT
from calnet_core.util.errors import IncompatibleError

if TYPE_CHECKING:
    from calnet_core.api.sim import Sim


@dataclass(frozen=True)
class TrainRange:
    """The range of a task parameter that this attribute's modules are trained over, as field metadata::

        radius: Annotated[float, TrainRange(0.05, 0.30)] = Field(0.15, gt=0, description="...")

    A training run draws the parameter from ``[low, high]`` for every environment at every episode
    (unless its config narrows or widens the range), and the module file records the range, so that
    ``calnet assemble`` can say when a task lies outside it. With ``of``, the range is a fraction of
    another parameter's value in the same episode (``TrainRange(0.0, 0.5, of="base")``: up to half
    the base). The parameter's own default is the task's value when nothing is drawn.
    """

    low: float
    high: float
    of: str | None = None

    def __post_init__(self) -> None:
        if not self.low <= self.high:
            raise ValueError(f"a TrainRange needs low <= high, found ({self.low}, {self.high})")

    def text(self) -> str:
        span = f"{self.low:g}-{self.high:g}"
        return f"{span} of {self.of}" if self.of else span


class AttributeParams(BaseModel):
    """Base of attribute parameter models: unknown fields are an error, every field has a default."""

    model_config = STRICT

    @classmethod
    def train_ranges(cls) -> dict[str, TrainRange]:
        """The declared training range of each parameter that has one (``TrainRange`` metadata)."""
        return {name: m for name, info in cls.model_fields.items() for m in info.metadata if isinstance(m, TrainRange)}


@dataclass
class AttributeStep:
    """What an attribute reports after a step, one entry per environment.

    ``rewards`` are named terms; the environment's reward is the sum of every instance's terms.
    ``success`` is set by attributes that define task success (the base); ``violation`` by those
    whose requirement can be broken (a collision, a door hit, a speed over the limit).
    """

    rewards: dict[str, np.ndarray]
    terminated: np.ndarray | None = None
    success: np.ndarray | None = None
    violation: np.ndarray | None = None
    info: dict[str, np.ndarray] = field(default_factory=dict)


class Attribute:
    """Base of every attribute plugin. Subclasses set ``name`` and ``Params`` and override hooks."""

    name: ClassVar[str]
    Params: ClassVar[type[AttributeParams]] = AttributeParams
    is_base: ClassVar[bool] = False
    """True for an attribute that can stand first in a task: it sets ``sim.goal``."""
    reward_terms: ClassVar[tuple[str, ...]] = ()
    """Names of the reward terms ``after_step`` returns (declared, so they can be listed)."""
    has_violation: ClassVar[bool] = False
    violation_label: ClassVar[str] = "violation"
    """What a violation is called in evaluation reports ('collision', 'door hit')."""
    description: ClassVar[str] = ""
    episode_state: ClassVar[tuple[str, ...] | None] = None
    """Names of the per-environment numpy arrays (first axis the environment, made in ``bind``)
    that hold this attribute's episode state beyond the physics: a checkpoint saves them and a resume
    restores them in place. ``None`` (plugins written for API 1.0): every writable array attribute
    whose first axis is the environment, found by reflection."""

    def __init__(self, params: AttributeParams, instance: str, robot: Robot):
        self.params = params
        self.instance = instance
        self.prefix = f"{instance}/"
        self.robot = robot
        self.ranges: dict[str, TrainRange] = {}
        """The parameters this instance draws per episode, and their ranges (set at composition)."""
        self.values: dict[str, np.ndarray] = {}
        """Per environment, the current episode's value of each ranged parameter (set by the
        environment before ``bind`` and at each reset, before ``initialize_episode``)."""

    def value(self, name: str) -> np.ndarray:
        """(n,) this episode's value of the ranged parameter ``name`` in each environment: the
        parameter itself where the task draws nothing, else each environment's draw."""
        try:
            return self.values[name]
        except KeyError:
            declared = ", ".join(self.values) or "none"
            raise KeyError(f"{name!r} is not a ranged parameter of {self.name!r} (declared with TrainRange: {declared})") from None

    # --- composition and build -------------------------------------------------------------
    def check(self, robot: Robot) -> None:
        """Raise IncompatibleError if this attribute cannot work on ``robot``."""

    def mjcf(self) -> mujoco.MjSpec | None:
        """The attribute's own bodies with local names, or None. Attached with ``self.prefix``."""
        return None

    def connect(self, spec: mujoco.MjSpec) -> None:
        """Add elements that refer to both the robot and this attribute (contact sensors)."""

    def state_fields(self) -> list[StateField]:
        """The attribute's own part of s_i; the agent state comes before it."""
        return []

    # --- run time ------------------------------------------------------------------------
    def bind(self, sim: Sim) -> None:
        """Called once after compiling."""

    def initialize_episode(self, sim: Sim, ids: np.ndarray) -> None:
        """Randomize this attribute for the environments ``ids`` (an index array)."""

    def before_step(self, sim: Sim) -> None:
        """Called after the action is written and before physics."""

    def after_step(self, sim: Sim) -> AttributeStep:
        """Rewards, terminations and flags of the step just taken."""
        return AttributeStep(rewards={})

    def observe(self, sim: Sim) -> np.ndarray:
        """(n, sum of state_fields sizes) float array."""
        return np.zeros((sim.n, 0))

    def present(self, sim: Sim) -> np.ndarray | None:
        """(n,) whether this instance is in each environment's current episode, or None: always. An
        instance that is not (an obstacle that found no place) has nothing for its module to do, and
        an assembled cascade skips that module there (``Cascade.act``'s ``present``)."""
        return None

    def goal_clearance(self) -> float:
        """For a base attribute: the distance from the goal within which an episode starts already
        solved. The reverse curriculum starts beyond it (a start on the target is no start)."""
        return 0.0

    # --- helpers for subclasses ------------------------------------------------------------
    def name_of(self, local: str) -> str:
        """The compiled model's name of one of this attribute's elements."""
        return self.prefix + local

    def mocap_pos(self, sim: Sim, body: str) -> np.ndarray:
        """A live (n, 3) view of the position of this attribute's mocap ``body`` (write to move it)."""
        return sim.batch.bind("mocap_pos")[:, self._mocap_id(sim, body)]

    def mocap_quat(self, sim: Sim, body: str) -> np.ndarray:
        """A live (n, 4) view of the orientation (w, x, y, z) of this attribute's mocap ``body``."""
        return sim.batch.bind("mocap_quat")[:, self._mocap_id(sim, body)]

    def _mocap_id(self, sim: Sim, body: str) -> int:
        mocap_id = int(sim.model.body(self.name_of(body)).mocapid[0])
        if mocap_id < 0:
            raise IncompatibleError(
                f"attribute {self.instance!r}: body {body!r} is not a mocap body; expected "
                "spec.worldbody.add_body(name=..., mocap=True) in mjcf()"
            )
        return mocap_id

    def body_pose(self, sim: Sim, body: str) -> tuple[np.ndarray, np.ndarray]:
        """(n, 3) world position and (n, 4) orientation of any body of the model, by full name
        (``self.name_of("local")`` for yours, ``self.robot.prefix + "base"`` for the robot's),
        as of the step just taken (read-only)."""
        index = sim.model.body(body).id
        return sim.batch.bind("xpos")[:, index], sim.batch.bind("xquat")[:, index]

    def touching(self, sim: Sim, sensor: str) -> np.ndarray:
        """(n,) bool: does the robot touch what the contact sensor ``sensor`` (made with
        ``contact_sensor`` in ``connect``) watches, after the step just taken."""
        cache = self.__dict__.setdefault("_contact_views", {})
        if sensor not in cache:
            cache[sensor] = sim.batch.sensor(self.name_of(sensor)).data
        return cache[sensor][:, 0] > 0

    def scale_geom(self, sim: Sim, geom: str, ids: np.ndarray, scale: np.ndarray) -> None:
        """Scale this attribute's ``geom`` in the environments ``ids`` against its compiled size, by
        ``scale``: (k,) the same along every axis (a ball's radius drawn each episode), or (k, 3) per
        size component (a wall's length alone). Its size, bounding box and bounding sphere follow, per
        environment; a no-op while every scale is 1 and the geom was never scaled."""
        index = sim.model.geom(self.name_of(geom)).id
        k = len(ids)
        scale = np.asarray(scale, dtype=float)
        scale = np.broadcast_to(scale.reshape(k, 1) if scale.ndim < 2 else scale, (k, 3))
        if sim.batch.expanded("geom_size") is None and np.all(scale == 1.0):
            return
        size, rbound, aabb = (sim.batch.expand(f) for f in ("geom_size", "geom_rbound", "geom_aabb"))
        size[ids, index] = sim.model.geom_size[index] * scale
        rbound[ids, index] = sim.model.geom_rbound[index] * scale.max(axis=1)  # a bound, exact for a uniform scale
        aabb[ids, index, :3] = sim.model.geom_aabb[index, :3] * scale
        aabb[ids, index, 3:] = sim.model.geom_aabb[index, 3:] * scale

    @staticmethod
    def yaw_quat(angle: np.ndarray) -> np.ndarray:
        """(n, 4) quaternions (w, x, y, z) of rotations by ``angle`` (n,) radians about the z axis."""
        half = 0.5 * np.asarray(angle, dtype=float)
        return np.stack([np.cos(half), np.zeros_like(half), np.zeros_like(half), np.sin(half)], axis=-1)

    def contact_sensor(self, spec: mujoco.MjSpec, local_name: str, geom: str) -> None:
        """Add a sensor that reports whether any robot geom touches this attribute's ``geom``."""
        spec.add_sensor(
            name=self.name_of(local_name),
            type=mujoco.mjtSensor.mjSENS_CONTACT,
            objtype=mujoco.mjtObj.mjOBJ_XBODY,
            objname=self.robot.prefix + "base",
            reftype=mujoco.mjtObj.mjOBJ_GEOM,
            refname=self.name_of(geom),
            intprm=[1, 1, 1],  # data=found, reduce=mindist, one slot
        )
