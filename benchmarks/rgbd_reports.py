"""Rebuild the image reports of sessions 9 and 10 over every cell done; copy them to docs/results/benchmark_rgbd/.

Run from the repository root: python benchmarks/rgbd_reports.py

Each benchmark directory's settings come from its own ``plan.json`` (the last ``rgbd_session9.sh`` or
``rgbd_session10.sh`` cell run there), widened to every task and policy of the report; ``write_report`` skips
the cells not done.
"""

import json
import shutil
from pathlib import Path

from kstar.benchmark import BenchmarkPlan, write_report

PANDA = ("lift_ball", "push_box", "handover_item_easy", "pick_laptop", "sweep_dustpan")
ALOHA = ("aloha_transfer_cube", "aloha_insertion")
REPORTS = {  # benchmark directory -> (tasks, destination under docs/results/benchmark_rgbd)
    "outputs/rgbd9": (PANDA, "session9/panda"),
    "outputs/rgbd9_aloha": (ALOHA, "session9/aloha"),
    "outputs/rgbd10": (PANDA, "session10/panda"),
    "outputs/rgbd10_aloha": (ALOHA, "session10/aloha"),
}
for out, (tasks, name) in REPORTS.items():
    if not (Path(out) / "plan.json").exists():
        continue
    last = json.loads((Path(out) / "plan.json").read_text())
    write_report(out, BenchmarkPlan(**{**last, "tasks": tasks, "policies": ("kstar", "dp-ee")}))
    dest = Path("docs/results/benchmark_rgbd") / name
    dest.mkdir(parents=True, exist_ok=True)
    for f in ("report.md", "report.json"):
        shutil.copy(Path(out) / f, dest / f)
    if (Path(out) / "plots").exists():
        shutil.copytree(Path(out) / "plots", dest / "plots", dirs_exist_ok=True)
    print(dest)
