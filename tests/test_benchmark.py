"""`kstar benchmark`: the cells it trains and evaluates, resumes, leaves to another process, and reports."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from kstar.data.store import EpisodeStore
from tiny import TINY


@pytest.mark.slow
def test_benchmark_waits_while_another_process_collects_its_store(tmp_path, other_process, monkeypatch):
    import threading

    import kstar.benchmark as bench

    monkeypatch.setattr(bench, "COLLECT_POLL_S", 0.2)
    plan = bench.BenchmarkPlan(
        tasks=("lift_ball",), demos=(1,), policies=("kstar",), seeds=1, steps=2, validate=0, episodes=1,
        workers=1, overrides=TINY,
    )  # fmt: skip
    out = tmp_path / "bench"
    (out / "data").mkdir(parents=True)
    (out / "data" / ".lift_ball_lowdim.lock").write_text(json.dumps(other_process[1]))
    logs: list[str] = []
    worker = threading.Thread(target=lambda: bench.run_benchmark(plan, out, progress=False, log=logs.append))
    worker.start()
    worker.join(timeout=3)
    assert worker.is_alive() and not (out / "data" / "lift_ball_lowdim").exists()  # it waits, touching nothing
    assert any(f"waiting, process {other_process[0].pid}" in m for m in logs), logs
    other_process[0].kill()
    other_process[0].wait()
    worker.join(timeout=600)
    assert not worker.is_alive() and len(EpisodeStore.open(out / "data" / "lift_ball_lowdim")) == 1


@pytest.mark.slow
def test_benchmark_runs_resumes_and_reports(tmp_path, other_process, benchmark_script):
    from kstar.benchmark import BenchmarkPlan, run_benchmark

    tiny = {k: v for k, v in TINY.items() if k != "checkpoint_every"}
    plan = BenchmarkPlan(
        tasks=("lift_ball",), demos=(2,), policies=("kstar", "dp-ee"), seeds=1, steps=300, checkpoint_every=150,
        validate=1, episodes=1, workers=1, overrides=tiny,
    )  # fmt: skip
    out = tmp_path / "bench"
    held = out / "runs" / "lift_ball" / "dp-ee" / ".d2_s0.lock"  # the same command running in another shell
    held.parent.mkdir(parents=True)
    held.write_text(json.dumps(other_process[1]))
    logs: list[str] = []
    summary = run_benchmark(plan, out, progress=False, log=logs.append)
    assert [c["policy"] for c in summary["cells"]] == ["kstar"]  # the held cell was left to its holder
    assert any(f"dp-ee 2 demos seed 0: skipped, process {other_process[0].pid}" in m for m in logs), logs
    other_process[0].kill()
    other_process[0].wait()
    summary = run_benchmark(plan, out, progress=False, log=lambda m: None)  # its holder died: taken over
    assert len(summary["cells"]) == 2 and {c["policy"] for c in summary["cells"]} == {"kstar", "dp-ee"}
    assert not held.exists()
    assert all(c["seed"] == 0 and c["eval_seed"] == 150000 and c["demos"] == 2 for c in summary["cells"])
    assert all(c["band"] == "development" for c in summary["cells"])
    report = (out / "report.md").read_text()
    assert "| kstar |" in report and "[98.7]" not in report  # the paper's figures are for 20/100 demos
    assert "IK failures / decision" in report and (out / "plots" / "training_curves.png").stat().st_size > 1000
    assert "### lift_ball\n\n| policy | demos | touched_by_both | lifted |" in report  # the phase table
    assert set(summary["cells"][0]["phase_rates"]) == {"touched_by_both", "lifted"}
    weights = out / "runs" / "lift_ball" / "kstar" / "d2_s0" / "model.safetensors"
    before = weights.stat().st_mtime_ns
    again = run_benchmark(plan, out, progress=False, log=lambda m: None)  # everything done: nothing re-run
    assert weights.stat().st_mtime_ns == before and len(again["cells"]) == 2
    # benchmarks/tables_cells.py: the finished cells' small files outlive a machine whose outputs are gone
    table_cells = benchmark_script("tables_cells")
    kept = tmp_path / "kept"
    assert table_cells.status(tmp_path, {"bench": plan}) == {
        "finished": {"bench": [2, 2]}, "in_progress": [], "left": {"to_train": 0, "to_evaluate": 0}
    }  # fmt: skip
    assert len(table_cells.archive(tmp_path, kept, {"bench": plan})) == 2
    assert not list(kept.rglob("*.safetensors"))
    shutil.rmtree(out / "runs")
    assert table_cells.status(tmp_path, {"bench": plan})["finished"] == {"bench": [0, 2]}
    assert table_cells.status(tmp_path, {"bench": plan})["left"] == {"to_train": 2, "to_evaluate": 0}
    assert len(table_cells.restore(tmp_path, kept, {"bench": plan})) == 2
    assert table_cells.status(tmp_path, {"bench": plan})["finished"] == {"bench": [2, 2]}
    evals = list((out / "runs" / "lift_ball" / "dp-ee" / "d2_s0").glob("eval_*.json"))
    kept_eval = [(f, f.read_bytes()) for f in evals]
    for f in evals:
        f.unlink()  # a cell whose evaluation has not run yet is reported in progress, with its step and rate
    [busy] = table_cells.status(tmp_path, {"bench": plan})["in_progress"]
    assert table_cells.status(tmp_path, {"bench": plan})["left"] == {"to_train": 0, "to_evaluate": 1}
    assert busy["cell"] == "bench/runs/lift_ball/dp-ee/d2_s0" and busy["step"] == busy["steps"] == 300
    assert busy["steps_per_minute"] > 0
    for f, data in kept_eval:
        f.write_bytes(data)
    again = run_benchmark(plan, out, progress=False, log=lambda m: None)  # restored cells count as done
    assert not weights.exists() and [c["success_rate"] for c in again["cells"]] == [
        c["success_rate"] for c in summary["cells"]
    ]
    proc = subprocess.run(
        [sys.executable, "-m", "kstar.cli", "benchmark", "--tasks", "lift_ball", "--policies", "kstar,dp-x",
         "--out", str(tmp_path / "b2")],
        capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 2 and "unknown policy 'dp-x'" in proc.stderr
