"""The bound robot: what the environment computes from a robot's declaration once its model
is compiled, for the environment and for attributes.

A robot plugin declares its model and joints (``calnet_core.api.robot.Robot``); ``Robot.bind``
makes a ``RobotBody`` of it, reachable as ``robot.body``, and the robot answers the members below
for attributes (``self.robot.ee_pos``, ``self.robot.workspace_points(...)``) by asking it:

- live views of the batch's arrays: ``qpos``, ``qvel``, ``ctrl``, ``qfrc_applied``, the end
  effector's ``ee_pos`` and ``ee_vel`` (and their in-plane parts), the agent state, the action
  mapping;
- the reachable table, from forward kinematics of sampled configurations: initial states within a
  radius of a point (``initial_qpos``), workspace points, the home end-effector position;
- the surface geometry of the robot's colliding geoms (``surface_distance``, ``nearest_surface``)
  and its joint-space roadmap (``roadmap``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from calnet_core.api.roadmap import JointSpaceRoadmap, segment_offsets

if TYPE_CHECKING:
    from calnet_core.api.robot import Robot
    from calnet_core.api.sim import Sim


class RobotBody:
    """A robot bound to a compiled batch of ``sim.n`` simulations."""

    def __init__(self, robot: Robot, sim: Sim):
        """Live views of the batch's arrays and the joints' ranges; ``survey`` then computes the rest."""
        self.robot = robot
        model = sim.model
        if model.nq != len(self.robot.joints) or model.nu != len(self.robot.joints):
            raise RuntimeError(
                f"robot {self.robot.name}: expected nq = nu = {len(self.robot.joints)}, found nq={model.nq}, "
                f"nu={model.nu}; attributes may add only jointless (mocap) bodies"
            )
        self.sim = sim
        self._roadmap: JointSpaceRoadmap | None = None
        b = sim.batch
        self.qpos, self.qvel, self.ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self.qfrc_applied = b.bind("qfrc_applied")
        self._ee_pos = b.sensor(self.robot.prefix + "ee_pos").data
        self._ee_vel = b.sensor(self.robot.prefix + "ee_vel").data
        self.jnt_range = np.array([model.joint(self.robot.prefix + j).range for j in self.robot.joints])
        self.jnt_limited = np.array([bool(model.joint(self.robot.prefix + j).limited) for j in self.robot.joints])
        self.root_body_name = self.robot.prefix + "base"

    def survey(self, sim: Sim) -> None:
        """The reachable table (initial states, workspace points) and the surface geometry. Apart
        from ``__init__`` because the table samples the robot's configurations, which may read the
        joints' ranges through the robot (``robot.body`` is set by then)."""
        model = sim.model
        self._configs, self._config_ee = self._reachable_table(model, sim.rng)
        self._bind_geoms(sim)
        self._home_distance = np.linalg.norm(self._config_ee - self._config_ee[0], axis=1)
        self._home_inside: tuple[float, np.ndarray] | None = None  # (radius, which rows lie within it of home)

    def _bind_geoms(self, sim: Sim) -> None:
        model = sim.model
        own = [b for b in range(model.nbody) if model.body(b).name.startswith(self.robot.prefix)]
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
            self._roadmap = JointSpaceRoadmap(self.robot, self.sim.model)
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
        return self._ee_pos[:, : self.robot.dim]

    @property
    def ee_vel_in_plane(self) -> np.ndarray:
        return self._ee_vel[:, : self.robot.dim]

    def agent_state(self) -> np.ndarray:
        d = self.robot.dim
        return np.concatenate([self.qpos, self.qvel, self._ee_pos[:, :d], self._ee_vel[:, :d]], axis=1)

    # --- actions --------------------------------------------------------------------------
    def apply_action(self, action: np.ndarray) -> None:
        """Write controls for an (n, nu) action in [-1, 1]: joint targets or joint forces."""
        a = np.clip(action, -1.0, 1.0)
        if self.robot.control == "position":
            target = self.qpos + self.robot.params.position_step * a
            lo, hi = self.jnt_range[:, 0], self.jnt_range[:, 1]
            self.ctrl[:] = np.where(self.jnt_limited, np.clip(target, lo, hi), target)
        else:
            self.ctrl[:] = a

    def _reachable_table(self, model: mujoco.MjModel, rng: np.random.Generator, size: int = 4096) -> tuple[np.ndarray, np.ndarray]:
        """Joint configurations and the end-effector position of each, by forward kinematics.

        Initial states within a radius of a point are drawn from this table, which serves any
        robot without inverse kinematics. Row 0 is the home configuration.
        """
        configs = np.vstack([np.asarray(self.robot.home_qpos), self.robot.sample_configs(rng, size - 1)])
        data = mujoco.MjData(model)
        site = model.site(self.robot.prefix + "ee").id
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
        radius = max(level, 0.0) * self.robot.reach_radius()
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
