"""Task specs: a robot, a control mode and an ordered list of attribute instances.

A spec is plain data (pydantic); it reads and writes TOML and JSON. Plugin parameters stay as
dictionaries here and are validated against each plugin's own model when the task is composed.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, Field, ValidationError, model_validator

from calnet_core.api.robot import ControlMode, InitMode
from calnet_core.util.checks import MAX_EPISODE_STEPS, MAX_SUBSTEPS, STRICT
from calnet_core.util.errors import TaskFileError, one_line_validation
from calnet_core.util.files import atomic_write_text, toml_text

RESERVED_IDS = frozenset({"all", "obs"})


class AttributeSpec(BaseModel):
    """One attribute instance of a task."""

    model_config = STRICT
    name: str = Field(description="the attribute plugin's name, e.g. 'obstacle'")
    id: str | None = Field(None, description="instance id (observation key, MJCF prefix); default: the name, numbered when repeated")
    params: dict[str, Any] = Field(default_factory=dict, description="the plugin's parameters")
    ranges: Literal["declared"] | dict[str, tuple[float, float]] | None = Field(
        None,
        description="parameters drawn per environment at every episode: 'declared' (the plugin's "
        "TrainRange of each), a table of some of them with a range of their own ({radius = [0.1, 0.2]}), or "
        "none (None or {}: the parameters as given; attribute training takes None as 'declared')",
    )


class TaskSpec(BaseModel):
    """A composed task. The first attribute is the base attribute (target reaching)."""

    model_config = STRICT
    robot: str = Field(description="robot plugin name, e.g. 'ball2d'")
    control: ControlMode = "position"
    robot_params: dict[str, Any] = Field(default_factory=dict)
    attributes: list[AttributeSpec] = Field(min_length=1)
    max_episode_steps: int = Field(200, gt=0, le=MAX_EPISODE_STEPS, description="steps before truncation")
    control_dt: float = Field(0.04, gt=0, le=10.0, description="seconds of simulation per environment step")
    timestep: float = Field(0.004, ge=1e-6, le=1.0, description="physics timestep; control_dt / timestep substeps a step")
    random_level: float = Field(1.0, ge=0, le=1, description="Algorithm 1's random level of the initial state (1: whole workspace)")
    init_mode: InitMode = Field("curriculum", description="'curriculum': around the home position; 'reverse': around the target")

    @model_validator(mode="after")
    def _ids(self) -> TaskSpec:
        counts: dict[str, int] = {}
        for a in self.attributes:
            counts[a.name] = counts.get(a.name, 0) + 1
        seen: dict[str, int] = {}
        for a in self.attributes:
            if a.id is None:
                k = seen.get(a.name, 0)
                seen[a.name] = k + 1
                a.id = a.name if counts[a.name] == 1 else f"{a.name}_{k}"
        ids = [a.id for a in self.attributes]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"attribute ids must be unique, found {dup} more than once")
        for i in ids:
            if not i.replace("_", "").isalnum():
                raise ValueError(f"attribute id {i!r} must be letters, digits and underscores")
            if i in RESERVED_IDS:
                raise ValueError(
                    f"attribute id {i!r} is reserved (the observation key of a whole-task or Gymnasium "
                    f"policy); expected another id, e.g. {i}_0"
                )
        ratio = self.control_dt / self.timestep
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ValueError(f"control_dt must be a whole multiple of timestep, found {self.control_dt} / {self.timestep} = {ratio:.3f}")
        if round(ratio) > MAX_SUBSTEPS:
            raise ValueError(
                f"control_dt / timestep (physics steps per environment step) must be at most {MAX_SUBSTEPS}, found {ratio:.0f}"
            )
        return self

    @property
    def substeps(self) -> int:
        return round(self.control_dt / self.timestep)

    # --- files ---------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json", exclude_none=True)

    def save(self, path: str | Path) -> None:
        path = Path(path)
        text = json.dumps(self.to_dict(), indent=2) + "\n" if path.suffix == ".json" else toml_text(self.to_dict())
        atomic_write_text(path, text)

    @classmethod
    def load(cls, path: str | Path) -> TaskSpec:
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise TaskFileError(f"cannot read task file {path}: {exc.strerror or exc}") from exc
        try:
            data = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
        except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
            kind = "JSON" if path.suffix == ".json" else "TOML"
            raise TaskFileError(f"task file {path} is not valid {kind}: {exc}") from exc
        return cls.from_dict(data, where=f"task file {path}")

    @classmethod
    def from_dict(cls, data: Any, where: str = "task spec") -> TaskSpec:
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise TaskFileError(one_line_validation(where, exc)) from exc


def simple_task(robot: str, *attributes: str, control: ControlMode = "position", where: str = "task spec", **kw: Any) -> TaskSpec:
    """A task of ``robot`` with attributes by name, defaults everywhere: ``simple_task('ball2d', 'reaching', 'obstacle')``.
    ``kw`` sets other task fields; bad input is a one-line ``TaskFileError`` that says ``where``."""
    return TaskSpec.from_dict({"robot": robot, "control": control, "attributes": [{"name": a} for a in attributes], **kw}, where=where)
