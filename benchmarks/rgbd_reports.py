"""Rebuild the image reports of the ``rgbd_keypoints`` and ``rgbd_keypoint_readout`` experiments over every cell
done; copy them to docs/results/benchmark_rgbd/, and write ``summary.md`` / ``summary.json`` there: every image
cell of every recipe, task by task.

Run from the repository root: python benchmarks/rgbd_reports.py

Each benchmark directory's settings come from its own ``plan.json`` (the last cell of
``experiments/rgbd_keypoints.toml`` or ``experiments/rgbd_keypoint_readout.toml`` run there), widened to every
task and policy of the report; ``write_report`` skips the cells not done. The summary reads only the committed
``report.json`` files, so it can be rebuilt from a clone without ``outputs/``.
"""

import json
import shutil
from pathlib import Path

from kstar.benchmark import PAPER_TABLE1, PUBLISHED_ALOHA, BenchmarkPlan, write_report
from kstar.stats import wilson_interval

PANDA = ("lift_ball", "push_box", "handover_item_easy", "pick_laptop", "sweep_dustpan")
ALOHA = ("aloha_transfer_cube", "aloha_insertion")
DOCS = Path("docs/results/benchmark_rgbd")
REPORTS = {  # benchmark directory -> (tasks, destination under docs/results/benchmark_rgbd)
    "outputs/rgbd9": (PANDA, "session9/panda"),
    "outputs/rgbd9_aloha": (ALOHA, "session9/aloha"),
    "outputs/rgbd10": (PANDA, "session10/panda"),
    "outputs/rgbd10_aloha": (ALOHA, "session10/aloha"),
    "outputs/rgbd10_long": (PANDA, "session10/panda_long"),
}
# Every committed image report, oldest recipe first, with what distinguishes its recipe (README.md's sections).
RECIPES = {
    ".": "S5-7: `cpu` preset (patch tokens), 2000 steps",
    "aloha": "S5-7: `cpu` preset (patch tokens), 2000 steps",
    "session8/rgbd_kp_push": "S8: 32 keypoints over the token map, 2000 steps",
    "session9/panda": "S9: 32 pixel keypoints + object-state head, 1000 steps, lr 2e-4",
    "session9/aloha": "S9: 32 pixel keypoints + object-state head, 2000 steps, lr 5e-4",
    "session10/panda": "S10: S9 + supervised keypoints, 1000 steps, lr 2e-4",
    "session10/panda_long": "S10: S9 + supervised keypoints, 2000 steps, lr 5e-4",
    "session10/aloha": "S10: S9 + supervised keypoints, 2000 steps, lr 5e-4",
}


def rebuild() -> None:
    for out, (tasks, name) in REPORTS.items():
        if not (Path(out) / "plan.json").exists():
            continue
        last = json.loads((Path(out) / "plan.json").read_text())
        write_report(out, BenchmarkPlan(**{**last, "tasks": tasks, "policies": ("kstar", "dp-ee")}))
        dest = DOCS / name
        dest.mkdir(parents=True, exist_ok=True)
        for f in ("report.md", "report.json"):
            shutil.copy(Path(out) / f, dest / f)
        if (Path(out) / "plots").exists():
            shutil.copytree(Path(out) / "plots", dest / "plots", dirs_exist_ok=True)
        print(dest)


def _reference(task: str, policy: str) -> str:
    if task in PUBLISHED_ALOHA:
        return f"ACT {PUBLISHED_ALOHA[task]:.0f}" if policy == "kstar" else ""
    return f"{PAPER_TABLE1[100].get(policy, {}).get(task, float('nan')):.1f}"


def summary() -> dict:
    """Every image cell in the committed reports, grouped by task and policy, oldest recipe first."""
    cells, seen = [], set()
    for name, recipe in RECIPES.items():
        path = DOCS / name / "report.json"
        if not path.exists():
            continue
        report = json.loads(path.read_text())
        for c in report["cells"]:
            key = (c["task"], c["policy"], c["demos"], c["seed"], c.get("config_hash"), c.get("train_commit"))
            if "success_rate" not in c or key in seen:  # a cell copied into a later report is listed once
                continue
            seen.add(key)
            cells.append(
                {
                    "task": c["task"],
                    "policy": c["policy"],
                    "demos": c["demos"],
                    "seed": c["seed"],
                    "recipe": recipe,
                    "report": f"{name}/report.md",
                    "success_rate": c["success_rate"],
                    "ci95": c.get("ci95") or wilson_interval(round(c["success_rate"] * c["episodes"]), c["episodes"]),
                    "selected_step": c.get("selected_step"),
                    "validation": (c.get("validation") or {}).get("success_rate"),
                    "episodes": c["episodes"],
                    "train_commit": c.get("train_commit"),
                    "eval_commit": c.get("eval_commit"),
                    "config_hash": c.get("config_hash"),
                    "arm_contact_rate": c.get("arm_contact_rate"),
                    "decisions_per_episode": c.get("decisions_per_episode"),
                    "ik_seed": report["plan"].get("ik_seed", "predicted"),
                    "denoising_steps": c.get("denoising_steps"),
                }
            )
    lines = [
        "# Every image cell, task by task",
        "",
        "Written by `python benchmarks/rgbd_reports.py` from the committed `report.json` files of this folder. "
        "Config `cpu` (three 96 px RGB-D cameras, a ViT from scratch); one training seed per cell; 100 "
        "evaluation episodes from seed 100000 (no demonstration used them), 10 DDIM steps per decision; checkpoint "
        "chosen by 10 validation episodes from seed 50000. Panda tasks use 100 demonstrations, ALOHA 50. "
        "Success in % with its 95% Wilson interval. The recipes differ from row to row: the *recipe* column "
        "names the section of `README.md` that describes each, and every cell its commit and config hash. "
        "Nothing here is chosen by its evaluation result: every cell that was run is listed.",
        "",
        "| task | policy | recipe | success % [95% CI] | validation % (step) | decisions / episode "
        "| arm-arm contact / decision % | IK seed | paper (ACT for ALOHA) | trained at | config | report |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for task in PANDA + ALOHA:
        for policy in ("kstar", "dp-ee"):
            group = [c for c in cells if c["task"] == task and c["policy"] == policy]
            if not group:
                lines.append(
                    f"| {task} | {policy} | (not run) | - | - | - | - | - | {_reference(task, policy)} | - | - | - |"
                )
            for c in group:
                lo, hi = c["ci95"]
                val = "-" if c["validation"] is None else f"{100 * c['validation']:.0f} ({c['selected_step']})"
                contact = "-" if c["arm_contact_rate"] is None else f"{100 * c['arm_contact_rate']:.1f}"
                dec = "-" if c["decisions_per_episode"] is None else f"{c['decisions_per_episode']:.1f}"
                lines.append(
                    f"| {task} | {policy} | {c['recipe']} | **{100 * c['success_rate']:.0f}** "
                    f"[{100 * lo:.0f}, {100 * hi:.0f}] | {val} | {dec} | {contact} | {c['ik_seed']} "
                    f"| {_reference(task, policy)} "
                    f"| `{(c['train_commit'] or '-')[:7]}` | `{c['config_hash']}` | [{c['report']}]({c['report']}) |"
                )
    (DOCS / "summary.md").write_text("\n".join(lines) + "\n")
    (DOCS / "summary.json").write_text(json.dumps({"cells": cells}, indent=1) + "\n")
    print(DOCS / "summary.md")
    return {"cells": cells}


if __name__ == "__main__":
    rebuild()
    summary()
