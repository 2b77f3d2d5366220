"""`kstar quickstart` itself: demos -> train -> evaluate -> report at tiny sizes, then a rerun that reuses
everything (the README's first command, on its own defaults except the sizes)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow


def _quickstart(out, *extra: str) -> str:
    cmd = [sys.executable, "-m", "kstar.cli", "quickstart", "--out", str(out), "--demos", "2", "--steps", "20"]
    proc = subprocess.run([*cmd, "--episodes", "1", "--validate", "1", *extra], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


def test_quickstart_writes_its_report_and_reuses_its_outputs(tmp_path):
    out = tmp_path / "qs"
    report = json.loads(_quickstart(out, "--json", "--quiet").strip().splitlines()[-1])
    assert (report["task"], report["demos"], report["train_steps"], report["eval_episodes"]) == ("lift_ball", 2, 20, 1)
    assert report["selected_step"] == 20 and report["validation"]["episodes"] == 1
    assert 1 <= report["decisions_per_episode"] <= 25
    assert report["ms_per_decision"] > 0 and report["minutes"]["total"] >= report["minutes"]["train"] > 0
    on_disk = json.loads((out / "report.json").read_text())
    assert on_disk == {k: v for k, v in report.items() if k != "report"}
    md = (out / "report.md").read_text()
    assert f"| success rate | {report['success_rate']:.0%} |" in md and "Phases reached: touched_by_both" in md
    assert Path(report["video"]).parent == out / "videos" and Path(report["video"]).stat().st_size > 10_000
    results = json.loads(Path(report["results_file"]).read_text())
    assert [e["seed"] for e in results["per_episode"]] == [150000] and results["band"] == "development"
    assert report["success_rate"] == np.mean([e["success"] for e in results["per_episode"]])
    assert report["decisions_per_episode"] == np.mean([e["decisions"] for e in results["per_episode"]])
    # a rerun finds the store, the trained run and its evaluation, and writes the same report
    log = _quickstart(out)
    assert "already holds 2 demonstrations" in log and "is already trained (20 steps)" in log
    assert "is already evaluated on 1 unseen seeds" in log
    again = json.loads((out / "report.json").read_text())
    assert again["success_rate"] == report["success_rate"] and again["selected_step"] == 20
    assert f"success rate {report['success_rate']:.0%} over 1 episodes" in log
