"""Where three obstacle modules in series fail: what each stage adds to the action in the last
state of every episode that does not reach the target (one episode per environment, 400
environments, seed 1000), split along the direction to the target and across it; where the
obstacles then are; and how often an episode fails by the length of its way (start to target).

    python examples/three_obstacles_stall.py [MODULE_PATTERN]
    python examples/three_obstacles_stall.py --orders [MODULE_PATTERN]   # clean success of four orders
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

from calnet_core import BatchEnv
from calnet_core.apps.composition import ModuleSet, composition_task
from calnet_core.cascade.chain import presence_mask

PATTERN = str(Path(__file__).parent / "modules" / "ball2d_{attr}.safetensors")


def orders(modules: ModuleSet) -> None:
    """The three instances (stretches 20-35%, 45-60%, 70-85% of the way) bound in other orders."""
    from calnet_core.cascade.evaluate import evaluate
    from calnet_core.tasks.task import TaskSpec

    names = ("obstacle",) * 3
    given = composition_task(names).to_dict()
    for perm in [(0, 1, 2), (2, 1, 0), (1, 0, 2), (0, 2, 1)]:
        data = {**given, "attributes": [given["attributes"][0]] + [given["attributes"][1 + p] for p in perm]}
        task = TaskSpec.from_dict(data, where="reordered task")
        report = evaluate(modules.cascade(names, task), task, episodes=400, seed=1000)
        stretches = [a.params["between_range"] for a in task.attributes[1:]]
        print(f"stretches in cascade order {stretches}: clean success {report.clean_success.rate:.1%}")


def main() -> None:
    torch.set_num_threads(1)
    args = [a for a in sys.argv[1:] if a != "--orders"]
    modules = ModuleSet.from_pattern("shipped", args[0] if args else PATTERN, ("obstacle",))
    if "--orders" in sys.argv:
        orders(modules)
        return
    names = ("obstacle",) * 3
    task = composition_task(names)
    cascade = modules.cascade(names, task)
    n = 400
    env = BatchEnv(task, n, seed=1000)
    obs, _ = env.reset(seed=1000)
    way = np.linalg.norm(obs["reaching"][:, 8:10] - obs["reaching"][:, 4:6], axis=1)  # target - ball at the start
    done, reached = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    last_obs = {k: v.copy() for k, v in obs.items()}
    last_parts = np.zeros((n, len(cascade.bindings), 2))
    for _ in range(task.max_episode_steps):
        action, parts = None, []
        present = env.presence()  # a module whose obstacle is not in the episode adds nothing, as in Cascade.act
        with torch.no_grad():
            for b in cascade.bindings:
                module = cascade.modules[b.module]
                out = module.act(torch.as_tensor(obs[b.instance]), action, True, None)
                if action is not None:
                    out = out * presence_mask(present, b.instance)
                new = (out if action is None else action + module.meta.weight * out).clamp(-1.0, 1.0)
                parts.append((new if action is None else new - action).numpy())
                action = new
        live = ~done
        for k in last_obs:
            last_obs[k][live] = obs[k][live]
        last_parts[live] = np.stack(parts, 1)[live]
        obs, _, terminated, truncated, info = env.step(action.numpy().astype(np.float64))
        reached[live] |= info["success"][live]
        done |= terminated | truncated
    failed = np.flatnonzero(~reached)
    ball, goal = last_obs["reaching"][failed, 4:6], last_obs["reaching"][failed, 8:10]
    speed = np.linalg.norm(last_obs["reaching"][failed, 6:8], axis=1)
    toward = (goal - ball) / np.linalg.norm(goal - ball, axis=1, keepdims=True)
    across = np.stack([-toward[:, 1], toward[:, 0]], 1)
    parts = last_parts[failed]
    along = (parts * toward[:, None]).sum(-1)
    side = (parts * across[:, None]).sum(-1)
    active = (np.linalg.norm(parts[:, 1:], axis=-1) > 0.05).sum(1)
    print(f"{len(failed)} of {n} episodes do not reach the target; in their last state:")
    print(
        f"  median speed {np.median(speed):.3f} m/s, median distance to the target {np.median(np.linalg.norm(goal - ball, axis=1)):.2f} m"
    )
    labels = ["base"] + [b.instance for b in cascade.bindings[1:]]
    for j, label in enumerate(labels):
        print(f"  {label:11s} adds {along[:, j].mean():+.2f} toward the target, {np.abs(side[:, j]).mean():.2f} across (mean)")
    print(f"  obstacle modules acting (|added| > 0.05): {np.bincount(active, minlength=4).tolist()} episodes with 0, 1, 2, 3 of them")
    same_side = np.abs(np.sign(side[:, 1:]).sum(1)) == side.shape[1] - 1
    print(
        f"  the obstacle modules push to the same side in {same_side.mean():.0%} of them; across the way "
        f"they add {np.abs(side[:, 1:].sum(1)).mean():.2f} together against {np.abs(side[:, 1:]).sum(1).mean():.2f} "
        "in sum of sizes (mean)"
    )
    distance = np.linalg.norm(goal - ball, axis=1)
    for b in cascade.bindings[1:]:
        o = last_obs[b.instance][failed]  # the agent state (8), then the obstacle's position, offset, radius
        rel, radius = o[:, 10:12], o[:, 12]
        gap = np.linalg.norm(rel, axis=1) - radius - env.robot.ee_radius
        ahead = (rel * toward).sum(1) / np.linalg.norm(rel, axis=1) > 0
        print(
            f"  {b.instance}: ahead of the ball in {ahead.mean():.0%}, past the target in "
            f"{(np.linalg.norm(rel, axis=1) > distance).mean():.0%}, median gap to it {np.median(gap):.2f} m"
        )
    print("episodes not reaching the target, by the length of the way from start to target:")
    failed_mask = ~reached
    for low, high in [(0.0, 0.4), (0.4, 0.6), (0.6, 0.8), (0.8, 1.0), (1.0, 1.4), (1.4, np.inf)]:
        sel = (way >= low) & (way < high)
        print(f"  {low:.1f}-{high:.1f} m: {failed_mask[sel].mean():4.0%} of {sel.sum()} episodes")


if __name__ == "__main__":
    main()
