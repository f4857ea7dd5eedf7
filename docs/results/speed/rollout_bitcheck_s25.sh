#!/usr/bin/env bash
# The trainings of COMMIT, tensor for tensor and metric for metric, after session 25's trims of the
# lean update and the rollout. Run from the checkout (calnet installed from it, editable); OUT is
# a scratch folder. COMMIT's calnet_core comes from a git worktree put first on PYTHONPATH (the
# CLI, plugins and robots are the checkout's: unchanged since).
#   bash docs/results/speed/rollout_bitcheck_s25.sh OUT [COMMIT]
# Each run: a base in one process (with its curriculum), with two workers split by data and by
# networks, overlapped, with the reference update; an obstacle module in one process and with two
# workers split by networks. Compared: every tensor of the module file, and every row of
# metrics.jsonl without its clock fields (time, fps, rollout_seconds, update_seconds).
# Session 25 ran it with COMMIT 592f356: docs/results/speed/rollout_bitcheck_s25.txt.
set -euo pipefail
out=$(realpath -m "${1:?usage: rollout_bitcheck_s25.sh OUT [COMMIT]}")
commit=${2:-592f356}
root=$(git rev-parse --show-toplevel)
mkdir -p "$out"
git worktree add -q --detach "$out/tree" "$commit"
trap 'git -C "$root" worktree remove --force "$out/tree"' EXIT
cd "$out"  # not the checkout: python puts the working directory first on sys.path
base="$root/examples/modules/ball2d_base.safetensors"
for which in before after; do
  if [ "$which" = before ]; then export PYTHONPATH="$out/tree"; else unset PYTHONPATH; fi
  python -c "import calnet_core, sys; print('$which:', calnet_core.__file__)
sys.exit('$which' == 'before' and not calnet_core.__file__.startswith('$out/tree/'))"
  train() { python -m calnet_cli.main train "$@" --seed 3 --force --quiet > /dev/null; }
  train base --steps 196608 --out "$which/base"
  train base --steps 131072 --workers 2 --out "$which/base_data"
  train base --steps 131072 --workers 2 --set worker_split=networks --out "$which/base_networks"
  train base --steps 131072 --set ppo.overlap=true --out "$which/base_overlap"
  train base --steps 65536 --set ppo.update=reference --out "$which/base_reference"
  train attribute obstacle --on "$base" --config "$root/examples/configs/obstacle.toml" --steps 131072 \
    --set min_steps=0 --out "$which/obstacle"
  train attribute obstacle --on "$base" --config "$root/examples/configs/obstacle.toml" --steps 131072 \
    --set min_steps=0 --workers 2 --set worker_split=networks --out "$which/obstacle_networks"
done
python - <<'PY'
import json
import torch
from safetensors.torch import load_file
CLOCK = {"time", "fps", "rollout_seconds", "update_seconds"}
def rows(path):
    with open(path) as f:
        return [{k: v for k, v in json.loads(line).items() if k not in CLOCK} for line in f]
for run in ("base", "base_data", "base_networks", "base_overlap", "base_reference", "obstacle", "obstacle_networks"):
    a, b = load_file(f"before/{run}/module.safetensors"), load_file(f"after/{run}/module.safetensors")
    same = a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    ra, rb = rows(f"before/{run}/metrics.jsonl"), rows(f"after/{run}/metrics.jsonl")
    print(f"{run:18} {len(a)} tensors, all equal: {same}; {len(ra)} metrics rows, all equal: {ra == rb}")
PY
