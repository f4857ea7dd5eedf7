"""Is the target reachable without touching an obstacle? A probabilistic roadmap of joint space.

The robot's joint space is sampled (``Robot.sample_configs``), each sample's colliding geoms are
placed by forward kinematics, and each sample is joined to its nearest neighbours (both ways).
For a ball obstacle the free samples are those whose every geom keeps clear of it, and the target
is reachable when a free sample whose end effector touches it is connected to the start through
free samples (or, where too few samples touch it, one of the nearest few). Edges are not
checked between their ends, so a gap narrower than the sampling spacing may be missed or a thin
wall crossed: the answer is close, not exact. Obstacle placement uses it (``solvable = true``)
to keep only tasks that can be solved.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

if TYPE_CHECKING:
    from calnet_core.api.robot import Robot

CHUNK = 512  # rows of the pairwise-distance matrix computed at once
TARGET_SAMPLES = 8  # at least this many samples stand for the target's neighbourhood (see reachable)


def segment_offsets(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For segments a-b and points that broadcast against them (..., 3): b - a, the parameter t in
    [0, 1] of the segment's point nearest each point, and the offset from that point to it."""
    ab, ap = b - a, points - a
    t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    return ab, t, ap - t[..., None] * ab


def segment_gaps(points: np.ndarray, a: np.ndarray, b: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Distance from points (E, 3) to the surfaces of capsules a-b (S, G, 3) of radius (G,): (E, S)."""
    _, _, offset = segment_offsets(points[:, None, None, :], a[None], b[None])  # (E, S, G, 3)
    return (np.linalg.norm(offset, axis=-1) - radius).min(axis=-1)


class JointSpaceRoadmap:
    def __init__(self, robot: Robot, model: mujoco.MjModel, size: int | None = None, neighbours: int = 10, seed: int = 0):
        # 4,096 samples for two joints (a grid search of arm2d agrees on 98% of episodes); a third
        # joint needs 16,384 (with 4,096, arm3d's answers disagreed with 16,384's on 17% of episodes)
        size = size if size is not None else 4096 * 4 ** max(0, len(robot.joints) - 2)
        rng = np.random.default_rng([seed, 11])  # its own stream: building it changes no episode
        self.configs = robot.sample_configs(rng, size)
        data = mujoco.MjData(model)
        geoms, half, self.radius = robot.geom_segments()
        site = model.site(robot.prefix + "ee").id
        self.a = np.empty((size, len(geoms), 3))
        self.b = np.empty((size, len(geoms), 3))
        self.ee = np.empty((size, 3))
        for i, q in enumerate(self.configs):
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            centre, axis = data.geom_xpos[geoms], data.geom_xmat[geoms][:, [2, 5, 8]]
            self.a[i], self.b[i] = centre - half[:, None] * axis, centre + half[:, None] * axis
            self.ee[i] = data.site_xpos[site]
        self.neighbours = self._graph(neighbours)

    def _graph(self, k: int) -> np.ndarray:
        """(size, degree) neighbour indices, symmetric, padded with the node itself."""
        q = self.configs
        n = len(q)
        near = np.empty((n, k), dtype=np.int64)
        for lo in range(0, n, CHUNK):
            d = np.linalg.norm(q[lo : lo + CHUNK, None, :] - q[None, :, :], axis=-1)
            d[np.arange(len(d)), np.arange(lo, lo + len(d))] = np.inf
            near[lo : lo + CHUNK] = np.argpartition(d, k, axis=1)[:, :k]
        src = np.repeat(np.arange(n), k)
        edges = np.unique(np.concatenate([np.stack([src, near.ravel()], 1), np.stack([near.ravel(), src], 1)]), axis=0)
        degree = np.bincount(edges[:, 0], minlength=n)
        out = np.tile(np.arange(n)[:, None], (1, degree.max()))
        slot = np.arange(len(edges)) - np.repeat(np.cumsum(degree) - degree, degree)
        out[edges[:, 0], slot] = edges[:, 1]
        return out

    def reachable(
        self, start_qpos: np.ndarray, goal: np.ndarray, touch: float, centres: np.ndarray, radius: float | np.ndarray
    ) -> np.ndarray:
        """(E,) bool: can the robot go from ``start_qpos`` (E, nq) to touch ``goal`` (E, 3)
        (end effector within ``touch``) without touching a ball of ``radius`` (or (E, 1), one per
        ball) at ``centres`` (E, 3)?
        A breadth-first search from the start's nearest sample, through free samples only."""
        free = segment_gaps(centres, self.a, self.b, self.radius) > radius  # (E, S)
        start = np.linalg.norm(self.configs[None] - start_qpos[:, None], axis=-1).argmin(axis=1)
        # samples touching the target; where the sampling is too sparse for any (a 3-D arm), the
        # TARGET_SAMPLES nearest, within three times the touch distance
        d = np.linalg.norm(self.ee[None] - goal[:, None], axis=-1)
        near = np.partition(d, TARGET_SAMPLES, axis=1)[:, TARGET_SAMPLES - 1 : TARGET_SAMPLES]
        target = free & (d < np.clip(near, touch, 3 * touch))
        out = np.zeros(len(centres), dtype=bool)
        for e in range(len(centres)):
            if not free[e, start[e]] or not target[e].any():
                continue
            visited = np.zeros(len(self.configs), dtype=bool)
            frontier = start[e : e + 1]
            visited[frontier] = True
            while len(frontier) and not target[e, frontier].any():
                step = np.unique(self.neighbours[frontier])
                frontier = step[free[e, step] & ~visited[step]]
                visited[frontier] = True
            out[e] = len(frontier) > 0
        return out
