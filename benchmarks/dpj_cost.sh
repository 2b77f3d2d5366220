#!/bin/bash
# What a DP-J cell with images costs (docs/results/evaluation_speed.md, "what a DP-J cell with images
# costs"): a short `cpu` training on a store, then an evaluation of a few episodes. A 30-step policy fails
# every episode, so each runs DP-J's whole dense budget (1.5x the longest demo, in chunks of 8 control
# steps): the cost of a failing episode, which bounds a DP-J cell's evaluation.
#
#   benchmarks/dpj_cost.sh STORE TASK [STEPS] [EPISODES]     (run folder and results under $OUT, default /tmp/dpj_cost)
set -eo pipefail  # a failed training stops the script instead of evaluating nothing
cd "$(dirname "$0")/.."
STORE=${1:?give the episode store}; TASK=${2:?give the task}; STEPS=${3:-30}; EPISODES=${4:-2}
OUT=${OUT:-/tmp/dpj_cost}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} MUJOCO_GL=${MUJOCO_GL:-egl}
KSTAR=${KSTAR:-.venv/bin/kstar}
# a rerun measures a fresh training (kstar train would refuse the old folder). $OUT is marked as this
# script's before it trains, so a rerun after a failed training removes that run too; a run folder in an
# unmarked $OUT is yours and is never removed
if [ -e "$OUT/run" ] && [ ! -e "$OUT/.dpj_cost" ]; then
  echo "dpj_cost: $OUT/run exists and is not this script's; set OUT to an empty folder" >&2; exit 2
fi
mkdir -p "$OUT" && touch "$OUT/.dpj_cost"
rm -rf "$OUT/run"
TIME="/usr/bin/time -f %es_wall_%Us_user_%Ss_sys"  # CPU seconds: the figure that does not depend on what else runs
$TIME $KSTAR train --task "$TASK" --data "$STORE" --config cpu --policy dp-j --steps "$STEPS" \
  --set checkpoint_every="$STEPS" --out "$OUT/run" --quiet --json | tail -1
$TIME $KSTAR eval --checkpoint "$OUT/run" --task "$TASK" --episodes "$EPISODES" --seed 100000 --ik-seed current --json \
  | tail -1 > "$OUT/eval.json"
cat "$OUT/eval.json"
