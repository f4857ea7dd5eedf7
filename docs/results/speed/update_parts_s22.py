"""One-off: where one minibatch of the lean update goes, by part: the policy's forward, loss and
backward; the value's; and the rest (gradient norm, Adam, statistics). A copy of
``calnet_core/learn/lean.py`` with timers around the three parts is loaded beside the real one, and
five updates per setting are timed on the ball2d-sized rollout of ``update_gather_s19.py``
(64 envs x 64 steps, 10 epochs, 64-64 tanh), at minibatch 512 (one worker's share with
``workers = 2``) and 1024.

    python docs/results/speed/update_parts_s22.py
"""

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from update_gather_s19 import case, load_source

from calnet_core.learn import lean
from calnet_core.learn.ppo import PPOConfig

MARKS = [  # (line of lean.py, what goes before it)
    ("                self.flat.grad.zero_()\n", "                _t0 = time.perf_counter()\n"),
    ("                # value: vf_coef", "                _t1 = time.perf_counter()\n"),
    ("                entropy = (log_std", "                _t2 = time.perf_counter()\n"),
]


def timed_lean():
    source = Path(lean.__file__).read_text()
    for line, before in MARKS:
        assert source.count(line) == 1, line
        source = source.replace(line, before + line)
    after = "                count += 1\n"
    assert source.count(after) == 1
    source = source.replace(
        after,
        after + "                _t3 = time.perf_counter()\n"
        "                TIMES[0] += _t1 - _t0; TIMES[1] += _t2 - _t1; TIMES[2] += _t3 - _t2; TIMES[3] += 1\n",
    )
    source = source.replace("import math\n", "import math\nimport time\n\nTIMES = [0.0, 0.0, 0.0, 0]\n", 1)
    return load_source(source, "lean_timed")


def main() -> None:
    torch.set_num_threads(1)
    timed = timed_lean()
    for gate in (False, True):
        policy, value, rollout, adv, ret = case(gate)
        updater = timed.LeanUpdater(policy, value, 3e-4)
        for m in (512, 1024):
            cfg = PPOConfig(num_envs=64, rollout_steps=64, minibatch_size=m, epochs=10)
            updater.update(rollout, adv, ret, cfg, torch.Generator().manual_seed(0))  # untimed: allocations
            timed.TIMES[:] = [0.0, 0.0, 0.0, 0]
            for r in range(5):
                updater.update(rollout, adv, ret, cfg, torch.Generator().manual_seed(r))
            n = timed.TIMES[3]
            p, v, rest = (timed.TIMES[i] / n * 1e6 for i in range(3))
            print(
                f"gate={gate}, minibatch {m}: policy {p:.0f} us, value {v:.0f} us, norm + Adam + statistics "
                f"{rest:.0f} us; {p + v + rest:.0f} us a minibatch, {(p + v + rest) / m:.2f} us a row"
            )


if __name__ == "__main__":
    main()
