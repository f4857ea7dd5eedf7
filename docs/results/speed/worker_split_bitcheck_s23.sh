#!/usr/bin/env bash
# One process and two workers split by data train what they trained at COMMIT, tensor for tensor,
# after worker_split was added. Run from the checkout (calnet installed from it, editable); OUT
# is a scratch folder. COMMIT's calnet_core comes from a git worktree put first on PYTHONPATH
# (the CLI, plugins and robots are the checkout's: unchanged since).
#   bash docs/results/speed/worker_split_bitcheck_s23.sh OUT [COMMIT]
# Session 23 ran it with COMMIT 6d75b56: 19, 19 and 25 tensors, all equal.
set -euo pipefail
out=$(realpath -m "${1:?usage: worker_split_bitcheck_s23.sh OUT [COMMIT]}")
commit=${2:-6d75b56}
root=$(git rev-parse --show-toplevel)
mkdir -p "$out"
git worktree add -q --detach "$out/tree" "$commit"
trap 'git -C "$root" worktree remove --force "$out/tree"' EXIT
cd "$out"  # not the checkout: python puts the working directory first on sys.path
for which in before after; do
  if [ "$which" = before ]; then export PYTHONPATH="$out/tree"; else unset PYTHONPATH; fi
  python -c "import calnet_core, sys; print('$which:', calnet_core.__file__)
sys.exit('$which' == 'before' and not calnet_core.__file__.startswith('$out/tree/'))"
  python -m calnet_cli.main train base --steps 200000 --seed 3 --out "$out/$which/base" --force --quiet > /dev/null
  python -m calnet_cli.main train base --steps 131072 --seed 3 --workers 2 --out "$out/$which/base2" --force --quiet > /dev/null
  python -m calnet_cli.main train attribute obstacle --on "$root/examples/modules/ball2d_base.safetensors" \
    --config "$root/examples/configs/obstacle.toml" --steps 131072 --set min_steps=0 --workers 2 --seed 3 \
    --out "$out/$which/obstacle2" --force --quiet > /dev/null
done
OUT="$out" python - <<'PY'
import os
import torch
from safetensors.torch import load_file
out = os.environ["OUT"]
for run in ("base", "base2", "obstacle2"):
    a, b = load_file(f"{out}/before/{run}/module.safetensors"), load_file(f"{out}/after/{run}/module.safetensors")
    print(run, len(a), "tensors, all equal:", a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a))
PY
