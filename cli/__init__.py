"""The `calnet` command line: a thin typer layer over calnet_core."""

import os

# MuJoCo picks its OpenGL backend when it is first imported, which the CLI's own imports do: on a
# machine without a display, render offscreen (EGL) unless the user chose a backend.
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"
