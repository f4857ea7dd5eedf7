#!/usr/bin/env bash
# The ball2d results of docs/results.md: a base, then, for two seeds, one module per attribute
# trained alone on it (examples/configs/), and the composition matrix over both module sets:
# every attribute alone, every ordered pair, three obstacles, in the task's order and in the
# order `--order auto` picks, plus fine-tuning where zero-shot misses the target.
# About an hour on 2 cores. Usage: examples/reproduce_results.sh [OUT_DIR]
# The shipped base and force-disturbance modules were trained with the autograd PPO update of tests/ppo_oracle.py,
# which agrees with calnet's update to float32 rounding at each step: remade here, they come out close, not to the bit.
# The shipped obstacle module is obstacle.toml's seed 2 (lean update), the best of seeds 0-3 alone on other episodes:
# calnet train attribute obstacle --on examples/modules/ball2d_base.safetensors --config examples/configs/obstacle.toml --seed 2
set -euo pipefail
out=${1:-runs/results}
here=$(dirname "$0")
mkdir -p "$out"

calnet train base --config "$here/configs/base.toml" --seed 0 --out "$out/base" --force
calnet eval "$out/base/module.safetensors" --episodes 400 --json > "$out/eval_base.json"

for seed in 0 1; do
  BASE="$out/base/module.safetensors" "$here/train_module_set.sh" "$out/seed$seed" "$seed"
done

python "$here/composition_matrix.py" --set "seed 0=$out/seed0/{attr}.safetensors" --set "seed 1=$out/seed1/{attr}.safetensors" \
  --order given --order auto --json-dir "$out/composition" --heatmap "$out/composition.png"
python "$here/composition_matrix.py" --set "seed 0=$out/seed0/{attr}.safetensors" --order auto --finetune 500000 \
  --json-dir "$out/composition_finetuned" --heatmap "$out/composition_finetuned.png"
calnet plot "$out/base" "$out/seed0/runs/obstacle" "$out/seed0/runs/door" "$out/seed0/runs/speed_limit" \
  "$out/seed0/runs/force_disturbance" --out "$out/training.png"
