#!/bin/bash
# Issue 12, session 10: rgbd_session9.sh's cell with the keypoint readout fixed (docs/results/benchmark_rgbd/
# README.md, "Session 10"): keypoint 0 of every view supervised by the first object's position
# (aux_keypoints=1.0), the spatial softmax started at temperature 0.1, the keypoint features batch-normalised,
# and the preset's point_clip (2). A later --steps / --set wins.
# Used as: benchmarks/rgbd_session10.sh cell OUT TASK DEMOS POLICY [--set ...]
# The ALOHA cells add --steps 2000 --set lr=5e-4, as session 9's transfer-cube cell did.
cd "$(dirname "$0")/.."
cell() {  # cell OUT TASK DEMOS POLICY [args]
  benchmarks/rgbd_session9.sh cell "$1" "$2" "$3" "$4" --set vit_keypoint_norm=true \
    --set vit_keypoint_temperature=0.1 --set aux_keypoints=1.0 "${@:5}"
}
"$@"
