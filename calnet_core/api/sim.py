"""The run-time context every robot and attribute of one batched environment shares."""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
from mujoco import batch as mjbatch

from calnet_core.api.robot import InitMode, Robot


@dataclass
class Sim:
    """n simulations of one compiled model, and the per-episode facts attributes may read.

    ``goal`` is set by the base attribute at each reset (the point to reach); ``start`` is the
    end-effector position at the episode's start. Both are (n, 3).
    """

    model: mujoco.MjModel
    batch: mjbatch.Batch
    robot: Robot
    rng: np.random.Generator
    dt: float
    substeps: int
    random_level: float = 1.0
    init_mode: InitMode = "curriculum"
    steps: np.ndarray = field(init=False)
    goal: np.ndarray = field(init=False)
    start: np.ndarray = field(init=False)
    _applied: tuple[np.ndarray, np.ndarray] | None = field(init=False, default=None, repr=False)

    def __post_init__(self) -> None:
        n = self.batch.nsim
        self.steps = np.zeros(n, dtype=np.int64)
        self.goal = np.zeros((n, 3))
        self.start = np.zeros((n, 3))

    @property
    def n(self) -> int:
        return self.batch.nsim

    @property
    def time(self) -> np.ndarray:
        """(n,) seconds since each environment's episode started."""
        return self.steps * self.dt

    # --- effects attributes add to (the environment clears them before each before_step pass) ---
    def add_joint_force(self, force: np.ndarray) -> None:
        """Add an (n, nu) generalized force on the robot's joints for this step. Several
        attributes may add; none overwrites another's."""
        self.batch.bind("qfrc_applied")[:] += force

    def add_body_force(self, body: str, force: np.ndarray, torque: np.ndarray | None = None) -> None:
        """Add an (n, 3) world-frame force (and torque) at the center of mass of ``body`` (a full
        model name, e.g. the robot's ``robot/base`` or an attribute's ``name_of(...)``)."""
        index = self.model.body(body).id
        wrench = self.batch.bind("xfrc_applied")
        wrench[:, index, :3] += force
        if torque is not None:
            wrench[:, index, 3:] += torque

    def clear_applied(self) -> None:
        """Zero the forces of the last step (called by the environment before ``before_step``)."""
        if self._applied is None:  # the views, bound once (binding by name costs more than the zeroing)
            self._applied = (self.batch.bind("qfrc_applied"), self.batch.bind("xfrc_applied"))
        for forces in self._applied:
            forces[...] = 0.0

    def plane(self, points: np.ndarray) -> np.ndarray:
        """Put points on the plane of a planar robot; leave them alone for a spatial one."""
        if self.robot.planar:
            points = points.copy()
            points[..., 2] = self.robot.plane_z
        return points
