"""Shared checks on what comes from users and files: finite numbers, bounded sizes.

Every pydantic model of calnet (and the parameter models plugins derive from ``RobotParams`` and
``AttributeParams``) uses ``STRICT``: unknown fields are errors, NaN and infinities are refused,
and defaults are validated like given values, so a Python user gets the same refusal as the CLI.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import ConfigDict, Field

STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, validate_default=True)

# Bounds on sizes that a file or a config can declare; each is far above any real use and far
# below what would exhaust a machine's memory.
MAX_ENVS = 65_536
MAX_EPISODE_STEPS = 1_000_000
MAX_SUBSTEPS = 10_000
MAX_WIDTH = 4_096  # a hidden layer, an observation or an action
MAX_LAYERS = 16
MAX_STEPS = 10**12  # an environment-step budget

# A point in a task's world (m): plugins type positions with it, so that a target at 1e300 is refused.
Coordinate = Annotated[float, Field(ge=-100.0, le=100.0)]
Position = tuple[Coordinate, Coordinate, Coordinate]


def non_finite(value: Any, where: str = "") -> str | None:
    """The path of the first NaN or infinity inside nested dicts, lists and tuples, else None."""
    if isinstance(value, float):
        return None if math.isfinite(value) else (where or "(value)")
    if isinstance(value, dict):
        for k, v in value.items():
            found = non_finite(v, f"{where}.{k}" if where else str(k))
            if found is not None:
                return found
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            found = non_finite(v, f"{where}[{i}]")
            if found is not None:
                return found
    return None
