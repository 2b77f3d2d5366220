"""Rebuild the session-9 image reports over every cell done; copy them to docs/results/benchmark_rgbd/session9/.

Run from the repository root: python benchmarks/rgbd_session9_reports.py
"""

import shutil
from pathlib import Path

from kstar.benchmark import BenchmarkPlan, write_report

common = dict(
    seeds=1, config="cpu", steps=1000, checkpoint_every=500, validate=10, episodes=100, workers=1, ik_seed="current"
)
over = {
    "vit_attention_dropout": 0.1,
    "keyframe_merge": 0.01,
    "keyframe_samples": True,
    "keyframe_merge_start": True,
    "vit_keypoints": 32,
    "vit_keypoint_pixels": True,
    "aux_object_state": 0.5,
    "inference_steps": 10,
}
plans = {
    "outputs/rgbd9": BenchmarkPlan(
        tasks=("lift_ball", "push_box", "handover_item_easy", "pick_laptop", "sweep_dustpan"),
        demos=(100,),
        policies=("kstar", "dp-ee"),
        overrides={**over, "point_clip": 0.0},
        **common,
    ),
    "outputs/rgbd9_aloha": BenchmarkPlan(
        tasks=("aloha_transfer_cube", "aloha_insertion"),
        demos=(50,),
        policies=("kstar", "dp-ee"),
        overrides={**over, "point_clip": 2.0, "lr": 5e-4},
        **{**common, "steps": 2000},
    ),
}
for out, plan in plans.items():
    write_report(out, plan)
    dest = Path("docs/results/benchmark_rgbd/session9") / ("aloha" if "aloha" in out else "panda")
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("report.md", "report.json"):
        shutil.copy(Path(out) / name, dest / name)
    if (Path(out) / "plots").exists():
        shutil.copytree(Path(out) / "plots", dest / "plots", dirs_exist_ok=True)
    print(dest)
