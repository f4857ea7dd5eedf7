"""Training configuration: one pydantic model, read from TOML, overridden from the command line."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, Field, ValidationError, model_validator

from calnet_core.learn.curriculum import CurriculumConfig
from calnet_core.learn.ppo import PPOConfig
from calnet_core.policy.nets import NetConfig
from calnet_core.tasks.task import AttributeSpec, TaskSpec
from calnet_core.util.checks import MAX_STEPS, STRICT
from calnet_core.util.errors import ConfigError, one_line_validation
from calnet_core.util.files import toml_text

TrainKind = Literal["base", "attribute", "ppo", "finetune"]


class CompensateConfig(BaseModel):
    """How a compensate module joins the cascade."""

    model_config = STRICT
    sees_prev_action: bool = Field(True, description="feed a_{i-1} to the compensate network (the paper); False: s_i only")
    weight_init: float = Field(0.1, ge=0, le=1, description="w_i at the start of training")
    weight_ramp_steps: int = Field(300_000, ge=0, description="environment steps over which w_i rises linearly to 1")
    action_penalty: float = Field(0.05, ge=0, description="c in the reward term -c ||a^c_i||^2")
    action_penalty_end: float | None = Field(
        None, ge=0, description="if set, c moves linearly from action_penalty to this over the step budget (a penalty schedule)"
    )
    penalty_on: Literal["output", "weighted"] = Field(
        "output", description="'output': penalize ||a^c_i||^2; 'weighted': ||w_i a^c_i||^2, what the robot actually gets"
    )
    prev_noise: float = Field(0.0, ge=0, le=2, description="std of the correlated offset added to a_{i-1} in perturbed training episodes")
    prev_noise_corr: float = Field(0.9, ge=0, lt=1, description="per-step correlation of that offset (AR(1))")
    prev_scale_min: float = Field(1.0, ge=0, le=1, description="a_{i-1} is scaled by U(prev_scale_min, 1) per perturbed episode")
    prev_noise_prob: float = Field(0.0, ge=0, le=1, description="fraction of training episodes whose a_{i-1} is perturbed (0: none)")
    prev_noise_mode: Literal["chain", "input", "hidden"] = Field(
        "chain",
        description="'chain': the robot gets the perturbed a_{i-1} too, as from another module; "
        "'input': only the module's input is perturbed, the robot gets the true a_{i-1}; "
        "'hidden': only the robot gets it, the module sees the true a_{i-1} (an unseen push, as from a later module)",
    )
    brake_penalty: float = Field(
        0.0,
        ge=0,
        description="extra c_b in -c_b relu(-a^c_i . a_{i-1} / |a_{i-1}|)^2: the part of "
        "the output that opposes a_{i-1} (braking) costs more than steering, so that "
        "several modules' brakes do not add up to a stop in a cascade (0: off)",
    )
    gate_sparsity: float = Field(0.02, ge=0, description="loss coefficient of mean g(s_i) for a gated module (net.gate = true)")
    output_l2: float = Field(
        0.0,
        ge=0,
        description="loss coefficient of the mean ||mu(s_i, a_{i-1})||^2 of the policy's "
        "(gated) mean: a direct pull to zero, unlike the reward penalty seen only through returns",
    )


class EvalConfig(BaseModel):
    """Evaluation during training (as Stable-Baselines3's EvalCallback): every ``every`` environment
    steps the policy so far (for a compensate module, the whole cascade) plays ``episodes``
    deterministic episodes of ``task`` at ``random_level`` on its own environments. Each result is
    a row of the run's metrics (``eval_clean_success``, ``eval_success``, ``eval_return``), the best
    module so far is kept as ``best.safetensors``, and with ``stop_at`` training ends at the first
    evaluation whose ``metric`` reaches it (with ``stop_after``, at the last of that many in a row).
    Training's own randomness is untouched: without a stop, a run ends with the same weights as
    with no evaluation."""

    model_config = STRICT
    every: int = Field(0, ge=0, le=MAX_STEPS, description="environment steps between evaluations (0: none)")
    episodes: int = Field(200, gt=0, le=100_000, description="episodes per evaluation")
    seed: int = Field(
        2000,
        ge=0,
        lt=2**63,
        description="the evaluation episodes' seed (report a final result on another: a stop chosen on these episodes is judged on them)",
    )
    task: TaskSpec | None = Field(None, description="the task to evaluate on (default: the training task)")
    random_level: float = Field(
        1.0, ge=0, le=1, description="the random level of the initial state (1: the whole task, whatever level the curriculum has reached)"
    )
    metric: Literal["clean_success", "success", "return"] = Field(
        "clean_success",
        description="what decides the best module and the stop: 'clean_success' (reached, no "
        "violation), 'success' or the mean episode 'return'",
    )
    stop_at: float | None = Field(
        None, description="end training at the first evaluation whose metric reaches this (a rate in (0, 1] for the success metrics)"
    )
    stop_after: int = Field(
        1,
        ge=1,
        le=100,
        description="with stop_at: end when this many evaluations in a row "
        "reach it (more: fewer stops on one lucky evaluation; a resumed run counts afresh)",
    )

    @model_validator(mode="after")
    def _stop(self) -> EvalConfig:
        if self.stop_after > 1 and self.stop_at is None:
            raise ValueError(f"stop_after = {self.stop_after} needs a threshold: expected stop_at, found none")
        if self.stop_at is not None:
            if not self.every:
                raise ValueError(f"stop_at = {self.stop_at} needs evaluations: expected every > 0, found 0")
            if self.metric != "return" and not 0 < self.stop_at <= 1:
                raise ValueError(f"stop_at must be a rate in (0, 1] with metric = {self.metric!r}, found {self.stop_at}")
        return self


class TrainConfig(BaseModel):
    """One training run. Read from TOML; any field can be overridden from the command line."""

    model_config = STRICT
    task: TaskSpec | None = Field(None, description="base: the task to train on; attribute: taken from --on plus `attribute`")
    attribute: AttributeSpec | None = Field(None, description="attribute training: the attribute instance to add")
    env_id: str | None = Field(None, description="plain PPO: a Gymnasium id")
    total_steps: int = Field(3_000_000, gt=0, le=MAX_STEPS, description="environment-step budget; training stops here at the latest")
    min_steps: int = Field(0, ge=0, le=MAX_STEPS, description="do not stop before this many steps even if the curriculum is done")
    seed: int = Field(0, ge=0, lt=2**63, description="fixes the result on CPU")
    nthread: int = Field(1, ge=0, le=1024, description="threads for mujoco.batch (0: all cores)")
    torch_threads: int = Field(1, gt=0, le=1024, description="torch threads; 1 is fastest for small MLPs on few cores")
    workers: int = Field(
        1,
        ge=1,
        le=16,
        description="processes that train together, one per core (data parallel, "
        "calnet_core.learn.group): each steps num_envs / workers environments and the gradients are "
        "averaged each minibatch, or see worker_split; a seed fixes the result for a given number "
        "of workers and split",
    )
    worker_split: Literal["data", "networks"] = Field(
        "data",
        description="how workers > 1 share the update: 'data', each process takes its share of every minibatch "
        "and the gradients are averaged; 'networks' (workers = 2), the processes swap their rollouts and one "
        "updates the policy, the other the value network, on whole minibatches (a seed fixes the result for each)",
    )
    net: NetConfig = Field(default_factory=NetConfig)
    ppo: PPOConfig = Field(default_factory=PPOConfig)
    curriculum: CurriculumConfig = Field(default_factory=CurriculumConfig)
    compensate: CompensateConfig = Field(default_factory=CompensateConfig)
    value_sees: Literal["task", "module"] = Field(
        "task", description="'task': the value network sees every instance's state (it is not part of the cascade); 'module': s_i only"
    )
    checkpoint_every: int = Field(50, ge=0, description="save a checkpoint every this many iterations (0: never)")
    eval: EvalConfig = Field(default_factory=EvalConfig, description="evaluation during training, and a stop when the policy passes it")
    tensorboard: bool = Field(
        False,
        description="also write the metrics as a TensorBoard event file in the run "
        "folder, as they come (tensorboard --logdir runs); no TensorBoard install needed to write it",
    )

    @model_validator(mode="after")
    def _workers(self) -> TrainConfig:
        if self.workers == 1:
            return self
        ppo = self.ppo
        for name, value in (("ppo.num_envs", ppo.num_envs), ("ppo.minibatch_size", ppo.minibatch_size)):
            if value % self.workers:
                raise ValueError(f"{name} must be a multiple of workers = {self.workers}, found {value}")
        if ppo.overlap:
            raise ValueError("workers > 1 and ppo.overlap = true do not go together; expected one of them")
        if ppo.normalize_rewards:
            raise ValueError(
                "workers > 1 and ppo.normalize_rewards = true do not go together yet (each process "
                "would scale by its own returns); expected one of them"
            )
        if self.worker_split == "networks" and self.workers != 2:
            raise ValueError(
                "worker_split = 'networks' splits the update between the policy and the value network: "
                f"expected workers = 2, found {self.workers}"
            )
        return self

    @property
    def eval_threads(self) -> int:
        """Physics threads for the run's own evaluations (during training, and the fragility and
        activity at its end): the cores the run trains on, ``nthread`` for each worker (0: all).
        They run in rank 0 while the other workers wait, and threads do not change a result."""
        return 0 if self.nthread == 0 else self.nthread * self.workers

    # --- files ---------------------------------------------------------------------------
    def to_toml(self) -> str:
        return toml_text(self.model_dump(mode="json", exclude_none=True))

    @classmethod
    def load(cls, path: str | Path | None, overrides: list[str] | None = None, defaults: dict[str, Any] | None = None) -> TrainConfig:
        """Defaults, then the TOML file, then ``key.sub=value`` overrides, validated together."""
        data: dict[str, Any] = copy.deepcopy(defaults or {})
        where = "training config"
        if path is not None:
            path = Path(path)
            where = f"config {path}"
            deep_update(data, read_toml(path, "config file"))
        for item in overrides or []:
            key, sep, raw = item.partition("=")
            if not sep or not key.strip():
                raise ConfigError(f"an override is KEY=VALUE, e.g. ppo.learning_rate=1e-3; found {item!r}")
            set_path(data, key.strip(), parse_value(raw.strip()))
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise ConfigError(one_line_validation(where, exc)) from exc


def read_toml(path: Path, what: str) -> dict[str, Any]:
    """A TOML file's table, or a one-line ConfigError saying why it cannot be read."""
    try:
        return tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc.strerror or exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what} {path} is not valid TOML: {exc}") from exc


def deep_update(target: dict[str, Any], source: dict[str, Any]) -> None:
    for k, v in source.items():
        if isinstance(v, dict) and isinstance(target.get(k), dict):
            deep_update(target[k], v)
        else:
            target[k] = v


def set_path(data: dict[str, Any], dotted: str, value: Any) -> None:
    *parents, last = dotted.split(".")
    node = data
    for p in parents:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(f"override {dotted!r}: {p!r} is a value, not a section")
    node[last] = value


def parse_value(raw: str) -> Any:
    """A TOML value (1e-3, true, [64, 64], "text"), or the raw text when it is not one."""
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def default_base_task(robot: str = "ball2d", control: str = "position") -> TaskSpec:
    """Reaching with potential-based distance shaping, which keeps the sparse task's optimum."""
    return TaskSpec.from_dict({"robot": robot, "control": control, "attributes": [{"name": "reaching", "params": {"shaping": 2.0}}]})


def defaults_for(kind: TrainKind) -> dict[str, Any]:
    """Defaults that differ by what is trained (TOML and overrides apply on top)."""
    if kind == "attribute":
        # The base already reaches from anywhere: start the curriculum wide, explore gently.
        # A relevance gate on the compensate output: the composition matrix of docs/results.md.
        return {"net": {"init_log_std": -1.0, "gate": True}, "curriculum": {"initial_level": 0.3}, "total_steps": 3_000_000}
    if kind == "finetune":
        return {
            "net": {"init_log_std": -1.5},
            "curriculum": {"enabled": False, "hold_iterations": 0},
            "total_steps": 500_000,
            "ppo": {"learning_rate": 1e-4},
        }
    if kind == "ppo":
        return {
            "curriculum": {"enabled": False, "hold_iterations": 0},
            "total_steps": 1_000_000,
            "ppo": {"num_envs": 16, "rollout_steps": 128, "minibatch_size": 256},
        }
    return {}
