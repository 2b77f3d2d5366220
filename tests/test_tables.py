"""Issue 17's committed tables are what ``benchmarks/tables.py`` builds from the committed cells: restored on a
machine without ``outputs/`` (this one), the archived cells give back ``docs/results/tables/README.md`` to the
character, and the marked blocks of ``docs/results/claims.md`` and ``README.md`` as they are committed, so no
figure in them was typed by hand or left behind by a cell that is no longer there."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

from kstar.stats import sign_test

ROOT = Path(__file__).parents[1]
DOCS = ROOT / "docs" / "results" / "tables"


def test_committed_tables_rebuild_from_the_archived_cells(tmp_path, benchmark_script):
    tables = benchmark_script("tables")
    out, docs = tmp_path / "outputs", tmp_path / "docs"
    restored = tables.restore_view(out, DOCS / "cells")
    assert restored, "no archived cells in docs/results/tables/cells/*.tar.xz"
    claims = tmp_path / "claims.md"
    committed_claims = (ROOT / "docs" / "results" / "claims.md").read_text()
    claims.write_text(committed_claims)
    readme = tmp_path / "README.md"
    committed_readme = (ROOT / "README.md").read_text()
    readme.write_text(committed_readme)
    summary = tables.build(out, docs, claims, readme)
    assert len(summary["commits"]) == 1  # one table, one commit
    assert (docs / "README.md").read_text() == (DOCS / "README.md").read_text(), (
        "docs/results/tables/README.md differs from what benchmarks/tables.py builds from the archived cells: "
        "rerun `python benchmarks/tables.py` and commit docs/results/tables"
    )
    assert "<!-- tables:claim1 -->\n| task |" in committed_claims  # the claims quote the tables' blocks
    assert claims.read_text() == committed_claims, (
        "the tables' blocks of docs/results/claims.md differ from what benchmarks/tables.py builds: "
        "rerun `python benchmarks/tables.py` and commit docs/results/claims.md"
    )
    assert "<!-- tables:readme -->\n| task |" in committed_readme
    assert readme.read_text() == committed_readme, (
        "the results block of README.md differs from what benchmarks/tables.py builds: "
        "rerun `python benchmarks/tables.py` and commit README.md"
    )
    for name in summary["cells"]:
        built = json.loads((docs / name / "report.json").read_text())
        committed = json.loads((DOCS / name / "report.json").read_text())
        assert [(c["task"], c["policy"], c["seed"], c["success_rate"]) for c in built["cells"]] == [
            (c["task"], c["policy"], c["seed"], c["success_rate"]) for c in committed["cells"]
        ]
    assert tables.table_cells.status(out)["finished"]["panda100"][0] == summary["cells"]["panda100"]
    assert (docs / "success.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # the tables as a figure


def test_the_figure_averages_overall_only_the_seeds_every_task_has(tmp_path, benchmark_script):
    tables = benchmark_script("tables")
    push, lift, *rest = tables.PANDA
    cells = [{"task": t, "policy": "kstar", "seed": 0, "success_rate": 1.0} for t in rest]
    cells += [
        {"task": push, "policy": "kstar", "seed": 0, "success_rate": 0.5},
        {"task": lift, "policy": "kstar", "seed": 0, "success_rate": 0.0},
        {"task": push, "policy": "kstar", "seed": 1, "success_rate": 0.2},  # seed 1 has no other task
        {"task": push, "policy": "dp-ee", "seed": 0, "success_rate": 0.1},
    ]
    rates = tables.figure_rates({"panda100": cells})["panda100"]
    assert rates[("kstar", push)] == [50.0, 20.0]
    assert rates[("kstar", "overall")] == [100 * (0.5 + len(rest)) / len(tables.PANDA)]
    assert ("dp-ee", "overall") not in rates  # DP-EE has one task: no overall
    figure = benchmark_script("tables_figure")
    path = tmp_path / "f" / "success.png"
    figure.success_figure({"panda100": rates}, path, tables.PANDA, tables.ALOHA, tables.NAMES)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_claims_blocks_refuse_an_unclosed_marker(tmp_path, benchmark_script):
    tables = benchmark_script("tables")
    claims = tmp_path / "claims.md"
    claims.write_text("before\n<!-- tables:claim1 -->\nold\n<!-- /tables:claim1 -->\n<!-- tables:claim3 -->\nafter\n")
    try:
        tables.write_claims(claims, {"claim1": ["| new |"]})
    except SystemExit as e:
        assert "never closes" in str(e) and "claim3" in str(e)
    else:
        raise AssertionError("an unclosed block was accepted")
    assert "old" in claims.read_text()  # nothing written
    claims.write_text(
        "quoted: `<!-- tables:claim4 -->` in prose is no marker\n"
        "a\n<!-- tables:claim1 -->\nold\n<!-- /tables:claim1 -->\nb\n<!-- tables:claim2 -->\n<!-- /tables:claim2 -->\n"
    )
    tables.write_claims(claims, {"claim1": ["| new |"]})
    assert claims.read_text() == (
        "quoted: `<!-- tables:claim4 -->` in prose is no marker\n"
        "a\n<!-- tables:claim1 -->\n| new |\n<!-- /tables:claim1 -->\nb\n"
        "<!-- tables:claim2 -->\n(no cells of the tables yet)\n<!-- /tables:claim2 -->\n"
    )


def test_the_queue_skips_finished_commands_and_collects_first_the_stores_it_needs_first(tmp_path, benchmark_script):
    """On a machine with only the archived cells, ``tables.py pending`` finds every unfinished cell of the plans
    in exactly the queue's commands (and no finished one), ``tables.py pending -`` keeps exactly those commands of the
    queue, and ``stores_by_need`` orders the stores as the queue
    first reaches an unfinished cell of their task, each with the demos that first command needs."""
    tables = benchmark_script("tables")
    out = tmp_path / "outputs"
    tables.table_cells.restore(out, DOCS / "cells")
    queue = subprocess.run(
        ["bash", str(ROOT / "benchmarks" / "tables.sh"), "commands"],
        env={**os.environ, "KSTAR_TABLES_OUT": str(out), "LANE": "1"},
        capture_output=True, text=True, check=True,
    ).stdout.splitlines()  # fmt: skip
    assert queue and all(line.startswith("kstar benchmark ") for line in queue)
    found, first_seen, first_demos, with_cells_left = set(), [], {}, []
    for line in queue:
        left = tables.table_cells.pending(line.split()[2:])
        found.update(left)
        if left:
            with_cells_left.append(line.removeprefix("kstar benchmark "))
        args = line.split()
        task = args[args.index("--tasks") + 1]
        if left and task not in first_seen:
            first_seen.append(task)
            first_demos[task] = int(args[args.index("--demos") + 1])
    finished = tables.table_cells.finished_cells(out)
    unfinished = {str(run) for run in tables.table_cells._cells_needed(out, None) if run not in finished}
    assert found == unfinished
    filtered = subprocess.run(  # what a lane runs: the queue filtered in one process
        [sys.executable, str(ROOT / "benchmarks" / "tables.py"), "pending", "-"],
        input="\n".join(line.removeprefix("kstar benchmark ") for line in queue) + "\n",
        capture_output=True, text=True, check=True,
    ).stdout.splitlines()  # fmt: skip
    assert filtered == with_cells_left
    assert [task for task, _, _ in tables.table_cells.stores_by_need(out)][: len(first_seen)] == first_seen
    stores = tables.table_cells.stores_by_need(out)
    assert len({store for _, store, _ in stores}) == len(stores) == len(tables.PANDA) + len(tables.ALOHA)
    assert {demos for task, _, demos in stores if task in tables.ALOHA} == {50}
    # a store is collected up to what the queue's first command with a cell left on its task needs (20 demos
    # while the 20-demo column comes first), not to the most any plan reads from it
    assert {task: demos for task, _, demos in stores if task in first_demos} == first_demos


def test_a_partly_evaluated_cell_stays_out_of_the_archive_and_the_tables(tmp_path, benchmark_script):
    """A KStar cell whose `current` IK evaluation is there but not its `predicted` one (a lane stopped between the
    two) is not finished: ``archive`` leaves it out, and the tables built from that archive count it in neither
    Table 1 nor the IK-predicted row, while every finished cell is still there."""
    tables = benchmark_script("tables")
    out, cells = tmp_path / "outputs", tmp_path / "cells"
    tables.table_cells.restore(out, DOCS / "cells")
    needed = tables.table_cells._cells_needed(out, None)
    before = tables.table_cells.finished_cells(out)
    run, evals = next((r, e) for r, e in needed.items() if r in before and len(e) == 2)
    evals[1].unlink()  # the `predicted` row's evaluation, which the lanes run after the `current` one
    archived = tables.table_cells.archive(out, cells)
    assert str(run.relative_to(out)) not in archived
    inside = tables.table_cells.read_archive(cells / f"{run.relative_to(out).parts[0]}.tar.xz")
    assert not any(n.startswith(f"{run.relative_to(out)}/") for n in inside)
    assert len(archived) == len(before) - 1
    # the archive's bytes depend only on the cells: archiving the same cells again leaves every file as it was
    packed = {p.name: p.read_bytes() for p in sorted(cells.glob("*.tar.xz"))}
    assert sorted(packed) == ["aloha.tar.xz", "panda100.tar.xz", "panda20.tar.xz"]
    tables.table_cells.write_archive(cells / "aloha.tar.xz", tables.table_cells.read_archive(cells / "aloha.tar.xz"))
    tables.table_cells.archive(out, cells)
    assert {p.name: p.read_bytes() for p in sorted(cells.glob("*.tar.xz"))} == packed
    view, docs = tmp_path / "view", tmp_path / "docs"
    tables.restore_view(view, cells)
    summary = tables.build(view, docs)
    committed = json.loads((DOCS / "panda100" / "report.json").read_text())["cells"]
    built = json.loads((docs / "panda100" / "report.json").read_text())["cells"]
    key = (run.name, run.parent.name, run.parent.parent.name)  # dD_sS, policy, task
    shown = {(f"d{c['demos']}_s{c['seed']}", c["policy"], c["task"]) for c in built}
    assert key not in shown and len(built) == len(committed) - 1
    predicted = json.loads((DOCS / "panda100_ik_predicted" / "report.json").read_text())["cells"]
    assert summary["cells"]["panda100_ik_predicted"] == len(predicted) - 1


def test_pooled_comparisons_sum_the_tasks_and_refuse_mixed_pairs(benchmark_script):
    """The pooled row is one sign test over every discordant episode of the tasks; one task pools to nothing."""
    tables = benchmark_script("tables")
    a = {"task": "push_box", "demos": 100, "a": "kstar", "b": "dp-ee", "pairs": 300, "only_a": 6, "only_b": 1}
    b = {**a, "task": "pick_laptop", "only_a": 5, "only_b": 1}
    c = tables.pooled([{**a, "p_value": 0.12}, {**b, "p_value": 0.22}])
    assert (c["pairs"], c["only_a"], c["only_b"], c["tasks"]) == (600, 11, 2, ["push_box", "pick_laptop"])
    assert abs(c["p_value"] - 2 * sum(math.comb(13, k) for k in range(3)) / 2**13) < 1e-12
    assert c["p_value"] < 0.05 < min(tables.sign_test(6, 1), tables.sign_test(5, 1))  # pooling adds power
    assert tables.pooled([a]) is None
    try:
        tables.pooled([a, {**b, "b": "st-only"}])
    except ValueError as e:
        assert "different pairs" in str(e)
    else:
        raise AssertionError("comparisons of different policies were pooled")


def test_twenty_demos_pair_with_the_same_policy_and_seed_at_one_hundred(benchmark_script):
    """20 against 100 demonstrations: a 20-demo seed pairs with its own 100-demo seed on the shared episodes, never
    with another seed or policy; a seed with no 100-demo cell pairs with nothing."""
    tables = benchmark_script("tables")

    def cell(policy, seed, demos, solved):
        return {"task": "pick_laptop", "policy": policy, "seed": seed, "demos": demos,
                "outcomes": {ep: ep in solved for ep in range(100000, 100010)}}  # fmt: skip

    rows = {
        "panda100": [
            cell("kstar", 0, 100, {100000, 100001, 100002}),
            cell("kstar", 1, 100, set(range(100000, 100010))),
            cell("dp-ee", 0, 100, set()),
        ],  # fmt: skip
        "panda20": [cell("kstar", 0, 20, {100002, 100003}), cell("kstar", 2, 20, set()), cell("dp-ee", 1, 20, set())],
    }
    c = tables.demos_comparison(rows, "pick_laptop", "kstar")
    assert (c["pairs"], c["only_a"], c["only_b"]) == (10, 2, 1)  # seed 0 only: seed 1 has no 20, seed 2 no 100
    assert c["p_value"] == tables.sign_test(2, 1)
    assert tables.demos_comparison(rows, "pick_laptop", "dp-ee") is None  # DP-EE's seeds 0 and 1 do not meet
    assert tables.demos_comparison(rows, "sweep_dustpan", "kstar") is None


def test_two_cells_compare_on_their_shared_episodes_and_bad_cells_are_refused(tmp_path, benchmark_script, capsys):
    """compare_cells pairs two archived evaluations episode by episode (its net count is the difference of their
    successes); a folder with no evaluation, or two evaluations of different episodes, get one line, exit 2."""
    cc = benchmark_script("compare_cells")
    view = tmp_path / "outputs"
    benchmark_script("tables").restore_view(view, DOCS / "cells")  # the archived cells, unpacked as folders
    runs = view / "panda20" / "runs" / "pick_laptop"
    a, b = (cc.summary(cc.eval_file(runs / p / "d20_s0")) for p in ("kstar", "dp-ee"))
    c = cc.compare(a, b)
    assert c["pairs"] == a["episodes"] == b["episodes"] == 100
    assert c["only_a"] - c["only_b"] == round(100 * (a["success_rate"] - b["success_rate"]))
    assert c["p_value"] == sign_test(c["only_a"], c["only_b"]) and cc.compare(a, a)["p_value"] == 1.0
    assert a["failed_with_ik_failures"] <= a["failed"] == 100 - round(100 * a["success_rate"])
    assert cc.main([str(runs / "kstar" / "d20_s0"), str(runs / "dp-ee" / "d20_s0"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["paired"] == c
    (tmp_path / "empty").mkdir()
    ev = json.loads(cc.eval_file(runs / "kstar" / "d20_s0").read_text())
    ev["per_episode"] = [{**e, "seed": e["seed"] + 1000} for e in ev["per_episode"]]
    (tmp_path / "shifted.json").write_text(json.dumps(ev))
    for args, says in (([tmp_path / "empty", runs / "kstar" / "d20_s0"], "has no eval_"),
                       ([runs / "kstar" / "d20_s0", tmp_path / "shifted.json"], "share no episode")):  # fmt: skip
        assert cc.main([str(x) for x in args]) == 2
        err = capsys.readouterr().err
        assert says in err and err.count("\n") == 1 and "Traceback" not in err


def test_the_claims_summary_quotes_the_committed_tables(benchmark_script):
    """The hand-written "In short" table of ``docs/results/claims.md`` carries, for each claim it counts, the
    figures of the committed reports: mean ± std over the seeds, and the pooled paired counts with their sign
    test. A rebuilt table that moves a figure fails here until the summary is mended."""
    tables = benchmark_script("tables")
    claims = (ROOT / "docs" / "results" / "claims.md").read_text()
    start = claims.index("| claim | the paper | ours | verdict |")
    summary = claims[start : claims.index("\n\n", start)]
    reports = {name: json.loads((DOCS / name / "report.json").read_text()) for name in ("panda100", "panda20", "aloha")}
    ablation = json.loads((DOCS / "panda100" / "ablation_paired.json").read_text())

    def rate(name: str, policy: str, task: str = "overall") -> str:
        (column,) = reports[name]["tables"].values()
        mean, std = column[f"{policy}/{task}"]
        return f"{100 * mean:.1f} ± {100 * std:.1f}"

    def pooled(found: list[dict], a: str, b: str, task: str | None = None, sign: bool = True) -> str:
        found = [c for c in found if (c["a"], c["b"]) == (a, b) and task in (None, c["task"])]
        c = tables.pooled(found) if task is None else found[0]
        return f"{c['only_a']} to {c['only_b']}" + (f", p = {c['p_value']:.2g}" if sign else "")

    p100, p20, aloha = (reports[n]["paired"] for n in ("panda100", "panda20", "aloha"))
    hand, cube, insertion = "handover_item_easy", "aloha_transfer_cube", "aloha_insertion"
    expected = [
        f"{rate('panda100', 'kstar')} vs {rate('panda100', 'dp-ee')} ({pooled(p100, 'kstar', 'dp-ee')})",
        f"{rate('panda100', 'dp-j')} ({pooled(p100, 'kstar', 'dp-j')})",
        f"{rate('panda20', 'kstar')} vs {rate('panda20', 'dp-ee')} ({pooled(p20, 'kstar', 'dp-ee')})",
        f"{rate('panda20', 'dp-j')} ({pooled(p20, 'kstar', 'dp-j')})",
        f"{rate('panda100', 'kstar', hand)}, {rate('panda100', 'st-only', hand)}, {rate('panda100', 'dp-ee', hand)}",
        f"(graph {pooled(ablation, 'st-only', 'dp-ee', hand, False)}, "
        f"regularizer {pooled(p100, 'kstar', 'st-only', hand, False)})",
        f"the graph {pooled(ablation, 'st-only', 'dp-ee', sign=False)}, "
        f"the regularizer {pooled(p100, 'kstar', 'st-only', sign=False)}",
        f"transfer cube {rate('aloha', 'kstar', cube)} vs DP-EE {rate('aloha', 'dp-ee', cube)} "
        f"({pooled(aloha, 'kstar', 'dp-ee', cube)})",
        f"insertion {rate('aloha', 'kstar', insertion)} vs {rate('aloha', 'dp-ee', insertion)}",
    ]
    for figure in expected:
        assert figure in summary, f"claims.md's 'In short' table no longer quotes the tables: {figure!r} is missing"
