"""Sweep an attribute module over its declared parameter ranges: clean success at each point, with
the base alone beside it, and a plot.

    python examples/range_sweep.py BASE MODULE [--param radius] [--points 6] [--seeds 4]
        [--episodes 400] [--first 5000] [--out DIR] [--params JSON] [--no-base] [--compare JSON]
    python examples/range_sweep.py --replot DIR/range_sweep.json --compare OTHER/range_sweep.json --out DIR

For each ranged parameter of the module's attribute (``--param`` to pick), ``--points`` values
from the attribute's declared ``TrainRange``, ends included, the others at the plugin's defaults
(one whose range is a fraction of the swept one keeps its default fraction):
the task is reaching plus the attribute with the plugin's default parameters (not the module's
training aids, such as a collision that ends the episode) and ``--params``, the cascade is assembled on it, and it is
evaluated on ``--seeds`` evaluation seeds of ``--episodes`` episodes each, from ``--first`` on.
A number is the pooled rate of all those episodes with its 95% Wilson interval; each seed's own
rate is in the JSON. Writes ``DIR/range_sweep.json`` and ``DIR/range_sweep.png``.
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import numpy as np
import torch

from calnet_core.cascade.assemble import assemble
from calnet_core.cascade.chain import Binding, Cascade
from calnet_core.cascade.coverage import OutsideRangeWarning
from calnet_core.cascade.evaluate import Rate, evaluate, wilson
from calnet_core.policy.module import PolicyModule
from calnet_core.tasks.ranges import declared
from calnet_core.tasks.registry import get_registry
from calnet_core.tasks.task import TaskSpec


def pooled(reports: list, pick) -> dict:
    counts = [pick(r).count for r in reports]
    n = sum(r.episodes for r in reports)
    low, high = wilson(sum(counts), n)
    return {"rate": sum(counts) / n, "low": low, "high": high, "per_seed": [pick(r).rate for r in reports], "episodes": n}


def sweep_point(base: PolicyModule, module: PolicyModule, spec: TaskSpec, seeds: range, episodes: int, with_base: bool = True) -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OutsideRangeWarning)  # the sweep goes outside on purpose (an old module)
        cascade = assemble(base, [module], spec)
        ours = [evaluate(cascade, spec, episodes=episodes, seed=s) for s in seeds]
        # the base alone on the same task: its module is left out of the cascade, not the attribute
        alone = Cascade(spec, [base], [Binding(0, spec.attributes[0].id or "")])
        base_reports = [evaluate(alone, spec, episodes=episodes, seed=s) for s in seeds] if with_base else []
    instance = spec.attributes[1].id or ""
    out = {"cascade": rates(ours, instance)}
    if base_reports:
        out["base_alone"] = rates(base_reports, instance)
    return out


def rates(reports: list, instance: str) -> dict:
    none = Rate(rate=0, low=0, high=0, count=0)
    return {
        "clean_success": pooled(reports, lambda r: r.clean_success),
        "violation": pooled(reports, lambda r: r.violations.get(instance, none)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base", type=Path, nargs="?")
    parser.add_argument("module", type=Path, nargs="?")
    parser.add_argument("--replot", type=Path, help="draw a sweep's range_sweep.json again (with --compare) instead of running one")
    parser.add_argument("--param", action="append", help="a ranged parameter to sweep (repeat; default: every one)")
    parser.add_argument("--points", type=int, default=6, help="values a parameter, its range's ends included")
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--episodes", type=int, default=400)
    parser.add_argument("--first", type=int, default=5000, help="the first evaluation seed (training evaluates on 2000)")
    parser.add_argument("--out", type=Path, default=Path("range_sweep"))
    parser.add_argument("--no-base", action="store_true", help="leave out the base alone (half the time)")
    parser.add_argument(
        "--compare", type=Path, action="append", default=[], help="another sweep's range_sweep.json, drawn beside this one (repeat)"
    )
    parser.add_argument(
        "--params", type=json.loads, default={}, help="other parameters of the task's attribute, as JSON (door: '{\"sees_size\": true}')"
    )
    args = parser.parse_args()
    others = [json.loads(path.read_text()) for path in args.compare]
    if args.replot is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        plot(json.loads(args.replot.read_text()), args.out / "range_sweep.png", others)
        print(f"written {args.out / 'range_sweep.png'}")
        return
    if args.base is None or args.module is None:
        parser.error("expected BASE and MODULE (or --replot JSON)")
    torch.set_num_threads(1)
    base, module = PolicyModule.load(args.base), PolicyModule.load(args.module)
    attribute = module.meta.attribute or ""
    params_cls = get_registry().attribute(attribute).Params
    ranges = declared(params_cls)
    names = args.param or list(ranges)
    defaults = params_cls().model_dump()
    seeds = range(args.first, args.first + args.seeds)
    results: dict = {
        "base": str(args.base),
        "module": str(args.module),
        "attribute": attribute,
        "trained_ranges": {k: v.model_dump() for k, v in (module.meta.train_ranges or {}).items()},
        "seeds": list(seeds),
        "episodes_per_seed": args.episodes,
        "sweeps": {},
    }
    for name in names:
        span = ranges[name]
        rows = []
        for value in np.linspace(span.low, span.high, args.points):
            absolute = float(value) * (defaults[span.of] if span.of else 1.0)
            # a parameter whose range is a fraction of this one keeps its default fraction (the
            # speed limit's amplitude follows its base)
            params = {n: defaults[n] / defaults[name] * absolute for n, r in ranges.items() if r.of == name and defaults[name]}
            params = {**params, **args.params, name: absolute}
            spec = TaskSpec.from_dict(
                {
                    "robot": base.meta.robot,
                    "control": base.meta.control,
                    "attributes": [base.meta.task["attributes"][0], {"name": attribute, "params": params}],
                },
                where=f"{name} = {absolute:g}",
            )
            row = {"value": absolute, **sweep_point(base, module, spec, seeds, args.episodes, not args.no_base)}
            rows.append(row)
            c = row["cascade"]["clean_success"]
            alone = f"; base alone {row['base_alone']['clean_success']['rate']:.1%}" if "base_alone" in row else ""
            print(
                f"{name} = {absolute:.3g}: clean success {c['rate']:.1%} [{c['low']:.1%}, {c['high']:.1%}], "
                f"violation {row['cascade']['violation']['rate']:.1%}{alone}",
                flush=True,
            )
        results["sweeps"][name] = rows
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "range_sweep.json").write_text(json.dumps(results, indent=2) + "\n")
    plot(results, args.out / "range_sweep.png", others)
    print(f"written {args.out / 'range_sweep.json'} and {args.out / 'range_sweep.png'}")


def label_of(results: dict) -> str:
    """A sweep's module, by how it was trained."""
    return "module trained over its ranges" if results["trained_ranges"] else "module trained at one point"


def plot(results: dict, path: Path, others: list[dict] = ()) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sweeps = results["sweeps"]
    fig, axes = plt.subplots(1, len(sweeps), figsize=(4.0 * len(sweeps) + 3.2, 3.6), squeeze=False)
    for ax, (name, rows) in zip(axes[0], sweeps.items(), strict=True):
        x = [r["value"] for r in rows]
        mine = label_of(results)
        # the base alone from this sweep, or else from the first compared one that has it (the same episodes)
        with_base = next((r for r in [rows, *(o["sweeps"].get(name) or [] for o in others)] if r and "base_alone" in r[0]), None)
        for key, label, colour, source in (("cascade", mine, "tab:blue", rows), ("base_alone", "base alone", "tab:gray", with_base)):
            if not source:
                continue
            clean = [r[key]["clean_success"] for r in source]
            xs = [r["value"] for r in source]
            ax.plot(xs, [c["rate"] for c in clean], "o-", color=colour, label=f"{label}: clean success")
            ax.fill_between(xs, [c["low"] for c in clean], [c["high"] for c in clean], color=colour, alpha=0.2)
        ax.plot(x, [r["cascade"]["violation"]["rate"] for r in rows], "s--", color="tab:red", label=f"{mine}: violation")
        for other, colour in zip(others, ("tab:orange", "tab:purple", "tab:brown"), strict=False):
            theirs = other["sweeps"].get(name)
            if theirs:
                label = label_of(other)
                for key, style in (("clean_success", "o-"), ("violation", "s:")):
                    values = [r["cascade"][key]["rate"] for r in theirs]
                    ax.plot([r["value"] for r in theirs], values, style, color=colour, label=f"{label}: {key.replace('_', ' ')}")
        trained = results["trained_ranges"].get(name)
        if trained and trained.get("of") is None:
            ax.axvspan(trained["low"], trained["high"], color="tab:green", alpha=0.08, label="trained range")
        ax.set_xlabel(name)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(f"rate ({len(results['seeds'])} seeds x {results['episodes_per_seed']} episodes)")
    handles, labels = axes[0][0].get_legend_handles_labels()
    right = 1 - 3.2 / (4.0 * len(sweeps) + 3.2)  # the legend's column
    fig.legend(handles, labels, fontsize=7, loc="center left", bbox_to_anchor=(right, 0.5))
    fig.suptitle(f"{results['attribute']} module over its declared ranges", fontsize=10)
    fig.tight_layout(rect=(0, 0, right, 1))
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
