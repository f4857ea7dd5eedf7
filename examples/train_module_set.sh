#!/usr/bin/env bash
# One module set for the composition matrix: a module per attribute, each trained alone on a base
# (the shipped ball2d base, or BASE=FILE) with the configs of examples/configs/, plus any overrides.
# Usage: [BASE=FILE] examples/train_module_set.sh OUT_DIR SEED [--set KEY=VALUE ...]
# Then:  python examples/composition_matrix.py --set NAME='OUT_DIR/{attr}.safetensors'
set -euo pipefail
out=$1
seed=$2
shift 2
here=$(dirname "$0")
mkdir -p "$out"
cp "${BASE:-$here/modules/ball2d_base.safetensors}" "$out/base.safetensors"
for attr in obstacle door speed_limit force_disturbance; do
  calnet train attribute "$attr" --on "$out/base.safetensors" --config "$here/configs/$attr.toml" --seed "$seed" \
    --out "$out/runs/$attr" --force --quiet "$@"
  cp "$out/runs/$attr/module.safetensors" "$out/$attr.safetensors"
done
