#!/usr/bin/env bash
# The paper's Fig. 7: on ball2d reaching + obstacle, the CALNet obstacle module (on a frozen base)
# against PPO from scratch with the curriculum (CL) and with the reverse curriculum (RCL). All three
# train on the same task and reward (by default the sparse one: +10 on the target, -1 a step in
# contact), start at random level 0.05 and use the same PPO settings. Plots return, success and
# random level per iteration. The reverse curriculum's starts keep clear of the target (no 1-step
# successes), and the obstacle is placed on the way from home, the same at every random level.
# Usage: examples/fig7.sh BASE_MODULE [OUT_DIR] [SEED] [STEPS] [TASK_FILE]
set -euo pipefail
base=$1
out=${2:-runs/fig7}
seed=${3:-0}
steps=${4:-3000000}
here=$(dirname "$0")
task=${5:-$here/tasks/ball2d_obstacle_way.toml}  # the same obstacles at every random level
common=(--seed "$seed" --steps "$steps" --set curriculum.initial_level=0.05 --force --quiet)

calnet train attribute obstacle --on "$base" --task "$task" --out "$out/calnet" "${common[@]}"
calnet train ppo --task "$task" --out "$out/ppo_cl" "${common[@]}"
calnet train ppo --task "$task" --reverse --out "$out/ppo_rcl" "${common[@]}"
calnet plot "$out/calnet" "$out/ppo_cl" "$out/ppo_rcl" --label "CALNet (obstacle module on the base)" \
  --label "PPO + curriculum" --label "PPO + reverse curriculum" --out "$out/fig7.png"
