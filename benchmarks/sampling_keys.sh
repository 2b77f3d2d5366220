#!/bin/bash
# Issue 16, session 8 (docs/results/sampling.md): the keyframe-recipe runs at 1/2/5/10 steps, then the
# hard tasks' merge01_keys_start checkpoints (outputs/hard, benchmarks/hard_tasks.py) at 2 steps.
# outputs/sampling_keys/ddpm/runs/TASK/kstar/dD_s0 link the session-7 runs (outputs/keys_fewstep,
# outputs/aloha_keys); their 1- and 2-step evaluations ran in session 7, the 10-step file is each run's
# own evaluation hard-linked under its k10 name, so this script evaluated the 5-step cells only.
export OMP_NUM_THREADS=1 MUJOCO_GL=egl
cd "$(dirname "$0")/.."
mkdir -p logs
echo "$(date +%T) sampling_keys"
.venv/bin/python benchmarks/sampling.py --out outputs/sampling_keys --heads ddpm --steps-list 1,2,5,10 \
  --report docs/results/sampling_keys --students outputs/sampling_keys/none > logs/sampling_keys.log 2>&1
echo "$(date +%T) hard tasks at 2 steps"
for t in handover_item_easy pick_laptop sweep_dustpan; do
  for p in kstar dp-ee; do
    .venv/bin/kstar eval --checkpoint outputs/hard/merge01_keys_start/runs/$t/$p/d100_s0 --task $t --episodes 100 \
      --seed 100000 --ik-seed current --denoising-steps 2 --json --quiet > logs/hard2_${t}_$p.json 2> logs/hard2_${t}_$p.log
    echo "$(date +%T) $t $p rc=$?"
  done
done
echo "$(date +%T) done"
