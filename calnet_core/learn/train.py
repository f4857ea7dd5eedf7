"""Training entry points: a base module, an attribute module on a cascade, fine-tuning, and
plain PPO baselines (on a whole calnet task, or on any Gymnasium id).

Each writes a run folder when given one: ``config.toml``, ``metrics.jsonl`` and ``metrics.csv``
(one row per iteration), ``checkpoints/`` and the final ``module.safetensors`` (plus
``cascade.safetensors`` for attribute modules). The loop itself is in ``calnet_core.learn.loop``.

A run survives interruption: the first Ctrl-C (or SIGTERM) ends training after the iteration
under way with a checkpoint and a ``module.safetensors`` marked ``status = "interrupted"``; a
second one stops at once. ``resume(run_dir)`` continues from the last checkpoint and ends where
the uninterrupted run with the same seed ends, bit for bit (``tests/test_resume.py``).
"""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from calnet_core.api.attribute import Attribute
from calnet_core.cascade.chain import Binding, Cascade, FlatPolicy, load_cascade, validate
from calnet_core.cascade.evaluate import TrainingEval, check_policy, evaluate, evaluate_gym, report_numbers
from calnet_core.cascade.ordering import activity, fragility
from calnet_core.learn.collector import Source
from calnet_core.learn.config import TrainConfig, default_base_task
from calnet_core.learn.group import Group
from calnet_core.learn.loop import Checkpoint, run_ppo, seed_everything
from calnet_core.learn.runlog import RunLog, rich_progress
from calnet_core.learn.sources import FlatSource, GymSource
from calnet_core.learn.state import TrainState, latest_checkpoint, module_path, state_path
from calnet_core.learn.workers import Workers
from calnet_core.policy.module import ModuleMeta, PolicyModule, ProviderInfo, RangeRecord
from calnet_core.tasks.compose import ComposedTask, compose
from calnet_core.tasks.env import BatchEnv
from calnet_core.tasks.registry import Registry, get_registry
from calnet_core.tasks.task import AttributeSpec, TaskSpec
from calnet_core.util.errors import CalnetError, ConfigError, IncompatibleError, ModuleFileError
from calnet_core.util.files import atomic_write_text


@dataclass
class TrainResult:
    module: PolicyModule
    cascade: Cascade | None
    metrics: list[dict[str, Any]]
    run_dir: Path | None


# --- entry points ----------------------------------------------------------------------------
def _provider(registry: Registry, kind: str, name: str) -> ProviderInfo | None:
    table = registry.robots if kind == "robot" else registry.attributes
    entry = table.get(name)
    return None if entry is None else ProviderInfo(**entry.provider.__dict__)


def value_inputs_for(task: ComposedTask, instance: str, config: TrainConfig) -> tuple[list[str], int]:
    """The instances whose states feed the value network, and their total size."""
    sizes = {a.instance: sum(f.size for f in task.robot.state_fields() + a.state_fields()) for a in task.attributes}
    inputs = list(sizes) if config.value_sees == "task" else [instance]
    return inputs, sum(sizes[i] for i in inputs)


def train_ranges(attribute: Attribute) -> dict[str, RangeRecord]:
    """What a module file records of the ranges its instance draws from in training."""
    return {name: RangeRecord(low=r.low, high=r.high, of=r.of) for name, r in attribute.ranges.items()}


def rebind(module: PolicyModule, task: ComposedTask, instance: str, config: TrainConfig) -> None:
    """Make a trained module belong to another task's ``instance`` for fine-tuning; its value
    network starts afresh when that task has other instances than the one it was trained on."""
    attribute = next(a for a in task.attributes if a.instance == instance)
    meta = module.meta
    meta.task, meta.instance = task.spec.to_dict(), instance
    meta.attribute_params = attribute.params.model_dump(mode="json")
    meta.train_ranges = train_ranges(attribute)
    value_inputs, value_size = value_inputs_for(task, instance, config)
    if (meta.value_inputs, meta.value_input_size) != (value_inputs, value_size):
        meta.value_inputs, meta.value_input_size = value_inputs, value_size
        module.reset_value()


def new_module(env: BatchEnv, instance: str, kind: str, config: TrainConfig, registry: Registry) -> PolicyModule:
    """A fresh module for ``instance`` of ``env``'s task, its metadata filled in from the task."""
    attribute = next(a for a in env.attributes if a.instance == instance)
    value_inputs, value_size = value_inputs_for(env.task, instance, config)
    meta = ModuleMeta(
        kind=kind,
        robot=env.spec.robot,
        control=env.spec.control,
        attribute=attribute.name,
        attribute_params=attribute.params.model_dump(mode="json"),
        train_ranges=train_ranges(attribute),
        instance=instance,
        state_fields=[(f.name, f.size) for f in env.state_fields[instance]],
        action_size=env.robot.nu,
        sees_prev_action=kind == "compensate" and config.compensate.sees_prev_action,
        net=config.net,
        value_inputs=value_inputs,
        value_input_size=value_size,
        task=env.spec.to_dict(),
        train_config=config.model_dump(mode="json", exclude_none=True),
        provider=_provider(registry, "attribute", attribute.name),
        robot_provider=_provider(registry, "robot", env.spec.robot),
    )
    return PolicyModule(meta)


def _write_config(run_dir: Path | None, config: TrainConfig, kind: str, extra: dict[str, Any] | None = None) -> None:
    if run_dir is None:
        return
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(run_dir / "config.toml", f"# calnet train {kind}\n" + config.to_toml())
    atomic_write_text(run_dir / "run.json", json.dumps({"kind": kind, **(extra or {})}, indent=2) + "\n")


class TrainingInterrupted(CalnetError):
    """Training was stopped by Ctrl-C or SIGTERM; the run folder holds a checkpoint to resume from."""


@dataclass
class Resume:
    """Where a resumed run starts: the checkpoint's module and training state."""

    module: PolicyModule
    state: TrainState
    iteration: int


def _checkpointer(run_dir: Path | None, module: PolicyModule) -> Checkpoint | None:
    if run_dir is None:
        return None

    def save(iteration: int, snapshot: Callable[[], TrainState] | None) -> None:
        module.meta.status = "checkpoint"
        try:
            module.save(module_path(run_dir, iteration))
        finally:
            module.meta.status = "complete"
        if snapshot is not None:  # after the module: a kill between the two leaves the previous pair the last whole one
            snapshot().save(state_path(run_dir, iteration))

    return save


@contextmanager
def interruptible() -> Iterator[Callable[[], bool]]:
    """``stop()`` turns true at the first Ctrl-C or SIGTERM, so training ends after the iteration
    under way, with a checkpoint; a second one raises KeyboardInterrupt at once."""
    hit = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield hit.is_set
        return

    def handler(signum: int, frame: Any) -> None:
        if hit.is_set():
            raise KeyboardInterrupt
        hit.set()
        sys.stderr.write("\ncalnet: stopping after this iteration, with a checkpoint (Ctrl-C again to stop now)\n")

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield hit.is_set
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _evaluator(
    config: TrainConfig,
    module: PolicyModule,
    run_dir: Path | None,
    registry: Registry | None,
    policy: Callable[[], Cascade | FlatPolicy] | None,
    resume: Resume | None = None,
) -> TrainingEval | None:
    """The evaluation during training that ``config.eval`` asks for (None when it asks for none).
    ``policy()`` builds the policy as it is now (the cascade with the module last); None for a
    Gymnasium id, whose policy is the module itself. The task is checked against it at once. A
    resumed run evaluates next where the first run would have, and keeps its best file unless beaten."""
    spec = config.eval
    if not spec.every:
        return None
    if policy is None:
        if spec.metric != "return" or spec.task is not None:
            raise ConfigError(
                "evaluation on a Gymnasium id measures the mean return on that id: expected "
                f"eval.metric = 'return' and no eval.task, found {spec.metric!r}"
                f"{' and a task' if spec.task is not None else ''}"
            )

        def play() -> dict[str, float]:
            return {"return": evaluate_gym(module, spec.episodes, spec.seed).mean}
    else:
        built = policy()
        task = spec.task or built.task
        check_policy(built, compose(task, registry))
        module.train()  # building the policy froze it
        module.requires_grad_(True)

        def play() -> dict[str, float]:
            return report_numbers(
                evaluate(
                    policy(),
                    task,
                    spec.episodes,
                    seed=spec.seed,
                    random_level=spec.random_level,
                    registry=registry,
                    nthread=config.eval_threads,
                )
            )

    whole_cascade = policy is not None and module.meta.kind == "compensate"

    def keep_best(last: dict[str, float]) -> None:
        if run_dir is None:
            return
        module.meta.status, module.meta.evaluation = "checkpoint", dict(last)
        try:
            module.save(run_dir / "best.safetensors")
            if whole_cascade:
                policy().save(run_dir / "best_cascade.safetensors")  # type: ignore[misc]
        finally:
            module.meta.status, module.meta.evaluation = "complete", None

    after, best = 0, -math.inf
    if resume is not None:
        after = resume.module.meta.steps
        if run_dir is not None and (run_dir / "best.safetensors").exists():
            earlier = PolicyModule.load(run_dir / "best.safetensors").meta.evaluation or {}
            best = earlier.get(spec.metric, best)
    return TrainingEval(spec, play, keep_best, after, best)


def _run(
    source: Source,
    module: PolicyModule,
    config: TrainConfig,
    run_dir: Path | None,
    label: str,
    progress: bool,
    frozen: Cascade | None = None,
    weight_fixed: float | None = None,
    registry: Registry | None = None,
    resume: Resume | None = None,
    group: Group | None = None,
    evaluator: TrainingEval | None = None,
) -> list[dict[str, Any]]:
    """Train with a progress bar and a run log, close the source, save the final module (a
    compensate module with its activity and fragility, measured once training is over)."""
    log = RunLog(run_dir, resume_after=resume.iteration if resume is not None else None, tensorboard=config.tensorboard)
    completed = False
    try:
        with interruptible() as stop, rich_progress(config.total_steps, label, progress) as hook:
            completed = run_ppo(
                source,
                module,
                config,
                frozen=frozen,
                weight_fixed=weight_fixed,
                log=log,
                progress=hook,
                checkpoint=_checkpointer(run_dir, module),
                resume=resume.state if resume is not None else None,
                stop=stop,
                group=group,
                evaluator=evaluator,
            )
    except KeyboardInterrupt:  # stopped at once: the module as it is, no new checkpoint
        if run_dir is not None:
            module.meta.status = "interrupted"
            module.save(run_dir / "module.safetensors")
        raise
    finally:
        log.close()
        source.close()
    if not completed:
        module.meta.status = "interrupted"
        where = ""
        if run_dir is not None:
            module.save(run_dir / "module.safetensors")
            where = f"; module.safetensors is marked interrupted; continue with: calnet train --resume {run_dir}"
            if config.workers > 1:
                where = f"; module.safetensors is marked interrupted (a run with workers = {config.workers} cannot be resumed)"
        raise TrainingInterrupted(f"training stopped at step {module.meta.steps:,} (iteration {module.meta.iterations}){where}")
    if frozen is not None:
        base = frozen.modules[frozen.bindings[0].module]
        module.meta.activity = activity(module, base, registry, nthread=config.eval_threads)
        module.meta.fragility = fragility(module, base, registry, nthread=config.eval_threads)
    if evaluator is not None:
        module.meta.evaluation = evaluator.last
    if run_dir is not None:
        module.save(run_dir / "module.safetensors")
    return log.rows


def _one_worker(config: TrainConfig, what: str) -> None:
    if config.workers != 1:
        raise ConfigError(f"{what} trains in one process: expected workers = 1, found {config.workers}")


def _train_on_task(
    task: TaskSpec,
    instance: str,
    kind: str,
    config: TrainConfig,
    run_dir: Path | None,
    progress: bool,
    frozen: Cascade | None,
    registry: Registry | None,
    module: PolicyModule | None = None,
    weight_fixed: float | None = None,
    resume: Resume | None = None,
) -> TrainResult:
    if config.workers > 1:
        if registry is not None and registry is not get_registry():
            raise ConfigError(
                f"workers = {config.workers} needs the installed plugins (each worker process loads "
                "them by entry point); found a registry built in this process: expected workers = 1"
            )
        if resume is not None:
            raise ConfigError(
                f"resuming a run with workers = {config.workers} is not supported (a checkpoint holds "
                "one process's environments); expected workers = 1"
            )
    registry = registry or get_registry()
    seed_everything(config.seed, config.torch_threads)
    env = BatchEnv(task, config.ppo.num_envs // config.workers, seed=config.seed, nthread=config.nthread, registry=registry)
    if resume is not None:
        module = resume.module
    module = module or new_module(env, instance, kind, config, registry)
    module.meta.train_config = config.model_dump(mode="json", exclude_none=True)
    if frozen is not None:
        module.meta.activity = module.meta.fragility = None  # measured again at the end, for the module as it ends
    label = f"train {kind} {module.meta.attribute} on {task.robot}"

    def policy() -> Cascade:
        """The policy as it is: the frozen cascade, then the module."""
        if frozen is None:
            return Cascade(task, [module], [Binding(0, instance)])
        return Cascade(
            task, [*frozen.modules, module], [*frozen.bindings, Binding(len(frozen.modules), instance)], instances=frozen.instances
        )

    evaluator = _evaluator(config, module, run_dir, registry, policy, resume)
    if config.workers == 1:
        rows = _run(env, module, config, run_dir, label, progress, frozen, weight_fixed, registry, resume, evaluator=evaluator)
    else:
        grad_size = sum(p.numel() for net in (module.policy, module.value) for p in net.parameters())
        norm_size = 2 * (module.obs_norm.mean.numel() + module.value_norm.mean.numel()) + 2
        meta = module.meta  # a rollout's row as an update split by networks swaps it
        rollout_width = meta.policy_input_size + meta.action_size + module.value_input_width + 6
        with Workers(config, task, module, frozen, weight_fixed, grad_size, norm_size, rollout_width) as group:
            rows = _run(
                env,
                module,
                config,
                run_dir,
                f"{label} ({config.workers} workers)",
                progress,
                frozen,
                weight_fixed,
                registry,
                resume,
                group,
                evaluator,
            )
    cascade = policy() if frozen is not None else None
    if cascade is not None and run_dir is not None:
        cascade.save(run_dir / "cascade.safetensors")
    return TrainResult(module, cascade, rows, run_dir)


def train_base(
    config: TrainConfig,
    run_dir: str | Path | None = None,
    progress: bool = True,
    registry: Registry | None = None,
    resume: Resume | None = None,
) -> TrainResult:
    """Train a base module (reaching) on ``config.task`` (default: ball2d, shaped reaching)."""
    task = config.task or default_base_task()
    config = config.model_copy(update={"task": task})
    run_dir = Path(run_dir) if run_dir is not None else None
    if resume is None:
        _write_config(run_dir, config, "base")
    return _train_on_task(task, task.attributes[0].id or "", "base", config, run_dir, progress, None, registry, resume=resume)


def train_attribute(
    config: TrainConfig,
    on: str | Path | Cascade,
    run_dir: str | Path | None = None,
    progress: bool = True,
    registry: Registry | None = None,
    resume: Resume | None = None,
) -> TrainResult:
    """Train a compensate module for ``config.attribute`` on top of a base or cascade file.

    The training task is the cascade's task with the attribute appended, or ``config.task`` when
    given: its last instance is the new attribute and the others are the cascade's, in order
    (a way to change, say, the base's reward while keeping its module). An attribute that says
    no ``ranges`` trains over its declared ones (``ranges = "declared"``); ``ranges = {}`` trains
    at its parameters' values alone. A ``config.task`` is taken as it is."""
    frozen = on if isinstance(on, Cascade) else load_cascade(on, registry)
    if config.task is not None:
        task = config.task
        attribute = AttributeSpec.model_validate(task.to_dict()["attributes"][-1])
        if config.attribute is not None and config.attribute.name != attribute.name:
            raise ConfigError(
                f"the task's last attribute is the one to train: expected {config.attribute.name!r}, found {attribute.name!r}"
            )
        want = [(b.instance, frozen.modules[b.module].meta.attribute) for b in frozen.bindings]
        found = [(a.id, a.name) for a in task.attributes[:-1]]
        if want != found:
            raise IncompatibleError(f"the training task must start with the cascade's instances {want}, found {found}")
        config = config.model_copy(update={"attribute": attribute})
    else:
        if config.attribute is None:
            raise ConfigError("attribute training needs an attribute, e.g. attribute = {name = 'obstacle'}")
        if config.attribute.ranges is None:  # a module for the attribute's whole range
            config = config.model_copy(update={"attribute": config.attribute.model_copy(update={"ranges": "declared"})})
        data = frozen.task.to_dict()
        data["attributes"].append(config.attribute.model_dump(mode="json", exclude_none=True))
        task = TaskSpec.from_dict(data, where="training task")
    instance = task.attributes[-1].id or ""
    config = config.model_copy(update={"task": task})
    run_dir = Path(run_dir) if run_dir is not None else None
    if resume is None:
        _write_config(run_dir, config, "attribute", {"on": str(Path(on).resolve()) if not isinstance(on, Cascade) else None})
    return _train_on_task(task, instance, "compensate", config, run_dir, progress, frozen, registry, resume=resume)


def finetune(
    config: TrainConfig,
    cascade_path: str | Path,
    run_dir: str | Path | None = None,
    progress: bool = True,
    registry: Registry | None = None,
    resume: Resume | None = None,
) -> TrainResult:
    """Continue training the last module of a cascade on its task (or ``config.task``), the
    earlier ones frozen. The module's weight stays at the value it reached."""
    full = load_cascade(cascade_path, registry)
    last = full.bindings[-1]
    if sum(b.module == last.module for b in full.bindings) > 1:
        raise IncompatibleError(
            "the last module of this cascade is bound to several instances; fine-tuning "
            "trains a module bound once (train an attribute on the cascade instead)"
        )
    module = full.modules[last.module]
    if resume is not None:  # the checkpoint's module takes the place of the cascade's last
        full.modules[last.module] = module = resume.module
    task = config.task or full.task
    composed = compose(task, registry)
    validate(full, composed)  # the cascade must fit the task it is tuned on
    rebind(module, composed, last.instance, config)
    config = config.model_copy(update={"task": task})
    run_dir = Path(run_dir) if run_dir is not None else None
    if resume is None:
        _write_config(run_dir, config, "finetune", {"cascade": str(Path(cascade_path).resolve())})
    if len(full.bindings) == 1:
        return _train_on_task(task, last.instance, "base", config, run_dir, progress, None, registry, module, resume=resume)
    frozen = Cascade(
        task,
        [m for k, m in enumerate(full.modules) if k != last.module],
        [Binding(b.module - (b.module > last.module), b.instance) for b in full.bindings[:-1]],
        instances=full.instances,
    )
    return _train_on_task(
        task,
        last.instance,
        "compensate",
        config,
        run_dir,
        progress,
        frozen,
        registry,
        module,
        weight_fixed=module.meta.weight,
        resume=resume,
    )


def train_flat(
    config: TrainConfig,
    run_dir: str | Path | None = None,
    progress: bool = True,
    registry: Registry | None = None,
    resume: Resume | None = None,
) -> TrainResult:
    """The paper's baseline: plain PPO on a whole calnet task (``config.task``), one network seeing
    every instance's state, with the curriculum (or reverse curriculum) of ``config.curriculum``."""
    if config.task is None:
        raise ConfigError("the baseline needs a task: calnet train ppo --task FILE")
    task = config.task
    _one_worker(config, "the baseline (calnet train ppo --task)")
    registry = registry or get_registry()
    seed_everything(config.seed, config.torch_threads)
    source = FlatSource(BatchEnv(task, config.ppo.num_envs, seed=config.seed, nthread=config.nthread, registry=registry))
    size = sum(n for _, n in source.state_fields)
    meta = ModuleMeta(
        kind="base",
        scope="task",
        robot=task.robot,
        control=task.control,
        instance="all",
        state_fields=source.state_fields,
        action_size=source.env.robot.nu,
        net=config.net,
        value_inputs=["all"],
        value_input_size=size,
        task=task.to_dict(),
        train_config=config.model_dump(mode="json", exclude_none=True),
        robot_provider=_provider(registry, "robot", task.robot),
    )
    module = PolicyModule(meta) if resume is None else resume.module
    run_dir = Path(run_dir) if run_dir is not None else None
    if resume is None:
        _write_config(run_dir, config, "ppo", {"source": "task"})
    evaluator = _evaluator(config, module, run_dir, registry, lambda: FlatPolicy(module), resume)
    rows = _run(
        source,
        module,
        config,
        run_dir,
        f"train ppo on {task.robot} + {' + '.join(source.env.ids)}",
        progress,
        resume=resume,
        evaluator=evaluator,
    )
    return TrainResult(module, None, rows, run_dir)


def train_gym(config: TrainConfig, run_dir: str | Path | None = None, progress: bool = True) -> TrainResult:
    """Plain PPO on a Gymnasium id (the paper's baseline, and a check against peer libraries)."""
    if not config.env_id:
        raise ConfigError("plain PPO needs a Gymnasium id: env_id = 'InvertedPendulum-v5'")
    if config.curriculum.enabled:
        raise ConfigError(
            "the curriculum widens the initial states of a calnet task; a Gymnasium id has none to "
            "widen: expected curriculum.enabled = false, found true"
        )
    _one_worker(config, "plain PPO on a Gymnasium id")
    seed_everything(config.seed, config.torch_threads)
    source = GymSource(config.env_id, config.ppo.num_envs)
    meta = ModuleMeta(
        kind="base",
        scope="gym",
        env_id=config.env_id,
        instance="obs",
        state_fields=[("obs", source.obs_size)],
        action_size=source.action_size,
        net=config.net,
        value_inputs=["obs"],
        value_input_size=source.obs_size,
        action_low=source.low.tolist(),
        action_high=source.high.tolist(),
        train_config=config.model_dump(mode="json", exclude_none=True),
    )
    module = PolicyModule(meta)
    run_dir = Path(run_dir) if run_dir is not None else None
    _write_config(run_dir, config, "ppo", {"source": "gym"})
    evaluator = _evaluator(config, module, run_dir, None, None)
    rows = _run(source, module, config, run_dir, f"train ppo {config.env_id}", progress, evaluator=evaluator)
    return TrainResult(module, None, rows, run_dir)


def resume(run_dir: str | Path, progress: bool = True, registry: Registry | None = None) -> TrainResult:
    """Continue the run in ``run_dir`` from its last checkpoint, with its own config."""
    run_dir = Path(run_dir)
    try:
        info = json.loads((run_dir / "run.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(
            f"{run_dir}: expected a calnet run folder with a readable run.json, found "
            f"{type(exc).__name__}: {getattr(exc, 'strerror', None) or exc}"
        ) from exc
    config = TrainConfig.load(run_dir / "config.toml")
    iteration = latest_checkpoint(run_dir)
    if iteration is None:
        raise ModuleFileError(
            f"{run_dir}: no checkpoint to resume from (expected checkpoints/iter_N.safetensors "
            "with its state_N.safetensors; set checkpoint_every > 0)"
        )
    at = Resume(PolicyModule.load(module_path(run_dir, iteration)), TrainState.load(state_path(run_dir, iteration)), iteration)
    if at.state.facts.get("seed") != config.seed:
        raise ModuleFileError(
            f"{run_dir}: the checkpoint was made with seed {at.state.facts.get('seed')}, the "
            f"config says {config.seed}; expected the run's own config.toml"
        )
    kind = info.get("kind")
    if kind == "base":
        return train_base(config, run_dir, progress, registry, resume=at)
    if kind == "attribute":
        if not info.get("on"):
            raise ConfigError(
                f"{run_dir}: the run was trained on a cascade given in Python, not a file; resume it with train_attribute(..., resume=...)"
            )
        return train_attribute(config, info["on"], run_dir, progress, registry, resume=at)
    if kind == "finetune":
        return finetune(config, info["cascade"], run_dir, progress, registry, resume=at)
    if kind == "ppo" and info.get("source") == "task":
        return train_flat(config, run_dir, progress, registry, resume=at)
    raise ConfigError(
        f"{run_dir}: expected a run of kind base, attribute, finetune or ppo on a calnet task, found "
        f"{kind!r}{' on a Gymnasium id (its environments cannot be saved)' if kind == 'ppo' else ''}"
    )
