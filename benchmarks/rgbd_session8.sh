#!/bin/bash
# Issue 12, session 8: the keyframe recipe with images (cpu config), KStar.
# push_box: merge 0.01 + keyframe samples + start keyframe dropped; aloha_transfer_cube: merge + samples.
# Used as: benchmarks/rgbd_session8.sh cell OUT TASK DEMOS POLICY [--set ...] (docs/results/benchmark_rgbd/README.md);
# OUT/data/TASK_rgbd96 must hold the store (a hard-linked copy of outputs/bench_rgbd/data/TASK_rgbd96).
export OMP_NUM_THREADS=1 MUJOCO_GL=egl
cd "$(dirname "$0")/.."
mkdir -p logs
# the cpu preset as it was until session 12 (it is now the session-10 recipe these scripts built up to): pinned,
# so that these scripts still reproduce the cells of docs/results/benchmark_rgbd (a later --set wins)
PRE_S12_CPU="--set vit_keypoints=0 --set vit_keypoint_pixels=false --set vit_keypoint_norm=false
  --set vit_keypoint_temperature=1.0 --set aux_keypoints=0 --set aux_object_state=0 --set inference_steps=2
  --set lr=2e-4"
cell() {  # cell OUT TASK DEMOS POLICY [args]
  out=$1; t=$2; d=$3; p=$4; shift 4
  echo "$(date +%T) start $out $t $p"
  .venv/bin/kstar benchmark --tasks $t --demos $d --policies $p --seeds 1 --config cpu --steps 2000 \
    --checkpoint-every 500 --validate 10 --episodes 100 --workers 1 --ik-seed current --out $out \
    $PRE_S12_CPU --set vit_attention_dropout=0.1 --set keyframe_merge=0.01 --set keyframe_samples=true "$@" \
    > logs/$(basename $out)_${t}_$p.log 2>&1
  echo "$(date +%T) done $out $t $p rc=$?"
}
"$@"
