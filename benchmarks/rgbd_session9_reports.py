"""Rebuild the session-9 image reports over every cell done; copy them to docs/results/benchmark_rgbd/session9/.

Run from the repository root: python benchmarks/rgbd_session9_reports.py

Each benchmark directory's settings come from its own ``plan.json`` (the last ``rgbd_session9.sh`` cell run
there), widened to every task and policy of the report; ``write_report`` skips the cells not done.
"""

import json
import shutil
from pathlib import Path

from kstar.benchmark import BenchmarkPlan, write_report

REPORTS = {  # benchmark directory -> (tasks, destination)
    "outputs/rgbd9": (("lift_ball", "push_box", "handover_item_easy", "pick_laptop", "sweep_dustpan"), "panda"),
    "outputs/rgbd9_aloha": (("aloha_transfer_cube", "aloha_insertion"), "aloha"),
}
for out, (tasks, name) in REPORTS.items():
    last = json.loads((Path(out) / "plan.json").read_text())
    write_report(out, BenchmarkPlan(**{**last, "tasks": tasks, "policies": ("kstar", "dp-ee")}))
    dest = Path("docs/results/benchmark_rgbd/session9") / name
    dest.mkdir(parents=True, exist_ok=True)
    for f in ("report.md", "report.json"):
        shutil.copy(Path(out) / f, dest / f)
    if (Path(out) / "plots").exists():
        shutil.copytree(Path(out) / "plots", dest / "plots", dirs_exist_ok=True)
    print(dest)
