"""Can the target be reached at all without touching an obstacle? A grid search of free space.

For each evaluation episode's initial state (the same episodes as ``calnet eval --seed``), the
robot's free space is gridded and flood-filled from the start: ball2d in the plane (the ball's
centre, obstacles grown by the ball's radius), arm2d in joint space (upper arm, forearm and
fingertip against each obstacle). An episode is feasible when a free cell touching the target is
connected to the start; one whose start is already in contact counts as 'starts in contact'.
An obstacle put aside (off the plane) is left out; an episode with none left is counted apart. The grid is 0.01 m (ball2d) or 1.5 degrees
(arm2d), so a gap narrower than a cell may be missed: the fractions are close, not exact.

    python examples/obstacle_feasibility.py --robot arm2d                # one obstacle on the way
    python examples/obstacle_feasibility.py --robot arm2d --solvable     # placed with solvable = true
    python examples/obstacle_feasibility.py --robot ball2d --obstacles 3   # the composition task
    python examples/obstacle_feasibility.py --robot arm3d --episodes 100   # by calnet's roadmap, not a grid
"""

from __future__ import annotations

import argparse

import numpy as np

from calnet_core import BatchEnv
from calnet_core.apps.composition import composition_task
from calnet_core.tasks.task import AttributeSpec, TaskSpec

ARM2D_LINKS, ARM2D_LINK_RADIUS, ARM2D_JOINT2 = (0.5, 0.4), 0.025, 2.7


def flood(free: np.ndarray, start: tuple[int, int], target: np.ndarray) -> bool:
    reach = np.zeros_like(free)
    reach[start] = free[start]
    while reach.any():
        grown = reach.copy()
        grown[1:] |= reach[:-1]
        grown[:-1] |= reach[1:]
        grown[:, 1:] |= reach[:, :-1]
        grown[:, :-1] |= reach[:, 1:]
        grown &= free
        if (grown & target).any():
            return True
        if (grown == reach).all():
            return False
        reach = grown
    return False


def segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(a + t[..., None] * ab - p, axis=-1)


class Ball2D:
    def __init__(self, ee_radius: float, cell: float = 0.01):
        self.xs = np.arange(-1.0, 1.0 + 1e-9, cell)
        self.x, self.y = np.meshgrid(self.xs, self.xs, indexing="ij")
        self.ee_radius = ee_radius

    def index(self, point: np.ndarray) -> tuple[int, int]:
        k = np.clip(np.rint((point[:2] + 1.0) / (self.xs[1] - self.xs[0])).astype(int), 0, len(self.xs) - 1)
        return int(k[0]), int(k[1])

    def check(self, obs: dict[str, np.ndarray], row: int, obstacles: list[tuple[np.ndarray, float]], touch: float) -> str:
        start, goal = obs["reaching"][row, 4:6], obs["reaching"][row, 8:10]
        free = np.ones(self.x.shape, dtype=bool)
        for centre, radius in obstacles:
            free &= np.hypot(self.x - centre[0], self.y - centre[1]) > radius + self.ee_radius
        if not free[self.index(start)]:
            return "starts in contact"
        target = np.hypot(self.x - goal[0], self.y - goal[1]) < touch
        return "feasible" if flood(free, self.index(start), target) else "blocked"


class Arm2D:
    def __init__(self, ee_radius: float, cells: int = 241):
        self.q1, self.q2 = np.linspace(-np.pi, np.pi, cells), np.linspace(-ARM2D_JOINT2, ARM2D_JOINT2, cells)
        q1, q2 = np.meshgrid(self.q1, self.q2, indexing="ij")
        l1, l2 = ARM2D_LINKS
        self.elbow = np.stack([l1 * np.cos(q1), l1 * np.sin(q1)], -1)
        self.ee = self.elbow + np.stack([l2 * np.cos(q1 + q2), l2 * np.sin(q1 + q2)], -1)
        self.ee_radius = ee_radius

    def index(self, q: np.ndarray) -> tuple[int, int]:
        n = len(self.q1) - 1
        return round(float(q[0] + np.pi) / (2 * np.pi) * n), round(float(q[1] + ARM2D_JOINT2) / (2 * ARM2D_JOINT2) * n)

    def check(self, obs: dict[str, np.ndarray], row: int, obstacles: list[tuple[np.ndarray, float]], touch: float) -> str:
        q, goal = obs["reaching"][row, 0:2], obs["reaching"][row, 8:10]
        free = np.ones(self.ee.shape[:2], dtype=bool)
        for centre, radius in obstacles:
            free &= segment_distance(centre, np.zeros_like(self.elbow), self.elbow) > radius + ARM2D_LINK_RADIUS
            free &= segment_distance(centre, self.elbow, self.ee) > radius + ARM2D_LINK_RADIUS
            free &= np.linalg.norm(self.ee - centre, axis=-1) > radius + self.ee_radius
        if not free[self.index(q)]:
            return "starts in contact"
        target = np.linalg.norm(self.ee - goal, axis=-1) < touch
        return "feasible" if flood(free, self.index(q), target) else "blocked"


class ByRoadmap:
    """Any robot, by calnet's joint-space roadmap (calnet_core.api.roadmap; 16,384 samples for three joints)."""

    def __init__(self, env: BatchEnv):
        self.env = env

    def check(self, obs: dict[str, np.ndarray], row: int, obstacles: list[tuple[np.ndarray, float]], touch: float) -> str:
        robot, rows = self.env.robot, np.array([row])
        centres = [np.append(c, robot.plane_z) if robot.planar else c for c, _ in obstacles]
        if any(robot.surface_distance(rows, c[None])[0] <= r for c, (_, r) in zip(centres, obstacles, strict=True)):
            return "starts in contact"
        reachable = [
            robot.roadmap().reachable(robot.qpos[rows].copy(), self.env.sim.goal[rows], touch, c[None], r)[0]
            for c, (_, r) in zip(centres, obstacles, strict=True)
        ]
        return "feasible" if all(reachable) else "blocked"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--robot",
        choices=["ball2d", "arm2d", "arm3d"],
        default="arm2d",
        help="arm3d: by calnet's joint-space roadmap instead of a grid (approximate)",
    )
    parser.add_argument("--obstacles", type=int, default=1, help="ball2d: 1-3, placed as in the composition task")
    parser.add_argument("--solvable", action="store_true", help="arm2d: the obstacle's solvable placement")
    parser.add_argument("--episodes", type=int, default=400)
    parser.add_argument("--seed", type=int, default=1000)
    args = parser.parse_args()
    if args.robot == "ball2d":
        task = composition_task(["obstacle"] * args.obstacles)
    else:
        task = TaskSpec(
            robot=args.robot,
            control="position",
            attributes=[AttributeSpec(name="reaching"), AttributeSpec(name="obstacle", params={"solvable": args.solvable})],
        )
    num_envs = 50
    env = BatchEnv(task, num_envs, seed=args.seed)
    radii = {a.instance: a.params.radius for a in env.task.attributes if a.name == "obstacle"}
    touch = next(a for a in env.task.attributes if a.name == "reaching").params.target_radius + env.robot.ee_radius
    space = {"ball2d": lambda: Ball2D(env.robot.ee_radius), "arm2d": lambda: Arm2D(env.robot.ee_radius), "arm3d": lambda: ByRoadmap(env)}[
        args.robot
    ]()
    agent = 2 * env.robot.nu + 2 * env.robot.dim  # qpos, qvel, ee position and velocity come first
    counts: dict[str, int] = {}
    for batch in range(-(-args.episodes // num_envs)):
        obs, _ = env.reset(seed=args.seed + batch)  # fresh initial states: the physics is not needed
        for row in range(num_envs):
            at = slice(agent, agent + env.robot.dim)  # an attribute's first field: the obstacle's or the target's position
            obstacles = [
                (obs[i][row, at], r) for i, r in radii.items() if not np.allclose(obs[i][row, at], obs["reaching"][row, at])
            ]  # put aside: shown at the goal
            verdict = space.check(obs, row, obstacles, touch) if obstacles else "no obstacle (put aside)"
            counts[verdict] = counts.get(verdict, 0) + 1
    total = sum(counts.values())
    print(f"{args.robot}, {len(radii)} obstacle(s), {total} initial states (seed {args.seed}):")
    for verdict in ("feasible", "blocked", "starts in contact", "no obstacle (put aside)"):
        print(f"  {verdict:24s} {counts.get(verdict, 0) / total:6.1%}")


if __name__ == "__main__":
    main()
