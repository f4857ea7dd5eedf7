"""One-off (session 25): a commit's training loop against the checkout's, in alternating
subprocesses, at train_speed.py's settings (64 envs x 64 steps, minibatch 1024, 10 epochs, the
base on ball2d reaching, no curriculum, one torch thread). The commit's calnet_core comes from TREE
(a git worktree, put first on PYTHONPATH); the rate is the loop's own clock after its first
iteration, as in train_speed.py. Prints each pair and the median ratio after / before, with the
lowest and highest pair.

    git worktree add --detach TREE 592f356
    python docs/results/speed/train_ab_s25.py TREE --pairs 5 --set workers=2 --set worker_split=networks
"""

import argparse
import os
import statistics
import subprocess
import sys

CHILD = """
import sys
import torch
from calnet_core.learn.config import TrainConfig, default_base_task, defaults_for
from calnet_core.learn.train import train_base
torch.set_num_threads(1)
steps, envs, extra = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3:]
rollout = max(8, 4096 // envs)
cfg = TrainConfig.load(None, [f"total_steps={steps}", "curriculum.enabled=false", "checkpoint_every=0",
                              f"ppo.num_envs={envs}", f"ppo.rollout_steps={rollout}",
                              f"ppo.minibatch_size={min(1024, envs * rollout)}", "ppo.epochs=10", *extra],
                       defaults_for("base"))
if __name__ == "__main__":
    rows = train_base(cfg.model_copy(update={"task": default_base_task("ball2d")}), progress=False).metrics
    print((rows[-1]["steps"] - rows[0]["steps"]) / (rows[-1]["time"] - rows[0]["time"]))
"""


def rate(tree: str | None, steps: int, envs: int, extra: list[str]) -> float:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    if tree is not None:
        env["PYTHONPATH"] = tree
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(steps), str(envs), *extra],
        env=env,
        check=True,
        capture_output=True,
        text=True,
        cwd=tree or os.getcwd(),
    )
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tree", help="a worktree of the commit to compare against")
    parser.add_argument("--pairs", type=int, default=5)
    parser.add_argument("--steps", type=int, default=196608)
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--set", action="append", default=[], help="a config override for both, e.g. workers=2")
    args = parser.parse_args()
    tree = os.path.realpath(args.tree)
    ratios = []
    for pair in range(args.pairs):
        order = (tree, None) if pair % 2 == 0 else (None, tree)  # alternate which goes first
        rates = {which: rate(which, args.steps, args.envs, args.set) for which in order}
        ratios.append(rates[None] / rates[tree])
        print(f"pair {pair}: before {rates[tree]:,.0f}, after {rates[None]:,.0f} steps/s, after / before {ratios[-1]:.3f}", flush=True)
    print(
        f"{args.envs} envs, {' '.join(args.set) or 'one process'}: after / before {statistics.median(ratios):.3f}x "
        f"[{min(ratios):.3f}, {max(ratios):.3f}] over {args.pairs} pairs"
    )


if __name__ == "__main__":
    main()
