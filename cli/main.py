"""`calnet`: list plugins, show tasks, train, assemble, evaluate and plot modules, and run the demo.

Each command builds its input and calls one library function. Errors that calnet raises on
purpose are printed as one line with a non-zero exit, never as a traceback.
"""

from __future__ import annotations

import functools
import json
import os
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, NoReturn, ParamSpec, TypeVar

import typer
from rich.console import Console
from rich.table import Table

from calnet_core.util.errors import CalnetError

P = ParamSpec("P")
R = TypeVar("R")

app = typer.Typer(add_completion=False, no_args_is_help=True, help="calnet: learn task attributes separately and assemble them (CALNet).")
console = Console()
err_console = Console(stderr=True)


def _fail(message: str) -> NoReturn:
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code=2)


@contextmanager
def warnings_as_lines() -> Iterator[None]:
    """calnet's own warnings (a task outside a module's training range) as one line each on stderr."""
    from calnet_core.cascade.coverage import OutsideRangeWarning

    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, OutsideRangeWarning):
            err_console.print(f"[bold yellow]warning:[/] {message}", highlight=False, soft_wrap=True)
        else:
            shown(message, category, filename, lineno, file, line)

    with warnings.catch_warnings():
        warnings.simplefilter("default", OutsideRangeWarning)
        warnings.showwarning = show
        yield


def one_line_errors(command: Callable[P, R]) -> Callable[P, R]:
    """Turn calnet's own errors, and anything unforeseen, into one line and exit code 2."""

    @functools.wraps(command)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        if os.environ.get("CALNET_DEBUG"):
            return command(*args, **kwargs)
        try:
            return command(*args, **kwargs)
        except CalnetError as exc:
            from calnet_core.learn.train import TrainingInterrupted

            if isinstance(exc, TrainingInterrupted):
                err_console.print(f"[bold yellow]interrupted:[/] {exc}", highlight=False, soft_wrap=True)
                raise typer.Exit(code=130) from None
            _fail(str(exc))
        except (typer.Exit, typer.Abort, KeyboardInterrupt):
            raise
        except Exception as exc:
            _fail(f"{exc.__class__.__name__}: {exc} (set CALNET_DEBUG=1 for the traceback)")

    return wrapper


def _task(task_file: Path | None, robot: str | None, attributes: list[str], control: str, random_level: float | None):
    from calnet_core.tasks.task import TaskSpec, simple_task

    if task_file is not None:
        spec = TaskSpec.load(task_file)
    else:
        spec = simple_task(robot or "ball2d", *(attributes or ["reaching"]), control=control, where="task from the command line")
    if random_level is not None:
        spec = TaskSpec.from_dict({**spec.to_dict(), "random_level": random_level})
    return spec


def _description(cls: type) -> str:
    """A plugin's one-line description: its ``description``, else its docstring's first line, else ''."""
    text = getattr(cls, "description", "")
    if not isinstance(text, str) or not text.strip():
        doc = cls.__doc__ if isinstance(cls.__doc__, str) else ""
        text = next((line.strip() for line in doc.splitlines() if line.strip()), "")
    return text.strip().splitlines()[0] if text.strip() else ""


@app.command()
@one_line_errors
def plugins(as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False) -> None:
    """List every robot and attribute, who provides it, and plugins that failed to load."""
    from calnet_core.tasks.registry import get_registry

    registry = get_registry()
    rows = [
        {
            "kind": e.kind,
            "name": e.name,
            "plugin": e.provider.plugin,
            "distribution": e.provider.distribution,
            "version": e.provider.version,
            "description": _description(e.cls),
        }
        for e in registry.entries()
    ]
    broken = [{"plugin": b.plugin, "distribution": b.distribution, "error": b.error} for b in registry.broken]
    if as_json:
        print(json.dumps({"plugins": rows, "broken": broken}, indent=2))
        return
    table = Table(title="calnet plugins")
    for col in ("kind", "name", "distribution", "version", "description"):
        table.add_column(col)
    for r in rows:
        table.add_row(r["kind"], r["name"], r["distribution"], r["version"], r["description"])
    console.print(table)
    for b in broken:
        err_console.print(f"[yellow]broken plugin[/] {b['plugin']} ({b['distribution']}): {b['error']}", highlight=False, soft_wrap=True)


@app.command()
@one_line_errors
def show(
    attributes: Annotated[list[str] | None, typer.Argument(help="attributes in order, base first")] = None,
    robot: Annotated[str, typer.Option(help="robot name")] = "ball2d",
    control: Annotated[str, typer.Option(help="position or force")] = "position",
    task: Annotated[Path | None, typer.Option(help="a task file (TOML or JSON) instead")] = None,
    image: Annotated[Path | None, typer.Option(help="write a rendered PNG here")] = None,
    steps: Annotated[int, typer.Option(min=0, max=1_000_000, help="random-action steps to take")] = 50,
    random_level: Annotated[float | None, typer.Option(help="random level of the initial state")] = None,
    seed: Annotated[int, typer.Option(min=0, max=2**63 - 1, help="seed of the random actions and the initial state")] = 0,
    save_task: Annotated[Path | None, typer.Option(help="write the task spec (TOML or JSON) here")] = None,
    force: Annotated[bool, typer.Option(help="overwrite --save-task and --image")] = False,
) -> None:
    """Compose a task, step it with random actions, and describe (and render) it."""
    import numpy as np

    from calnet_core.tasks.env import BatchEnv
    from calnet_core.util.files import refuse_existing

    for path in (save_task, image):
        if path is not None:
            refuse_existing(path, force)
    spec = _task(task, robot, attributes or [], control, random_level)
    env = BatchEnv(spec, num_envs=1, seed=seed)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    total = 0.0
    for _ in range(steps):
        _, reward, _, _, _ = env.step(rng.uniform(-1, 1, (1, env.robot.nu)))
        total += float(reward[0])
    table = Table(title=f"task {spec.robot} + " + " + ".join(env.ids))
    table.add_column("instance")
    table.add_column("state s_i (size)")
    table.add_column("reward terms")
    for attribute in env.attributes:
        fields = env.state_fields[attribute.instance]
        table.add_row(
            attribute.instance,
            ", ".join(f"{f.name}[{f.size}]" for f in fields) + f" ({sum(f.size for f in fields)})",
            ", ".join(attribute.reward_terms) or "-",
        )
    console.print(table)
    console.print(
        f"robot {spec.robot} ({spec.control}), action size {env.robot.nu}, "
        f"{env.model.nbody} bodies, {env.model.ngeom} geoms; "
        f"return of {steps} random steps: {total:.3f}"
    )
    if save_task is not None:
        spec.save(save_task)
        console.print(f"task spec written to {save_task}")
    if image is not None:
        import imageio.v3 as iio

        from calnet_core.util.files import atomic_write_bytes

        atomic_write_bytes(image, iio.imwrite("<bytes>", env.render(0), extension=image.suffix or ".png"))
        console.print(f"image written to {image}")
    env.close()


# --- learning -----------------------------------------------------------------------------------
train_app = typer.Typer(help="Train a base module, an attribute module, or plain PPO; --resume RUN_DIR continues a run.")
app.add_typer(train_app, name="train")


@train_app.callback(invoke_without_command=True)
def train_group(
    ctx: typer.Context,
    resume: Annotated[Path | None, typer.Option("--resume", help="continue the run in this folder from its last checkpoint")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress bar (with --resume)")] = False,
) -> None:
    if resume is not None:
        if ctx.invoked_subcommand is not None:
            _fail(f"--resume continues a run with its own config; expected no subcommand, found {ctx.invoked_subcommand!r}")
        _resume(resume, quiet)
        raise typer.Exit()
    if ctx.invoked_subcommand is None:
        console.print(ctx.get_help())
        raise typer.Exit()


@one_line_errors
def _resume(run_dir: Path, quiet: bool) -> None:
    from calnet_core.learn.train import resume

    result = resume(run_dir, progress=not quiet)
    _summary(result, run_dir)


ConfigOpt = Annotated[Path | None, typer.Option("--config", "-c", help="a TOML training config (calnet_core.learn.config.TrainConfig)")]
SetOpt = Annotated[list[str] | None, typer.Option("--set", "-s", help="override a config field: KEY=VALUE, e.g. ppo.learning_rate=1e-3")]
OutOpt = Annotated[Path | None, typer.Option("--out", "-o", help="run folder (default: runs/<kind>-<time>)")]
StepsOpt = Annotated[int | None, typer.Option("--steps", help="environment-step budget (total_steps)")]
SeedOpt = Annotated[int | None, typer.Option("--seed", min=0, max=2**63 - 1, help="random seed")]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="no progress bar")]
WorkersOpt = Annotated[
    int | None,
    typer.Option(
        "--workers", help="processes that train together, one per core (workers; data parallel, a seed fixes the result for each count)"
    ),
]


def _config(
    kind: str,
    config: Path | None,
    overrides: list[str] | None,
    steps: int | None,
    seed: int | None,
    extra: dict | None = None,
    workers: int | None = None,
):
    from calnet_core.learn.config import TrainConfig, defaults_for

    sets = list(overrides or [])
    if steps is not None:
        sets.append(f"total_steps={steps}")
    if workers is not None:
        sets.append(f"workers={workers}")
    if seed is not None:
        sets.append(f"seed={seed}")
    defaults = defaults_for(kind)  # type: ignore[arg-type]
    for key, value in (extra or {}).items():
        defaults[key] = value
    return TrainConfig.load(config, sets, defaults)


def _run_dir(out: Path | None, kind: str) -> Path:
    import datetime as dt

    if out is not None:
        return out
    return Path("runs") / f"{kind}-{dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"


def _refuse_existing(path: Path, force: bool) -> None:
    """A new run folder, or with --force an old one emptied of what calnet wrote (nothing else)."""
    from calnet_core.util.files import prepare_folder

    prepare_folder(path, force)


def _summary(result, run_dir: Path) -> None:
    meta = result.module.meta
    last = result.metrics[-1] if result.metrics else {}
    console.print(
        f"trained {meta.describe()}: {meta.steps:,} steps, {meta.iterations} iterations, "
        f"random level {meta.random_level}, last success rate {last.get('success_rate', float('nan')):.1%}"
    )
    if meta.evaluation is not None:  # eval.every: the last evaluation during training, and whether it stopped it
        spec = meta.train_config.get("eval", {})
        found = meta.evaluation
        stop = spec.get("stop_at")
        metric = spec.get("metric", "clean_success")
        passed = stop is not None and found.get(metric, -float("inf")) >= stop
        console.print(
            f"last evaluation at {int(found['steps']):,} steps ({spec.get('episodes')} episodes, seed "
            f"{spec.get('seed')}): clean success {found['clean_success']:.1%}, success {found['success']:.1%}"
            if "clean_success" in found
            else f"last evaluation at {int(found['steps']):,} steps: mean return {found['return']:.2f}"
        )
        if passed:
            console.print(f"stopped there: {metric} reached eval.stop_at = {stop:g}")
    console.print(f"module written to {run_dir / 'module.safetensors'}")
    if (run_dir / "best.safetensors").exists():
        console.print(f"best evaluated module written to {run_dir / 'best.safetensors'}")
    if result.cascade is not None:
        console.print(f"cascade written to {run_dir / 'cascade.safetensors'}")


@train_app.command("base")
@one_line_errors
def train_base_cmd(
    config: ConfigOpt = None,
    set_: SetOpt = None,
    out: OutOpt = None,
    steps: StepsOpt = None,
    seed: SeedOpt = None,
    workers: WorkersOpt = None,
    robot: Annotated[str | None, typer.Option(help="robot (default ball2d) when the config has no task")] = None,
    control: Annotated[str, typer.Option(help="position or force")] = "position",
    task: Annotated[Path | None, typer.Option(help="a task file whose first attribute is the base")] = None,
    force: Annotated[bool, typer.Option(help="start an existing run folder again (its old files are removed)")] = False,
    quiet: QuietOpt = False,
) -> None:
    """Train a base module (target reaching) under Algorithm 1's curriculum."""
    from calnet_core.learn.config import default_base_task
    from calnet_core.learn.train import train_base
    from calnet_core.tasks.task import TaskSpec

    cfg = _config("base", config, set_, steps, seed, workers=workers)
    if task is not None:
        spec = TaskSpec.load(task)
        cfg = cfg.model_copy(update={"task": TaskSpec.from_dict({**spec.to_dict(), "attributes": spec.to_dict()["attributes"][:1]})})
    elif cfg.task is None or robot is not None:
        cfg = cfg.model_copy(update={"task": default_base_task(robot or "ball2d", control)})
    run_dir = _run_dir(out, "base")
    _refuse_existing(run_dir, force)
    _summary(train_base(cfg, run_dir, progress=not quiet), run_dir)


@train_app.command("attribute")
@one_line_errors
def train_attribute_cmd(
    name: Annotated[str, typer.Argument(help="the attribute to learn, e.g. obstacle")],
    on: Annotated[Path, typer.Option("--on", help="the base module or cascade to build on (frozen)")],
    config: ConfigOpt = None,
    set_: SetOpt = None,
    out: OutOpt = None,
    steps: StepsOpt = None,
    seed: SeedOpt = None,
    workers: WorkersOpt = None,
    param: Annotated[list[str] | None, typer.Option("--param", "-p", help="an attribute parameter, KEY=VALUE")] = None,
    state_only: Annotated[bool, typer.Option("--state-only", help="the compensate network sees s_i only, not a_{i-1}")] = False,
    task: Annotated[
        Path | None, typer.Option(help="train on this task: the cascade's instances, then NAME's (default: the cascade's task plus NAME)")
    ] = None,
    force: Annotated[bool, typer.Option(help="start an existing run folder again (its old files are removed)")] = False,
    quiet: QuietOpt = False,
) -> None:
    """Train a compensate module for attribute NAME on top of a frozen base or cascade."""
    from calnet_core.learn.config import parse_value
    from calnet_core.learn.train import train_attribute

    sets = list(set_ or [])
    if state_only:
        sets.append("compensate.sees_prev_action=false")
    cfg = _config("attribute", config, sets, steps, seed, workers=workers)
    same = cfg.attribute is not None and cfg.attribute.name == name
    params = dict(cfg.attribute.params) if same else {}
    for item in param or []:
        key, sep, raw = item.partition("=")
        if not sep:
            _fail(f"--param is KEY=VALUE, found {item!r}")
        params[key.strip()] = parse_value(raw.strip())
    from calnet_core.tasks.registry import get_registry

    get_registry().attribute(name)  # an unknown name fails here, with a suggestion
    from calnet_core.tasks.task import AttributeSpec

    kept = cfg.attribute.model_dump(exclude={"name", "params"}, exclude_unset=True) if same else {}  # its id and ranges
    cfg = cfg.model_copy(update={"attribute": AttributeSpec(name=name, params=params, **kept)})
    if task is not None:
        from calnet_core.tasks.task import TaskSpec

        cfg = cfg.model_copy(update={"task": TaskSpec.load(task)})
    run_dir = _run_dir(out, name)
    _refuse_existing(run_dir, force)
    _summary(train_attribute(cfg, on, run_dir, progress=not quiet), run_dir)


@train_app.command("ppo")
@one_line_errors
def train_ppo_cmd(
    env: Annotated[str | None, typer.Option("--env", help="a Gymnasium id, e.g. InvertedPendulum-v5")] = None,
    task: Annotated[
        Path | None, typer.Option(help="a calnet task file: one PPO network on every instance's state (the paper's baseline)")
    ] = None,
    reverse: Annotated[bool, typer.Option(help="with --task: reverse curriculum (RCL), initial states around the target")] = False,
    no_curriculum: Annotated[bool, typer.Option("--no-curriculum", help="with --task: train at the terminal level throughout")] = False,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    out: OutOpt = None,
    steps: StepsOpt = None,
    seed: SeedOpt = None,
    force: Annotated[bool, typer.Option(help="start an existing run folder again (its old files are removed)")] = False,
    quiet: QuietOpt = False,
) -> None:
    """Plain PPO: on a Gymnasium id, or on a whole calnet task under the curriculum (the paper's baselines)."""
    from calnet_core.learn.train import train_flat, train_gym
    from calnet_core.tasks.task import TaskSpec

    if (env is None) == (task is None):
        _fail("expected exactly one of --env GYM_ID or --task FILE")
    run_dir = _run_dir(out, "ppo")
    _refuse_existing(run_dir, force)
    if env is not None:
        cfg = _config("ppo", config, set_, steps, seed, {"env_id": env})
        result = train_gym(cfg, run_dir, progress=not quiet)
        name = env
    else:
        sets = list(set_ or [])
        if reverse:
            sets.append('curriculum.init_mode="reverse"')
        if no_curriculum:
            sets.append("curriculum.enabled=false")
        cfg = _config("base", config, sets, steps, seed)
        cfg = cfg.model_copy(update={"task": TaskSpec.load(task)})  # type: ignore[arg-type]
        result = train_flat(cfg, run_dir, progress=not quiet)
        name = str(task)
    last = [r["episode_return"] for r in result.metrics[-5:] if "episode_return" in r]
    console.print(
        f"trained PPO on {name}: {result.module.meta.steps:,} steps; mean return of the last "
        f"iterations {sum(last) / max(len(last), 1):.2f}; module written to {run_dir / 'module.safetensors'}"
    )


@train_app.command("finetune")
@one_line_errors
def train_finetune_cmd(
    cascade: Annotated[Path, typer.Argument(help="a cascade (or base module) file")],
    task: Annotated[Path | None, typer.Option(help="fine-tune on this task instead of the cascade's")] = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    out: OutOpt = None,
    steps: StepsOpt = None,
    seed: SeedOpt = None,
    workers: WorkersOpt = None,
    force: Annotated[bool, typer.Option(help="start an existing run folder again (its old files are removed)")] = False,
    quiet: QuietOpt = False,
) -> None:
    """Fine-tune the last module of a cascade on its task, the earlier modules frozen."""
    from calnet_core.learn.train import finetune
    from calnet_core.tasks.task import TaskSpec

    cfg = _config("finetune", config, set_, steps, seed, workers=workers)
    if task is not None:
        cfg = cfg.model_copy(update={"task": TaskSpec.load(task)})
    run_dir = _run_dir(out, "finetune")
    _refuse_existing(run_dir, force)
    result = finetune(cfg, cascade, run_dir, progress=not quiet)
    _summary(result, run_dir)


@app.command()
@one_line_errors
def assemble(
    base: Annotated[Path, typer.Argument(help="the base module file")],
    modules: Annotated[list[Path] | None, typer.Argument(help="compensate module files, in cascade order")] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="the cascade file to write")] = Path("cascade.safetensors"),
    task: Annotated[
        Path | None, typer.Option(help="a task file to bind the modules to (default: the base's task plus one instance per module)")
    ] = None,
    force: Annotated[bool, typer.Option(help="overwrite --out")] = False,
    order: Annotated[
        str,
        typer.Option(
            help="'auto' (the default): by fragility, the most fragile last, near-ties tried on the task "
            "(docs/results.md); 'given': the order of the task (or of MODULES); "
            "'search': try every order on the task, keep the best clean success"
        ),
    ] = "auto",
    instances: Annotated[
        str,
        typer.Option(
            help="how the instances of one module side by side in the chain are fed: 'shared': each gets the action "
            "before them and their corrections are summed (their order does not matter); 'series': each gets "
            "the one before it"
        ),
    ] = "shared",
    strict: Annotated[
        bool, typer.Option(help="refuse a task whose parameters lie outside the ranges its modules were trained for (else: a warning)")
    ] = False,
) -> None:
    """Chain a base and compensate modules into a cascade file; one module may serve several instances."""
    from calnet_core.cascade.assemble import assemble as build
    from calnet_core.cascade.ordering import describe_order
    from calnet_core.policy.module import PolicyModule
    from calnet_core.tasks.task import TaskSpec
    from calnet_core.util.files import refuse_existing

    refuse_existing(out, force, "cascade file")
    loaded: dict[Path, PolicyModule] = {}
    for path in [base, *(modules or [])]:
        key = path.resolve()
        if key not in loaded:
            loaded[key] = PolicyModule.load(path)
    spec = TaskSpec.load(task) if task is not None else None
    with warnings_as_lines():
        cascade = build(
            loaded[base.resolve()], [loaded[p.resolve()] for p in modules or []], spec, order=order, instances=instances, strict=strict
        )
    cascade.save(out)
    for line in cascade.describe():
        console.print(f"  {line}", highlight=False)
    for line in describe_order(cascade.order):
        console.print(f"  {line}", highlight=False)
    console.print(f"cascade of {len(cascade.bindings)} stages ({len(cascade.modules)} modules) written to {out}")


@app.command("eval")
@one_line_errors
def eval_cmd(
    file: Annotated[Path, typer.Argument(help="a cascade or base module file")],
    task: Annotated[Path | None, typer.Option(help="evaluate on this task (default: the file's own)")] = None,
    episodes: Annotated[int, typer.Option(min=1, max=10_000_000, help="number of episodes")] = 200,
    num_envs: Annotated[int, typer.Option(min=1, max=65_536, help="environments run together (at most one per episode)")] = 50,
    seed: Annotated[int, typer.Option(min=0, max=2**63 - 1, help="seed of the initial states")] = 1000,
    random_level: Annotated[float | None, typer.Option(help="random level of the initial state (default: the task's)")] = None,
    stochastic: Annotated[bool, typer.Option(help="sample actions instead of taking the mean")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="print the report as JSON")] = False,
    video: Annotated[Path | None, typer.Option(help="also record a few episodes to this .mp4 or .gif")] = None,
    force: Annotated[bool, typer.Option(help="overwrite --video")] = False,
    strict: Annotated[
        bool, typer.Option(help="refuse a task whose parameters lie outside the ranges its modules were trained for (else: a warning)")
    ] = False,
) -> None:
    """Evaluate a cascade: clean success (reached, no violation), success, each attribute's violation
    rate, return and length, with 95% intervals."""
    import torch

    from calnet_core.cascade.chain import load_policy
    from calnet_core.cascade.evaluate import evaluate, evaluate_gym, record_video
    from calnet_core.policy.module import PolicyModule
    from calnet_core.tasks.task import TaskSpec
    from calnet_core.util.files import refuse_existing

    torch.set_num_threads(1)  # small MLPs: one thread is never slower
    if video is not None:
        refuse_existing(video, force, "video file")
    cascade = load_policy(file)
    if isinstance(cascade, PolicyModule):  # a plain PPO policy on a Gymnasium id
        result = evaluate_gym(cascade, episodes=episodes, seed=seed, deterministic=not stochastic)
        if as_json:
            print(result.model_dump_json(indent=2))
        else:
            console.print(f"{cascade.meta.env_id}: {episodes} episodes, return {result.text()}", highlight=False)
        return
    spec = TaskSpec.load(task) if task is not None else None
    with warnings_as_lines():
        report = evaluate(
            cascade,
            spec,
            episodes=episodes,
            num_envs=num_envs,
            seed=seed,
            deterministic=not stochastic,
            random_level=random_level,
            strict=strict,
        )
    if as_json:
        print(report.model_dump_json(indent=2))
    else:
        for line in cascade.describe():
            console.print(f"  {line}", highlight=False)
        for line in report.lines():
            console.print(line, highlight=False)
    if video is not None:
        record_video(cascade, video, spec, seed=seed, deterministic=not stochastic)
        if not as_json:
            console.print(f"video written to {video}")


@app.command()
@one_line_errors
def plot(
    runs: Annotated[list[Path], typer.Argument(help="run folders (with metrics.jsonl)")],
    out: Annotated[Path, typer.Option("--out", "-o", help="the PNG to write")] = Path("training.png"),
    label: Annotated[list[str] | None, typer.Option(help="a legend label per run")] = None,
    steps: Annotated[bool, typer.Option(help="environment steps on the x axis instead of iterations")] = False,
    force: Annotated[bool, typer.Option(help="overwrite --out")] = False,
) -> None:
    """Plot episode return, success and random level against iterations (the paper's Fig. 7 axes)."""
    from calnet_core.apps.plot import plot_runs
    from calnet_core.util.files import refuse_existing

    refuse_existing(out, force, "plot file")
    if label and len(label) != len(runs):
        _fail(f"expected one --label per run ({len(runs)}), found {len(label)}")
    plot_runs(list(runs), out, labels=label, x_axis="steps" if steps else "iteration")
    console.print(f"plot written to {out}")


@app.command()
@one_line_errors
def sweep(
    file: Annotated[Path, typer.Argument(help="a sweep file (TOML): robots, controls, attributes, seeds, variants")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="folder of the runs and the results (default: runs/sweeps/NAME)")] = None,
    ray: Annotated[bool, typer.Option("--ray", help='run each training as a Ray task (pip install "calnet\\[ray]")')] = False,
    address: Annotated[str | None, typer.Option(help="the Ray cluster to use (with --ray; default: a local instance)")] = None,
) -> None:
    """Train and evaluate a grid of modules (bases first), skipping runs already done; one results table."""
    from calnet_core.apps.sweep import SweepConfig, run_sweep

    config = SweepConfig.load(file)
    folder = out or Path("runs") / "sweeps" / config.name
    rows = run_sweep(
        config,
        folder,
        root=file.parent,
        ray_address=address,
        use_ray=ray or address is not None,
        log=lambda m: console.print(m, highlight=False, soft_wrap=True),
    )
    done = sum(r["status"] == "done" for r in rows)
    console.print(f"{done} of {len(rows)} runs done; results in {folder / 'results.md'} (.csv, .json)")
    if done < len(rows):
        raise typer.Exit(code=1)


@app.command()
@one_line_errors
def demo(
    out: Annotated[Path, typer.Option("--out", "-o", help="folder for the runs and the report")] = Path("calnet-demo"),
    seed: Annotated[int, typer.Option(min=0, max=2**63 - 1, help="random seed")] = 0,
    quick: Annotated[bool, typer.Option(help="tiny budgets: a smoke run of the pipeline")] = False,
    video: Annotated[bool, typer.Option(help="record a video of the zero-shot cascade")] = True,
    force: Annotated[bool, typer.Option(help="start an existing demo folder again (its old files are removed)")] = False,
    quiet: QuietOpt = False,
) -> None:
    """Train a base and an obstacle module on ball2d, assemble two obstacles zero-shot, evaluate, report."""
    from calnet_core.apps.demo import run_demo
    from calnet_core.util.files import DEMO_ENTRIES, prepare_folder

    prepare_folder(out, force, DEMO_ENTRIES, "demo folder")
    result = run_demo(out, quick=quick, seed=seed, progress=not quiet, video=video, log=lambda m: console.print(f"[bold]{m}[/]"))
    for name, report in result.reports.items():
        coll = report.violations_by_attribute.get("obstacle")
        console.print(
            f"  {name:<48} clean success {report.clean_success.rate:6.1%}   success {report.success.rate:6.1%}"
            + (f"   collisions {coll.rate:6.1%}" if coll else ""),
            highlight=False,
            soft_wrap=True,
        )
    console.print(f"report written to {result.report_path} ({result.seconds:.0f} s)")


def main() -> None:
    """The ``calnet`` command. A bad option or argument is one line too, as calnet's own errors
    are, rather than a framed box (the rendering backend is chosen in calnet_cli/__init__.py,
    before MuJoCo is imported)."""
    import sys

    # click's exception classes, from the click typer runs on (its own copy in newer typers)
    usage_error, click_exception = typer.BadParameter.__mro__[1:3]
    no_args_is_help = getattr(sys.modules[usage_error.__module__], "NoArgsIsHelpError", ())
    try:
        code = app(standalone_mode=False)
    except no_args_is_help as exc:  # `calnet` alone: the help, as before
        exc.show()
        sys.exit(exc.exit_code)
    except click_exception as exc:
        ctx = getattr(exc, "ctx", None)
        where = f" (see {ctx.command_path} --help)" if isinstance(exc, usage_error) and ctx is not None else ""
        err_console.print(f"[bold red]error:[/] {' '.join(exc.format_message().split())}{where}", highlight=False, soft_wrap=True)
        sys.exit(exc.exit_code)
    except typer.Abort:
        err_console.print("[bold yellow]aborted[/]")
        sys.exit(1)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
