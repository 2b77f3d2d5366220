"""The sealed evaluation protocol: seed bands, the test band's refusal, the band every result records."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from kstar.benchmark import BenchmarkPlan, check_plan
from kstar.exceptions import KStarError
from kstar.protocol import BANDS, EVAL_SEED, band_of, check_band


def test_bands_are_ordered_and_each_seed_has_exactly_one():
    assert [first for _, first in BANDS] == [0, 50_000, 100_000, 150_000, 1_000_000]
    assert [band_of(s) for s in (0, 49_999, 50_000, 100_000, 149_999, 150_000, 999_999, 1_000_000)] == [
        "demonstrations", "demonstrations", "validation", "tables-v1", "tables-v1", "development", "development",
        "test",
    ]  # fmt: skip
    assert EVAL_SEED == 150_000 and band_of(EVAL_SEED) == "development"
    with pytest.raises(KStarError, match="negative"):
        band_of(-1)


def test_the_test_band_is_refused_unless_asked_and_asking_elsewhere_is_refused_too():
    assert check_band(150_000, 100) == "development"
    with pytest.raises(KStarError, match="sealed test band"):
        check_band(1_000_000, 100)
    assert check_band(1_000_000, 100, test_band=True) == "test"
    with pytest.raises(KStarError, match="in the development band"):
        check_band(150_000, 100, test_band=True)
    with pytest.raises(KStarError, match="cross from the development band into the test band"):
        check_band(999_950, 100, test_band=True)
    with pytest.raises(KStarError, match="sealed test band"):
        check_plan(BenchmarkPlan(tasks=("lift_ball",), seeds=1, eval_seed=1_000_000))
    check_plan(BenchmarkPlan(tasks=("lift_ball",), seeds=1, eval_seed=1_000_000, test_band=True))


def test_kstar_eval_refuses_the_test_band_in_one_line(tmp_path):
    cmd = [sys.executable, "-m", "kstar.cli", "eval", "--checkpoint", str(tmp_path), "--task", "lift_ball"]
    out = subprocess.run([*cmd, "--seed", "1000000"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines() == [out.stderr.strip()] and "--test-band" in out.stderr
    bench = [sys.executable, "-m", "kstar.cli", "benchmark", "--tasks", "lift_ball", "--out", str(tmp_path / "b")]
    out = subprocess.run([*bench, "--seed", "1000000"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "sealed test band" in out.stderr and not (tmp_path / "b").exists()


def test_the_search_index_reads_development_cells_and_refuses_any_other_band(tmp_path, benchmark_script):
    from kstar.policy import preset

    report = benchmark_script("search_report")
    cell = tmp_path / "target_kp"
    cell.mkdir()
    (cell / "config.json").write_text(json.dumps(preset("cpu", "kstar", aux_target_keypoints=1.0).to_dict()))
    (cell / "run.json").write_text(
        json.dumps({"seed": 0, "step": 1500, "commit": "abc", "selected_by": {"validation": {"success_rate": 0.9}}})
    )
    (cell / "command.txt").write_text("benchmarks/search.sh lane target_kp --set aux_target_keypoints=1.0\n")
    episodes = [{"seed": 150_000 + i, "success": i % 4 != 0} for i in range(8)]
    ev = {"task": "push_box", "policy": "kstar", "seed": 150_000, "band": "development", "per_episode": episodes,
          "arm_contact_episode_rate": 0.0, "ik_failure_rate": 0.0}  # fmt: skip
    (cell / "eval_push_box_seed150000_n8_ikcurrent.json").write_text(json.dumps(ev))
    (row,) = report.cells(tmp_path)
    assert (row["success_rate"], row["episodes"], row["changes"]) == (0.75, 8, {"aux_target_keypoints": 1.0})
    assert "| target_kp | push_box (v1) | kstar | aux_target_keypoints=1.0 | 0 | 75% [41%, 93%] | 1500 (90%) |" in (
        report.write([row], tmp_path)
    )
    # a cell search.sh ran on the v2 tasks says so in its command
    (cell / "command.txt").write_text("KSTAR_TASK_VERSION=2 benchmarks/search.sh lane target_kp\n")
    assert report.cells(tmp_path)[0]["task"] == "push_box (v2)"
    seed1 = cell / "seed1"  # a further training seed of the same recipe (KSTAR_SEARCH_SEEDS=2)
    seed1.mkdir()
    (seed1 / "config.json").write_text((cell / "config.json").read_text())
    (seed1 / "run.json").write_text(json.dumps({"seed": 1, "step": 2000, "commit": "abc"}))
    (seed1 / "eval_push_box_seed150000_n8_ikcurrent.json").write_text(
        json.dumps(dict(ev, per_episode=[dict(e, success=True) for e in episodes]))
    )
    rows = report.cells(tmp_path)
    assert [(r["recipe"], r["training_seed"], r["success_rate"]) for r in rows] == [
        ("target_kp", 0, 0.75), ("target_kp", 1, 1.0)
    ]  # fmt: skip
    assert rows[1]["command"] == rows[0]["command"]  # the recipe's command, with its seeds variable
    report.pack(cell)  # one file per cell, as search.sh archives them: the same rows
    assert not cell.exists() and (tmp_path / "target_kp.json").is_file()
    assert report.cells(tmp_path) == rows
    report.unpack(tmp_path / "target_kp.json", tmp_path)
    (tmp_path / "target_kp.json").unlink()
    (cell / "eval_push_box_seed1000000_n8_ikcurrent.json").write_text(json.dumps(dict(ev, band="test")))
    with pytest.raises(SystemExit, match="on the test band"):
        report.cells(tmp_path)
