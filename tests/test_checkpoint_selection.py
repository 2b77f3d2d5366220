"""``benchmarks/checkpoint_selection.py``: the chosen and the last checkpoint of a cell are found, the cell is
merged from two roots, the two checkpoints are compared on the same episodes, the last checkpoints still to
evaluate are listed, and a missing root is refused."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


def _eval(path: Path, solved: set[int], n: int = 20) -> None:
    path.mkdir(parents=True, exist_ok=True)
    episodes = [{"seed": 100000 + e, "success": e in solved} for e in range(n)]
    (path / "eval_lift_ball_seed100000_n100_ikcurrent.json").write_text(json.dumps({"per_episode": episodes}))


def _cell(root: Path, chosen: int, validation: list[tuple[int, float, float]]) -> Path:
    run = root / "panda100" / "runs" / "lift_ball" / "kstar" / "d100_s1"
    run.mkdir(parents=True)
    (run / "run.json").write_text(json.dumps({"step": chosen}))
    records = [{"step": s, "success_rate": r, "decisions_per_episode": d} for s, r, d in validation]
    (run / "validation.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    return run


def test_an_earlier_choice_is_compared_with_the_last_checkpoint_on_the_same_episodes(tmp_path, benchmark_script):
    cs = benchmark_script("checkpoint_selection")
    run = _cell(tmp_path / "cells", 500, [(500, 0.1, 23.2), (1000, 0.1, 23.3), (2000, 0.1, 23.3)])
    _eval(run, {0})  # the chosen checkpoint solves episode 0 only
    extra = tmp_path / "extra" / "panda100" / "runs" / "lift_ball" / "kstar" / "d100_s1" / "checkpoints"
    _eval(extra / "step_0002000", {1, 2, 3, 4})  # the last one, evaluated since, in another root
    (row,) = [cs.summarise(name, cell) for name, cell in cs.cells([tmp_path / "cells", tmp_path / "extra"]).items()]
    assert row["cell"] == "lift_ball/kstar/d100_s1" and (row["chosen"], row["last"]) == (500, 2000)
    assert row["evaluated"][500]["success"] == 0.05 and row["evaluated"][2000]["success"] == 0.2
    assert row["last_vs_chosen"] == {"only_last": 4, "only_chosen": 1, "p_value": pytest.approx(0.375)}
    table = cs.markdown([row])
    assert table.startswith("1 of 1 cells chose a checkpoint before the last.")
    row_line = "| lift_ball/kstar/d100_s1 | 10 (23.2) / 10 (23.3) / 10 (23.3) | 500 | 5 [1, 24] | 20 [8, 42] | 4 / 1"
    assert row_line in table


def test_a_cell_that_chose_its_last_checkpoint_has_no_comparison_and_a_missing_root_is_refused(
    tmp_path, benchmark_script, capsys
):
    cs = benchmark_script("checkpoint_selection")
    run = _cell(tmp_path, 2000, [(500, 0.0, 25.0), (2000, 0.5, 16.0)])
    _eval(run, {0, 1})
    (row,) = [cs.summarise(name, cell) for name, cell in cs.cells([tmp_path]).items()]
    assert row["chosen"] == row["last"] == 2000 and "last_vs_chosen" not in row
    assert cs.markdown([row]).startswith("0 of 1 cells")
    with pytest.raises(SystemExit):
        cs.main([str(tmp_path / "nowhere")])
    assert "no such folder" in capsys.readouterr().err


def test_pending_lists_only_last_checkpoints_with_weights_and_no_evaluation(tmp_path, benchmark_script, capsys):
    cs = benchmark_script("checkpoint_selection")
    run = _cell(tmp_path, 1500, [(500, 0.0, 25.0), (1500, 1.0, 9.0), (2000, 0.9, 8.8)])
    _eval(run, {0, 1})
    assert cs.pending(cs.cells([tmp_path])) == []  # no weights on disk: nothing can be evaluated
    last = run / "checkpoints" / "step_0002000"
    last.mkdir(parents=True)
    (last / "model.safetensors").write_bytes(b"")
    (command,) = cs.pending(cs.cells([tmp_path]))
    assert command == f"kstar eval --checkpoint {last} --task lift_ball --episodes 100 --seed 100000 --ik-seed current"
    _eval(last, {0, 1, 2})  # evaluated since: no longer pending
    cs.main([str(tmp_path), "--pending"])
    assert "nothing to evaluate" in capsys.readouterr().out
