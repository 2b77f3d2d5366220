#!/bin/bash
# Issue 12, session 10: rgbd_session9.sh's cell with the keypoint features batch-normalised
# (vit_keypoint_norm; docs/results/benchmark_rgbd/README.md, "Session 10"). A later --steps / --set wins.
# Used as: benchmarks/rgbd_session10.sh cell OUT TASK DEMOS POLICY [--set ...]
# The ALOHA cells add --steps 2000 --set lr=5e-4, as session 9's transfer-cube cell did.
cd "$(dirname "$0")/.."
cell() {  # cell OUT TASK DEMOS POLICY [args]
  benchmarks/rgbd_session9.sh cell "$1" "$2" "$3" "$4" --set vit_keypoint_norm=true "${@:5}"
}
"$@"
