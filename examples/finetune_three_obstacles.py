"""The paper's fallback on three obstacles: fine-tune one of three copies of the obstacle module.

Zero-shot, one obstacle module serves all three obstacles, so it cannot be fine-tuned alone
(``calnet train finetune`` refuses a last module bound several times). Here the cascade holds
three copies of it, one per obstacle; the last copy is fine-tuned on the three-obstacle task with
the base and the first two copies frozen, and the cascade is evaluated before and after on the
same episodes as the composition matrix (400, seed 1000, deterministic).

    python examples/finetune_three_obstacles.py [--steps 500000] [--modules examples/modules/ball2d_{attr}.safetensors]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from calnet_core.apps.composition import composition_task
from calnet_core.cascade.assemble import assemble
from calnet_core.cascade.evaluate import evaluate
from calnet_core.learn.config import TrainConfig, defaults_for
from calnet_core.learn.train import finetune
from calnet_core.policy.module import PolicyModule

HERE = Path(__file__).parent


def line(name: str, report) -> str:
    per = " / ".join(f"{report.violations[i].rate:.1%}" for i in sorted(report.violations))
    return (
        f"{name:34} clean success {report.clean_success.text()}, success {report.success.rate:.1%}, "
        f"collisions {report.violations_by_attribute['obstacle'].rate:.1%} ({per} by obstacle)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=500_000)
    parser.add_argument("--seed", type=int, default=0, help="the fine-tuning's seed")
    parser.add_argument("--modules", default=str(HERE / "modules" / "ball2d_{attr}.safetensors"))
    parser.add_argument("--episodes", type=int, default=400)
    parser.add_argument("--eval-seed", type=int, default=1000)
    args = parser.parse_args()
    names = ("obstacle",) * 3
    task = composition_task(names)
    base = PolicyModule.load(args.modules.format(attr="base"))
    copies = [PolicyModule.load(args.modules.format(attr="obstacle")) for _ in names]  # three objects: one per obstacle
    cascade = assemble(base, copies, task, order="given")  # three copies of one module: their task order
    print(line("zero-shot (three copies)", evaluate(cascade, task, args.episodes, seed=args.eval_seed)), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        cascade.save(Path(tmp) / "cascade.safetensors")
        config = TrainConfig.load(None, [f"total_steps={args.steps}", f"seed={args.seed}", "checkpoint_every=0"], defaults_for("finetune"))
        result = finetune(config, Path(tmp) / "cascade.safetensors", Path(tmp) / "run", progress=False)
    assert result.cascade is not None
    tuned = evaluate(result.cascade, task, args.episodes, seed=args.eval_seed)
    print(line(f"fine-tuned, last copy, {result.module.meta.steps:,} steps", tuned), flush=True)


if __name__ == "__main__":
    main()
