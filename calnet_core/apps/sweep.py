"""Sweeps: a grid of trainings and their evaluations, run here or as Ray tasks, into one table.

A sweep file (TOML, :class:`SweepConfig`) names robots, control modes, attributes, seeds and
config variants. Each (robot, control, seed, variant) gets a base run; each attribute a run on
that base's module. A run trains, evaluates (the cascade, and the base alone on the same task) and
writes ``result.json`` into its own folder; a run whose ``result.json`` says done is skipped when
the sweep runs again. A run that fails is reported with its error, and the runs that need it are
reported as skipped, while the others go on. ``results.json``, ``results.csv`` and ``results.md``
hold one row per run.

Locally the runs go one after the other in this process, bases first. With Ray each run is a task
with ``cpus_per_run`` CPUs declared, on a local instance or the cluster at an address, and an
attribute's task takes its base's result as an argument, so Ray starts it once the base is done.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import time
import traceback
from pathlib import Path
from typing import Any, Literal

import torch
from pydantic import BaseModel, Field, ValidationError, model_validator

from calnet_core.apps.composition import composition_task
from calnet_core.cascade.chain import Cascade, load_cascade
from calnet_core.cascade.evaluate import evaluate
from calnet_core.learn.config import TrainConfig, default_base_task, defaults_for, read_toml
from calnet_core.learn.train import train_attribute, train_base
from calnet_core.tasks.task import AttributeSpec, TaskSpec
from calnet_core.util.checks import STRICT
from calnet_core.util.errors import CalnetError, ConfigError, one_line_validation
from calnet_core.util.files import atomic_write_text, prepare_folder

DONE, FAILED, SKIPPED = "done", "failed", "skipped"


class ConfigRef(BaseModel):
    """A training config: a TOML file (relative to the sweep file) and ``KEY=VALUE`` overrides."""

    model_config = STRICT
    config: str | None = None
    set: list[str] = Field(default_factory=list)


class Variant(BaseModel):
    model_config = STRICT
    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    set: list[str] = Field(default_factory=list, description="overrides applied to every run of this variant")
    attribute_set: list[str] = Field(default_factory=list, description="overrides for its attribute runs only")
    eval_params: dict[str, Any] = Field(
        default_factory=dict,
        description="attribute parameters of the evaluation task (default: the attribute's defaults, whatever it trained on)",
    )


class SweepConfig(BaseModel):
    model_config = STRICT
    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    robots: list[str] = Field(default_factory=lambda: ["ball2d"], min_length=1)
    controls: list[Literal["position", "force"]] = Field(default_factory=lambda: ["position"], min_length=1)
    attributes: list[str] = Field(default_factory=list, description="one attribute module per base; [] for bases only")
    seeds: list[int] = Field(default_factory=lambda: [0], min_length=1)
    variants: list[Variant] = Field(default_factory=lambda: [Variant(name="default")], min_length=1)
    episodes: int = Field(400, gt=0, le=100_000, description="evaluation episodes per run")
    eval_seed: int = Field(1000, ge=0)
    cpus_per_run: float = Field(1.0, gt=0, le=256, description="CPUs each run declares to Ray")
    base: ConfigRef = Field(default_factory=ConfigRef)
    attribute: dict[str, ConfigRef] = Field(default_factory=dict, description="per attribute name; 'default' for the rest")

    @model_validator(mode="after")
    def _unique(self) -> SweepConfig:
        names = [v.name for v in self.variants]
        if len(set(names)) != len(names):
            raise ValueError(f"variant names must be unique, found {names}")
        return self

    @classmethod
    def load(cls, path: str | Path) -> SweepConfig:
        path = Path(path)
        data = read_toml(path, "sweep file")
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            raise ConfigError(one_line_validation(f"sweep file {path}", exc)) from exc


class Run(BaseModel):
    """One training and its evaluation."""

    kind: Literal["base", "attribute"]
    robot: str
    control: str
    seed: int
    variant: str
    attribute: str | None = None
    config: str | None = None
    config_sha256: str | None = Field(
        None, description="the config file's content when planned: an edited file is a new spec, never reused"
    )
    overrides: list[str] = Field(default_factory=list)
    episodes: int
    eval_seed: int
    eval_params: dict[str, Any] = Field(default_factory=dict)

    @property
    def key(self) -> str:
        what = self.attribute if self.kind == "attribute" else "base"
        return f"{self.robot}-{self.control}-{what}-s{self.seed}-{self.variant}"

    @property
    def base_key(self) -> str:
        return f"{self.robot}-{self.control}-base-s{self.seed}-{self.variant}"


def plan(sweep: SweepConfig, root: Path) -> list[Run]:
    """Every run of the sweep, bases before the attributes that need them."""

    def ref(r: ConfigRef) -> tuple[dict[str, str | None], list[str]]:
        if not r.config:
            return {"config": None}, list(r.set)
        path = (root / r.config).resolve()
        digest = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None  # missing: the run fails
        return {"config": str(path), "config_sha256": digest}, list(r.set)

    runs: list[Run] = []
    for robot in sweep.robots:
        for control in sweep.controls:
            for seed in sweep.seeds:
                for variant in sweep.variants:
                    config, sets = ref(sweep.base)
                    common = {
                        "robot": robot,
                        "control": control,
                        "seed": seed,
                        "variant": variant.name,
                        "episodes": sweep.episodes,
                        "eval_seed": sweep.eval_seed,
                    }
                    runs.append(Run(kind="base", **config, overrides=[*sets, *variant.set], **common))
                    for name in sweep.attributes:
                        a_config, a_sets = ref(sweep.attribute.get(name, sweep.attribute.get("default", ConfigRef())))
                        runs.append(
                            Run(
                                kind="attribute",
                                attribute=name,
                                **a_config,
                                overrides=[*a_sets, *variant.set, *variant.attribute_set],
                                eval_params=variant.eval_params,
                                **common,
                            )
                        )
    return runs


def _result_path(out: Path, run: Run) -> Path:
    return out / run.key / "result.json"


def finished(out: Path, run: Run, base_row: dict[str, Any] | None = None) -> dict[str, Any] | None:
    """The row of a run done before with the same spec (config and its content, overrides,
    budgets) and, for an attribute, on a base of the same spec, else None."""
    path = _result_path(out, run)
    try:
        row = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if row.get("status") != DONE or row.get("spec") != run.model_dump(mode="json"):
        return None
    if run.kind == "attribute" and (base_row is None or row.get("base_spec") != base_row.get("spec")):
        return None  # its base was trained again (or differently): so must it be
    return row


def execute(run_data: dict[str, Any], out: str, base_row: dict[str, Any] | None = None) -> dict[str, Any]:
    """Train and evaluate one run (a Ray task, or a local call); never raises: a failure is a row."""
    run = Run.model_validate(run_data)
    out_dir = Path(out)
    row: dict[str, Any] = {
        "run": run.key,
        **run.model_dump(exclude={"overrides", "config", "episodes", "eval_seed", "eval_params"}),
        "spec": run.model_dump(mode="json"),
    }
    if run.kind == "attribute" and base_row is not None:
        row["base_spec"] = base_row.get("spec")
    done = finished(out_dir, run, base_row)
    if done is not None:
        return {**done, "reused": True}
    if run.kind == "attribute" and (base_row is None or base_row.get("status") != DONE):
        return {**row, "status": SKIPPED, "error": f"its base {run.base_key} did not finish"}
    start = time.perf_counter()
    try:
        row.update(_train_and_evaluate(run, out_dir / run.key, base_row))
        row["status"] = DONE
    except Exception as exc:  # the sweep goes on; the row says what went wrong
        row.update(
            status=FAILED,
            error=f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}",
            traceback=traceback.format_exc(limit=3),
        )
    row["seconds"] = round(time.perf_counter() - start, 1)
    atomic_write_text(_result_path(out_dir, run), json.dumps(row, indent=2, allow_nan=False) + "\n")
    return row


def _train_and_evaluate(run: Run, run_dir: Path, base_row: dict[str, Any] | None) -> dict[str, Any]:

    torch.set_num_threads(1)
    prepare_folder(run_dir, force=True)  # a run that did not finish starts again
    sets = [*run.overrides, f"seed={run.seed}"]
    if run.kind == "base":
        config = TrainConfig.load(run.config, sets, defaults_for("base"))
        task = default_base_task(run.robot, run.control)
        if config.task is not None:  # the file's base reward, on this sweep's robot and control
            task = config.task.model_copy(update={"robot": run.robot, "control": run.control})
        result = train_base(config.model_copy(update={"task": task}), run_dir, progress=False)
        report = evaluate(Cascade.of_base(result.module), episodes=run.episodes, seed=run.eval_seed)
        return {
            "steps": result.module.meta.steps,
            "clean_success": report.clean_success.rate,
            "success": report.success.rate,
            "violation": None,
            "module": str(run_dir / "module.safetensors"),
        }
    assert base_row is not None and run.attribute is not None
    config = TrainConfig.load(run.config, sets, {**defaults_for("attribute"), "attribute": {"name": run.attribute}})
    params = dict(config.attribute.params) if config.attribute is not None and config.attribute.name == run.attribute else {}
    config = config.model_copy(update={"attribute": AttributeSpec(name=run.attribute, params=params)})
    result = train_attribute(config, base_row["module"], run_dir, progress=False)
    task = composition_task((run.attribute,), run.robot, run.control)  # the attribute as evaluated: its defaults
    if run.eval_params:  # ... or the variant's
        data = task.to_dict()
        data["attributes"][1]["params"] = {**data["attributes"][1].get("params", {}), **run.eval_params}
        task = TaskSpec.from_dict(data, where=f"evaluation task of {run.key}")
    cascade = result.cascade
    assert cascade is not None
    report = evaluate(cascade, task, episodes=run.episodes, seed=run.eval_seed)
    alone = evaluate(load_cascade(base_row["module"]), task, episodes=run.episodes, seed=run.eval_seed)
    violation = report.violations_by_attribute.get(run.attribute)
    base_violation = alone.violations_by_attribute.get(run.attribute)
    return {
        "steps": result.module.meta.steps,
        "clean_success": report.clean_success.rate,
        "success": report.success.rate,
        "violation": violation.rate if violation else None,
        "base_alone_clean_success": alone.clean_success.rate,
        "base_alone_violation": base_violation.rate if base_violation else None,
        "module": str(run_dir / "module.safetensors"),
        "cascade": str(run_dir / "cascade.safetensors"),
    }


def run_sweep(
    sweep: SweepConfig, out: str | Path, root: str | Path = ".", ray_address: str | None = None, use_ray: bool = False, log: Any = None
) -> list[dict[str, Any]]:
    """Run every run of ``sweep`` (skipping those already done) and write the results table."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = plan(sweep, Path(root))
    rows = _run_ray(sweep, runs, out, ray_address, log) if use_ray else _run_local(runs, out, log)
    write_results(rows, out)
    return rows


def _run_local(runs: list[Run], out: Path, log: Any) -> list[dict[str, Any]]:
    bases: dict[str, dict[str, Any]] = {}
    rows = []
    for k, run in enumerate(runs, 1):
        row = execute(run.model_dump(), str(out), bases.get(run.base_key))
        if run.kind == "base":
            bases[run.key] = row
        rows.append(row)
        if log is not None:
            log(f"[{k}/{len(runs)}] {run.key}: {_status(row)}")
    return rows


def _run_ray(sweep: SweepConfig, runs: list[Run], out: Path, address: str | None, log: Any) -> list[dict[str, Any]]:
    try:
        import ray
    except ImportError as exc:
        raise ConfigError('a sweep on Ray needs ray: pip install "calnet[ray]"') from exc
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    try:
        task = ray.remote(num_cpus=sweep.cpus_per_run, max_retries=0)(execute)
        refs: dict[str, Any] = {}
        for run in runs:  # an attribute's task takes its base's row: Ray starts it when the base is done
            base = refs.get(run.base_key) if run.kind == "attribute" else None
            cpus = run_cpus(run, sweep.cpus_per_run)
            refs[run.key] = task.options(num_cpus=cpus).remote(run.model_dump(), str(out.resolve()), base)
        rows = []
        for run in runs:
            try:
                row = ray.get(refs[run.key])
            except Exception as exc:  # the worker itself died
                row = {"run": run.key, "status": FAILED, "error": f"ray: {type(exc).__name__}: {exc}".splitlines()[0]}
            rows.append(row)
            if log is not None:
                log(f"{run.key}: {_status(row)}")
        return rows
    finally:
        if started:
            ray.shutdown()


def run_cpus(run: Run, cpus_per_run: float) -> float:
    """The CPUs a run declares to Ray: ``cpus_per_run``, or its config's ``workers`` (processes
    that train together, one per core) when that is more."""
    try:
        workers = TrainConfig.load(run.config, run.overrides, defaults_for(run.kind)).workers
    except CalnetError:  # the run itself will fail and say why, in its row
        workers = 1
    return max(cpus_per_run, float(workers))


def _status(row: dict[str, Any]) -> str:
    if row["status"] != DONE:
        return f"{row['status']}: {row.get('error', '')}"
    clean = row.get("clean_success")
    return ("reused, " if row.get("reused") else "") + f"clean success {clean:.1%}" if clean is not None else "done"


COLUMNS = [
    "run",
    "kind",
    "robot",
    "control",
    "attribute",
    "seed",
    "variant",
    "status",
    "steps",
    "seconds",
    "clean_success",
    "success",
    "violation",
    "base_alone_clean_success",
    "base_alone_violation",
    "error",
]


def write_results(rows: list[dict[str, Any]], out: Path) -> None:
    clean_rows = [{k: r.get(k) for k in COLUMNS} for r in rows]
    atomic_write_text(out / "results.json", json.dumps(clean_rows, indent=2, allow_nan=False) + "\n")
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=COLUMNS)
    writer.writeheader()
    writer.writerows(clean_rows)
    atomic_write_text(out / "results.csv", buffer.getvalue())
    atomic_write_text(out / "results.md", results_markdown(clean_rows))


def results_markdown(rows: list[dict[str, Any]]) -> str:
    pct = lambda v: "-" if v is None else f"{v:.1%}"  # noqa: E731
    lines = [
        "| run | status | steps | clean success | success | violation | base alone: clean / violation |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        status = r["status"] if r["status"] == DONE else f"{r['status']}: {r.get('error') or ''}"
        alone = (
            "-"
            if r.get("kind") != "attribute" or r["status"] != DONE
            else f"{pct(r.get('base_alone_clean_success'))} / {pct(r.get('base_alone_violation'))}"
        )
        lines.append(
            f"| {r['run']} | {status} | {r.get('steps') or '-'} | {pct(r.get('clean_success'))} | "
            f"{pct(r.get('success'))} | {pct(r.get('violation'))} | {alone} |"
        )
    return "\n".join(lines) + "\n"
