#!/usr/bin/env bash
# docs/results.md, "Modules over their parameter ranges": the ball2d obstacle, door and speed-limit
# modules trained over their declared ranges on the shipped base (seed 0), each swept over its
# ranges beside the shipped module trained at one point, and the composition matrix of both sets at
# the default parameters and with every parameter drawn, over four evaluation seeds.
# About 1.5 hours on 2 cores. Usage: examples/reproduce_ranges.sh [OUT_DIR]
set -euo pipefail
out=${1:-runs/ranges}
here=$(dirname "$0")
modules="$here/modules"
base="$modules/ball2d_base.safetensors"
mkdir -p "$out/set"

for attr in obstacle door speed_limit; do
  calnet train attribute "$attr" --on "$base" --config "$here/configs/${attr}_ranges.toml" --workers 2 --out "$out/$attr" --force
  cp "$out/$attr/module.safetensors" "$out/set/ball2d_$attr.safetensors"
done

params() { [ "$1" = door ] && echo '{"sees_size": true}' || echo '{}'; }
points() { [ "$1" = obstacle ] && echo 6 || echo 5; }
for attr in obstacle door speed_limit; do
  python "$here/range_sweep.py" "$base" "$modules/ball2d_$attr.safetensors" --points "$(points $attr)" --out "$out/sweep_${attr}_point"
  python "$here/range_sweep.py" "$base" "$out/set/ball2d_$attr.safetensors" --points "$(points $attr)" --no-base \
    --params "$(params $attr)" --out "$out/sweep_${attr}_ranged"
  python "$here/range_sweep.py" --replot "$out/sweep_${attr}_ranged/range_sweep.json" \
    --compare "$out/sweep_${attr}_point/range_sweep.json" --out "$out/sweep_${attr}_ranged"
done

ranged="ranged=$out/set/ball2d_{attr}.safetensors|$modules/ball2d_{attr}.safetensors"
for seed in 1000 1001 1002 1003; do
  python "$here/composition_matrix.py" --set "$ranged" --order auto --task-param door.sees_size=true --seed "$seed" --json-dir "$out/matrix/ranged_s$seed"
  python "$here/composition_matrix.py" --set "$ranged" --order auto --task-param door.sees_size=true --ranges --seed "$seed" --json-dir "$out/matrix/ranged_drawn_s$seed"
  python "$here/composition_matrix.py" --order auto --seed "$seed" --json-dir "$out/matrix/shipped_s$seed"
  python "$here/composition_matrix.py" --order auto --ranges --seed "$seed" --json-dir "$out/matrix/shipped_drawn_s$seed"
done
for kind in ranged ranged_drawn shipped shipped_drawn; do
  python "$here/composition_matrix.py" --from-json "$out"/matrix/${kind}_s*/*.json --json-dir "$out/matrix/$kind"
done
