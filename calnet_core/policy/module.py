"""A module: one trained attribute policy, and its file (safetensors tensors plus JSON metadata).

A base module maps s_0 to a_0. A compensate module maps (s_i, a_{i-1}) to a^c_i, which the
cascade adds as a_i = a_{i-1} + w_i a^c_i. A module carries its own observation normalizer, and
its value network so that training can be resumed or fine-tuned; the assembler uses the policy only.

Loading a file reads tensors and JSON; it never runs code from the file.
"""

from __future__ import annotations

import datetime as dt
import importlib.metadata as md
import json
import platform
from pathlib import Path
from typing import Annotated, Any, Literal

import mujoco
import safetensors
import safetensors.torch
import torch
from pydantic import BaseModel, Field, ValidationError, model_validator
from torch import nn

from calnet_core.policy.nets import GaussianPolicy, NetConfig, RunningNorm, ValueNet
from calnet_core.util.checks import MAX_WIDTH, STRICT, non_finite
from calnet_core.util.errors import ModuleFileError, one_line_validation
from calnet_core.util.files import atomic_write_bytes

FORMAT_VERSION = 1
METADATA_KEY = "calnet"
MAX_VALUE_INPUT = 16 * MAX_WIDTH  # the value network may see every instance of a task
ModuleKind = Literal["base", "compensate"]
ModuleScope = Literal["instance", "task", "gym"]


def versions() -> dict[str, str]:
    """Versions of what made a file: calnet, mujoco, torch and Python."""
    try:
        calnet_version = md.version("calnet")
    except md.PackageNotFoundError:
        calnet_version = "unknown"
    return {
        "calnet": calnet_version,
        "mujoco": mujoco.__version__,
        "torch": torch.__version__.split("+")[0],
        "python": platform.python_version(),
    }


def now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


Width = Annotated[int, Field(ge=0, le=MAX_WIDTH)]


class ProviderInfo(BaseModel):
    plugin: str
    distribution: str
    version: str


class RangeRecord(BaseModel):
    """A parameter range a module was trained over (``of``: a fraction of that parameter's value)."""

    model_config = STRICT
    low: float
    high: float
    of: str | None = None


class ModuleMeta(BaseModel):
    """Everything a module file says about itself, stored as JSON in the safetensors header."""

    model_config = STRICT
    format: Literal["calnet.module"] = "calnet.module"
    format_version: int = FORMAT_VERSION
    kind: ModuleKind
    scope: ModuleScope = Field(
        "instance",
        description="what the policy sees: 'instance', one attribute instance's "
        "state (a cascade module); 'task', every instance's (the monolithic baseline); "
        "'gym', a Gymnasium id's observation",
    )
    robot: str | None = Field(None, description="robot plugin name; None for a plain Gymnasium policy")
    control: str | None = None
    env_id: str | None = Field(None, description="the Gymnasium id of a plain PPO policy")
    attribute: str | None = Field(None, description="the attribute this module learned")
    attribute_params: dict[str, Any] = Field(default_factory=dict)
    train_ranges: dict[str, RangeRecord] | None = Field(
        None,
        description="the parameters drawn per episode in training, with their ranges; the others were "
        "trained at their value in attribute_params (None: a file from before ranges, every parameter a point)",
    )
    instance: str = Field(description="the instance id the module was trained on (its observation key)")
    state_fields: list[tuple[str, Width]] = Field(max_length=MAX_WIDTH, description="(name, size) of each slice of s_i")
    action_size: int = Field(gt=0, le=MAX_WIDTH)
    sees_prev_action: bool = Field(False, description="whether a_{i-1} is an input (compensate modules)")
    weight: float = Field(1.0, ge=0, le=1, description="the weight w_i reached in training; the cascade uses it")
    activity: float | None = Field(
        None, description="mean ||w a^c|| on its training task at the end of training (calnet_core.cascade.ordering)"
    )
    fragility: float | None = Field(
        None, description="violation rise on its training task under a later offset (calnet_core.cascade.ordering)"
    )
    evaluation: dict[str, float] | None = Field(
        None, description="the last evaluation during training (config eval): steps, clean_success, success, return"
    )
    net: NetConfig
    value_inputs: list[str] = Field(default_factory=list, description="instances whose observations feed the value network")
    value_input_size: int = Field(ge=0, le=MAX_VALUE_INPUT)
    action_low: list[float] | None = Field(None, description="Gymnasium action bounds a [-1, 1] output maps to")
    action_high: list[float] | None = None
    normalization: dict[str, list[float]] = Field(
        default_factory=dict, description="observation mean and variance (a copy of the tensors, for reading)"
    )
    task: dict[str, Any] | None = Field(None, description="the task it was trained on (TaskSpec)")
    train_config: dict[str, Any] = Field(default_factory=dict)
    random_level: float | None = Field(None, ge=0, le=1)
    init_mode: str | None = None
    steps: int = Field(0, ge=0)
    iterations: int = Field(0, ge=0)
    seed: int | None = None
    provider: ProviderInfo | None = Field(None, description="the plugin and distribution providing the attribute")
    robot_provider: ProviderInfo | None = None
    versions: dict[str, str] = Field(default_factory=versions)
    created: str = Field(default_factory=now)
    status: Literal["complete", "checkpoint", "interrupted"] = Field(
        "complete", description="'interrupted': training was stopped before its end (calnet train --resume continues it)"
    )

    @model_validator(mode="before")
    @classmethod
    def _scope_of_old_files(cls, data: Any) -> Any:
        """Files written before ``scope`` existed said it with a magic instance id."""
        if isinstance(data, dict) and "scope" not in data:
            if data.get("env_id"):
                data = {**data, "scope": "gym"}
            elif data.get("instance") == "all":
                data = {**data, "scope": "task"}
        return data

    @model_validator(mode="after")
    def _finite_and_bounded(self) -> ModuleMeta:
        for name in ("attribute_params", "task", "train_config", "normalization"):
            where = non_finite(getattr(self, name))
            if where is not None:
                raise ValueError(f"{name} must hold finite numbers, found a NaN or infinity at {where}")
        if self.obs_size > MAX_WIDTH:
            raise ValueError(f"the state fields' sizes must sum to at most {MAX_WIDTH}, found {self.obs_size}")
        return self

    @property
    def obs_size(self) -> int:
        return sum(size for _, size in self.state_fields)

    @property
    def policy_input_size(self) -> int:
        return self.obs_size + (self.action_size if self.sees_prev_action else 0)

    def describe(self) -> str:
        what = self.attribute or self.env_id or "policy"
        on = f"{self.robot}/{self.control}" if self.robot else "gymnasium"
        return f"{self.kind} module {what!r} for {on}"


class PolicyModule(nn.Module):
    """The networks of one module. ``act`` is the policy the cascade calls."""

    def __init__(self, meta: ModuleMeta):
        super().__init__()
        self.meta = meta
        self.obs_norm = RunningNorm(meta.obs_size)
        self.policy = GaussianPolicy(meta.policy_input_size, meta.action_size, meta.net, gate_inputs=meta.obs_size)
        self.reset_value()

    @property
    def value_input_width(self) -> int:
        return self.meta.value_input_size + (self.meta.action_size if self.meta.sees_prev_action else 0)

    def reset_value(self) -> None:
        """A fresh value network and normalizer for ``meta.value_inputs`` (also when they change)."""
        self.value_norm = RunningNorm(self.meta.value_input_size)
        self.value = ValueNet(self.value_input_width, self.meta.net)

    def policy_input(self, obs: torch.Tensor, prev_action: torch.Tensor | None) -> torch.Tensor:
        x = self.obs_norm.forward(obs)  # not through nn.Module's call: a rollout calls this every step
        if self.meta.sees_prev_action:
            x = torch.cat([x, prev_action], dim=-1)
        return x

    def value_input(self, value_obs: torch.Tensor, prev_action: torch.Tensor | None) -> torch.Tensor:
        x = self.value_norm.forward(value_obs)
        if self.meta.sees_prev_action:
            x = torch.cat([x, prev_action], dim=-1)
        return x

    @torch.no_grad()
    def act(
        self,
        obs: torch.Tensor,
        prev_action: torch.Tensor | None = None,
        deterministic: bool = True,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """The module's output (a_0, or a^c_i before weighting), unclipped."""
        x = self.policy_input(obs, prev_action)
        mean = self.policy.mean_and_gate(x)[0]  # not through nn.Module's call: the same, cheaper
        if deterministic:
            return mean
        noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
        return mean + self.policy.log_std.exp() * noise

    def sync_meta(self) -> None:
        """Copy the normalizer statistics into the metadata (for people reading the file)."""
        self.meta.normalization = {
            "mean": self.obs_norm.mean.tolist(),
            "var": self.obs_norm.var.tolist(),
            "count": [float(self.obs_norm.count)],
        }

    # --- files -----------------------------------------------------------------------------
    def tensors(self) -> dict[str, torch.Tensor]:
        return {k: v.detach().contiguous().clone() for k, v in self.state_dict().items()}

    def save(self, path: str | Path) -> Path:
        self.sync_meta()
        return write_file(path, self.tensors(), self.meta.model_dump(mode="json"))

    @classmethod
    def from_tensors(cls, meta: ModuleMeta, tensors: dict[str, torch.Tensor], where: str) -> PolicyModule:
        """The module ``meta`` describes, holding ``tensors``; checked before anything is allocated:
        the same names and shapes as the metadata declares, every value finite."""
        with torch.device("meta"):
            skeleton = cls(meta)  # shapes only: no memory, no initialization
        expected = {k: tuple(v.shape) for k, v in skeleton.state_dict().items()}
        found = {k: tuple(v.shape) for k, v in tensors.items()}
        missing, extra = sorted(expected.keys() - found.keys()), sorted(found.keys() - expected.keys())
        if missing or extra:
            what = (
                (f"missing {missing[:3]}" if missing else "")
                + (" and " if missing and extra else "")
                + (f"unexpected {extra[:3]}" if extra else "")
            )
            raise ModuleFileError(f"{where}: its tensors do not match its metadata ({what}); the file is damaged or was edited")
        for name, shape in expected.items():
            if found[name] != shape:
                raise ModuleFileError(
                    f"{where}: tensor {name!r} has shape {list(found[name])}, its metadata declares "
                    f"{list(shape)}; the file is damaged or was edited"
                )
        for name, tensor in tensors.items():
            if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
                raise ModuleFileError(
                    f"{where}: tensor {name!r} holds NaN or infinite values; expected finite weights "
                    "(the training that wrote it diverged, or the file was edited)"
                )
        module = skeleton.to_empty(device="cpu")
        module.load_state_dict(tensors, strict=True)
        return module

    @classmethod
    def load(cls, path: str | Path) -> PolicyModule:
        tensors, meta = read_file(path)
        if meta.get("format") != "calnet.module":
            hint = "; a cascade is loaded with load_cascade" if meta.get("format") == "calnet.cascade" else ""
            raise ModuleFileError(f"{path}: expected a calnet module file, found format {meta.get('format')!r}{hint}")
        return cls.from_tensors(parse_meta(meta, str(path)), tensors, str(path))


def parse_meta(data: dict[str, Any], where: str) -> ModuleMeta:
    version = data.get("format_version")
    if version != FORMAT_VERSION:
        raise ModuleFileError(
            f"{where}: expected module format version {FORMAT_VERSION}, found {version!r}; it was written by another calnet version"
        )
    try:
        return ModuleMeta.model_validate(data)
    except ValidationError as exc:
        raise ModuleFileError(one_line_validation(f"{where}: module metadata", exc)) from exc


def write_file(path: str | Path, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> Path:
    """Write atomically: a failed write leaves any existing file as it was, and no temporary file."""
    data = safetensors.torch.save(tensors, metadata={METADATA_KEY: json.dumps(meta, allow_nan=False)})
    return atomic_write_bytes(path, data)


def read_file(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Tensors and calnet metadata of a safetensors file, or a one-line ModuleFileError."""
    path = Path(path)
    if not path.is_file():
        raise ModuleFileError(f"no such module file: {path}")
    try:
        with safetensors.safe_open(str(path), framework="pt") as f:
            header = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as exc:  # safetensors raises its own error types, and OSError
        raise ModuleFileError(
            f"{path}: expected a safetensors file, found unreadable data "
            f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__}); "
            "the file is truncated or is not a calnet module"
        ) from exc
    if METADATA_KEY not in header:
        raise ModuleFileError(f"{path}: a safetensors file without calnet metadata; expected a file written by calnet")
    try:
        meta = json.loads(header[METADATA_KEY])
    except json.JSONDecodeError as exc:
        raise ModuleFileError(f"{path}: its calnet metadata is not valid JSON ({exc})") from exc
    if not isinstance(meta, dict):
        raise ModuleFileError(f"{path}: expected calnet metadata to be a JSON object, found {type(meta).__name__}")
    return tensors, meta
