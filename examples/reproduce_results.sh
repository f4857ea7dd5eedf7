#!/usr/bin/env bash
# The results of docs/results.md: a base, obstacle / door / speed-limit modules, zero-shot assembly.
# About 25 minutes on 2 cores. Usage: examples/reproduce_results.sh [OUT_DIR] [SEED]
set -euo pipefail
out=${1:-runs/results}
seed=${2:-0}
here=$(dirname "$0")
mkdir -p "$out"

calnet train base --config "$here/configs/base.toml" --seed "$seed" --out "$out/base" --force
base="$out/base/module.safetensors"
calnet eval "$base" --episodes 400 --json > "$out/eval_base.json"

for attr in obstacle door speed_limit; do
  calnet train attribute "$attr" --on "$base" --config "$here/configs/$attr.toml" --seed "$seed" --out "$out/$attr" --force
  calnet eval "$out/$attr/cascade.safetensors" --task "$here/tasks/ball2d_$attr.toml" --episodes 400 --json > "$out/eval_$attr.json"
  calnet eval "$base" --task "$here/tasks/ball2d_$attr.toml" --episodes 400 --json > "$out/eval_base_on_$attr.json"
done

# the compensate network without a_{i-1} (state only), on the obstacle
calnet train attribute obstacle --on "$base" --config "$here/configs/obstacle.toml" --state-only --seed "$seed" \
  --out "$out/obstacle_state_only" --force
calnet eval "$out/obstacle_state_only/cascade.safetensors" --task "$here/tasks/ball2d_obstacle.toml" --episodes 400 \
  --json > "$out/eval_obstacle_state_only.json"

# zero-shot: one obstacle module bound to both obstacles of a task never trained
for variant in obstacle obstacle_state_only; do
  calnet assemble "$base" "$out/$variant/module.safetensors" --task "$here/tasks/ball2d_two_obstacles.toml" \
    --out "$out/two_obstacles_$variant.safetensors" --force
  calnet eval "$out/two_obstacles_$variant.safetensors" --episodes 400 --json > "$out/eval_two_obstacles_$variant.json"
done
calnet eval "$base" --task "$here/tasks/ball2d_two_obstacles.toml" --episodes 400 --json > "$out/eval_base_on_two_obstacles.json"

calnet plot "$out/base" "$out/obstacle" "$out/door" "$out/speed_limit" --out "$out/training.png"
calnet eval "$out/two_obstacles_obstacle.safetensors" --episodes 4 --video "$out/two_obstacles.mp4" > /dev/null
python "$here/results_table.py" "$out"
