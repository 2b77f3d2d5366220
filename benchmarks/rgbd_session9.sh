#!/bin/bash
# Issue 12, session 9: the image cells with the session-8 backbone options (docs/results/benchmark_rgbd/README.md):
# the keyframe recipe, 32 spatial-softmax keypoints whose attention also sees the pixels, the auxiliary
# object-state loss (0.5), 10 DDIM steps, 1000 training steps, IK seeded by the current joints.
# Used as: benchmarks/rgbd_session9.sh cell OUT TASK DEMOS POLICY [--set ...]
# A store missing from OUT/data is collected by the benchmark itself; do not start two cells that would
# both collect the same store (hard-link an existing one with cp -al instead).
export OMP_NUM_THREADS=1 MUJOCO_GL=egl
cd "$(dirname "$0")/.."
mkdir -p logs
cell() {  # cell OUT TASK DEMOS POLICY [args]
  out=$1; t=$2; d=$3; p=$4; shift 4
  echo "$(date +%T) start $out $t $p"
  .venv/bin/kstar benchmark --tasks $t --demos $d --policies $p --seeds 1 --config cpu --steps 1000 \
    --checkpoint-every 500 --validate 10 --episodes 100 --workers 1 --ik-seed current --out $out \
    --set vit_attention_dropout=0.1 --set keyframe_merge=0.01 --set keyframe_samples=true \
    --set keyframe_merge_start=true --set vit_keypoints=32 --set vit_keypoint_pixels=true \
    --set aux_object_state=0.5 --set inference_steps=10 "$@" \
    > logs/$(basename $out)_${t}_$p.log 2>&1
  echo "$(date +%T) done $out $t $p rc=$?"
}
"$@"
