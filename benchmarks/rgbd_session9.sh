#!/bin/bash
# Issue 12, session 9: the image cells with the session-8 backbone options (docs/results/benchmark_rgbd/README.md):
# the keyframe recipe, 32 spatial-softmax keypoints whose attention also sees the pixels, the auxiliary
# object-state loss (0.5), 10 DDIM steps, 1000 training steps, IK seeded by the current joints; i.e.
# rgbd_session8.sh's cell with these options (a later --steps / --set wins).
# Used as: benchmarks/rgbd_session9.sh cell OUT TASK DEMOS POLICY [--set ...]
# A store missing from OUT/data is collected by the benchmark itself; do not start two cells that would
# both collect the same store (hard-link an existing one with cp -al instead).
cd "$(dirname "$0")/.."
cell() {  # cell OUT TASK DEMOS POLICY [args]
  benchmarks/rgbd_session8.sh cell "$1" "$2" "$3" "$4" --steps 1000 --set keyframe_merge_start=true \
    --set vit_keypoints=32 --set vit_keypoint_pixels=true --set aux_object_state=0.5 --set inference_steps=10 \
    "${@:5}"
}
"$@"
