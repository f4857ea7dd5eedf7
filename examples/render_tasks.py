"""Render one composed task per robot side by side: `MUJOCO_GL=egl python examples/render_tasks.py out.png`."""

import sys

import imageio.v3 as iio
import numpy as np

from calnet_core import BatchEnv, simple_task

TASKS = [("ball2d", ("reaching", "obstacle", "obstacle")), ("arm2d", ("reaching", "door")), ("arm3d", ("reaching", "obstacle"))]


def main(out: str) -> None:
    images = []
    for robot, attributes in TASKS:
        env = BatchEnv(simple_task(robot, *attributes, random_level=0.3), num_envs=1, seed=1)
        env.reset()
        for _ in range(3):  # a door closed, a moment in
            env.step(np.zeros((1, env.robot.nu)))
        images.append(env.render(0, 320, 320))
        env.close()
    iio.imwrite(out, np.concatenate(images, axis=1))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "tasks.png")
