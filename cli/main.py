"""`calnet`: list plugins, show and check composed tasks.

Each command builds its input and calls one library function. Errors that calnet raises on
purpose are printed as one line with a non-zero exit, never as a traceback.
"""

from __future__ import annotations

import functools
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, NoReturn, ParamSpec, TypeVar

import typer
from rich.console import Console
from rich.table import Table

from calnet_core.errors import CalnetError

P = ParamSpec("P")
R = TypeVar("R")

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="calnet: learn task attributes separately and assemble them (CALNet).")
console = Console()
err_console = Console(stderr=True)


def _fail(message: str) -> NoReturn:
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code=2)


def one_line_errors(command: Callable[P, R]) -> Callable[P, R]:
    """Turn calnet's own errors, and anything unforeseen, into one line and exit code 2."""

    @functools.wraps(command)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        if os.environ.get("CALNET_DEBUG"):
            return command(*args, **kwargs)
        try:
            return command(*args, **kwargs)
        except CalnetError as exc:
            _fail(str(exc))
        except (typer.Exit, typer.Abort, KeyboardInterrupt):
            raise
        except Exception as exc:
            _fail(f"{exc.__class__.__name__}: {exc} (set CALNET_DEBUG=1 for the traceback)")

    return wrapper


def _task(task_file: Path | None, robot: str | None, attributes: list[str], control: str,
          random_level: float | None):
    from calnet_core.task import AttributeSpec, TaskSpec
    if task_file is not None:
        spec = TaskSpec.load(task_file)
    else:
        spec = TaskSpec.from_dict({"robot": robot or "ball2d", "control": control,
                                   "attributes": [AttributeSpec(name=a).model_dump(exclude_none=True)
                                                  for a in (attributes or ["reaching"])]},
                                  where="task from the command line")
    if random_level is not None:
        spec = TaskSpec.from_dict({**spec.to_dict(), "random_level": random_level})
    return spec


@app.command()
@one_line_errors
def plugins(as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False) -> None:
    """List every robot and attribute, who provides it, and plugins that failed to load."""
    from calnet_core.registry import get_registry
    registry = get_registry()
    rows = [{"kind": e.kind, "name": e.name, "plugin": e.provider.plugin,
             "distribution": e.provider.distribution, "version": e.provider.version,
             "description": getattr(e.cls, "description", "") or (e.cls.__doc__ or "").strip().splitlines()[0]}
            for e in registry.entries()]
    broken = [{"plugin": b.plugin, "distribution": b.distribution, "error": b.error}
              for b in registry.broken]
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
        err_console.print(f"[yellow]broken plugin[/] {b['plugin']} ({b['distribution']}): {b['error']}",
                          highlight=False, soft_wrap=True)


@app.command()
@one_line_errors
def show(
    attributes: Annotated[list[str] | None, typer.Argument(help="attributes in order, base first")] = None,
    robot: Annotated[str, typer.Option(help="robot name")] = "ball2d",
    control: Annotated[str, typer.Option(help="position or force")] = "position",
    task: Annotated[Path | None, typer.Option(help="a task file (TOML or JSON) instead")] = None,
    image: Annotated[Path | None, typer.Option(help="write a rendered PNG here")] = None,
    steps: Annotated[int, typer.Option(help="random-action steps to take")] = 50,
    random_level: Annotated[float | None, typer.Option(help="random level of the initial state")] = None,
    seed: int = 0,
    save_task: Annotated[Path | None, typer.Option(help="write the task spec (TOML or JSON) here")] = None,
) -> None:
    """Compose a task, step it with random actions, and describe (and render) it."""
    import numpy as np

    from calnet_core.env import BatchEnv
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
        table.add_row(attribute.instance, ", ".join(f"{f.name}[{f.size}]" for f in fields)
                      + f" ({sum(f.size for f in fields)})", ", ".join(attribute.reward_terms) or "-")
    console.print(table)
    console.print(f"robot {spec.robot} ({spec.control}), action size {env.robot.nu}, "
                  f"{env.model.nbody} bodies, {env.model.ngeom} geoms; "
                  f"return of {steps} random steps: {total:.3f}")
    if save_task is not None:
        spec.save(save_task)
        console.print(f"task spec written to {save_task}")
    if image is not None:
        import imageio.v3 as iio
        iio.imwrite(image, env.render(0))
        console.print(f"image written to {image}")
    env.close()


def main() -> None:
    app()


if __name__ == "__main__":
    main()
