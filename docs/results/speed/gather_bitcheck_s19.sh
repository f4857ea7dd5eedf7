#!/usr/bin/env bash
# The lean update before (7e58954, or COMMIT) and after gathering each epoch once (or the later
# change after COMMIT): the same trainings, the same tensors. Run from the checkout (calnet
# installed from it); OUT is a scratch folder.
#   bash docs/results/speed/gather_bitcheck_s19.sh OUT [COMMIT]
# "before" runs the CLI with calnet_core.learn.lean replaced by COMMIT's (from git; lean.py must be the
# only file of calnet_core that changed since), "after" the checkout as it is.
# Session 22 ran it with COMMIT 08a0050 for the update's fewer passes.
set -euo pipefail
out=${1:?usage: gather_bitcheck_s19.sh OUT [COMMIT]}
export BEFORE=${2:-7e58954}
mkdir -p "$out"
cli() {  # $1: before or after, then the CLI's arguments
  python - "$@" <<'PY'
import os, runpy, subprocess, sys, types
which, args = sys.argv[1], sys.argv[2:]
if which == "before":
    before = os.environ["BEFORE"]
    source = subprocess.run(["git", "show", f"{before}:calnet_core/learn/lean.py"], check=True, capture_output=True, text=True).stdout
    import calnet_core
    lean = types.ModuleType("calnet_core.learn.lean")
    exec(compile(source, f"calnet_core/learn/lean.py@{before}", "exec"), lean.__dict__)
    sys.modules["calnet_core.learn.lean"] = calnet_core.learn.lean = lean
    assert before != "7e58954" or "index_select" not in source
sys.argv = ["calnet", *args]
runpy.run_module("calnet_cli.main", run_name="__main__")
PY
}
for which in before after; do
  cli $which train base --steps 200000 --seed 3 --out "$out/$which/base" --force --quiet
  cli $which train attribute obstacle --on "$out/$which/base/module.safetensors" --config examples/configs/obstacle.toml \
    --steps 150000 --set min_steps=0 --seed 3 --out "$out/$which/obstacle" --force --quiet
done
python - "$out" <<'PY'
import sys
from safetensors.torch import load_file
out = sys.argv[1]
for name in ("base", "obstacle"):
    a, b = (load_file(f"{out}/{w}/{name}/module.safetensors") for w in ("before", "after"))
    same = a.keys() == b.keys() and all(a[k].equal(b[k]) for k in a)
    print(f"{name}: {len(a)} tensors, identical before and after: {same}")
PY
