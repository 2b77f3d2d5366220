#!/usr/bin/env bash
# Expert success over 200 evaluation seeds per task (issue 58: >= 95% on every faithful task).
# Writes docs/results/experts/<task>.json; run from the repository root.
set -euo pipefail
out=docs/results/experts
mkdir -p "$out"
for task in ${TASKS:-push_box lift_ball handover_item_easy pick_laptop sweep_dustpan aloha_transfer_cube aloha_insertion}; do
  ${KSTAR:-.venv/bin/kstar} expert --task "$task" --episodes "${EPISODES:-200}" --seed 100000 --json --quiet \
    | tail -n 1 > "$out/$task.json"
  python3 -c "import json,sys; d=json.load(open('$out/$task.json')); print(f\"{d['task']:>20}: {d['success_rate']:.0%} over {d['episodes']} ({d['seconds_per_episode']:.2f} s/episode, IK failures {d['ik_failures']}, arm contacts {d['arm_contacts']})\")"
done
