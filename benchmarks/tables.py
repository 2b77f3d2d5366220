"""Issue 17's tables, from whatever cells ``benchmarks/tables.sh`` has finished (``docs/results/tables/``).

A cell counts once all its evaluations are done: the build archives those cells to
``docs/results/tables/cells/DIR.tar.xz`` and builds from that archive, so the committed tables always rebuild from the
committed cells (``tests/test_tables.py``).

For each of the three benchmark directories it rebuilds ``kstar benchmark``'s report for the *whole*
plan of the issue (the lanes' own reports describe whichever queue command ran last), copies it to
``docs/results/tables/NAME/``, and writes ``docs/results/tables/README.md``: Table 1 (100 and 20 demos),
Table 3 (the ablation on all five tasks) and ALOHA, mean +/- std over the training seeds done, the
paper's figures beside, the paired comparisons (KStar against each; for the ablation also ST-only against
DP-EE, what the graph adds), and the commit every cell came from. It refuses to
put cells of two commits in one table. It also rewrites the marked blocks of ``docs/results/claims.md``
(``<!-- tables:NAME -->`` ... ``<!-- /tables:NAME -->``, :data:`CLAIM_BLOCKS`) and the results table of the
project's README from the same cells, so the claims and the README quote the tables' figures without typing them.

Which cells the tables need, which are finished, their archive in ``docs/results/tables/cells/*.tar.xz`` (a machine's
``outputs/`` does not always outlive a session) and the lanes' bookkeeping are ``benchmarks/tables_cells.py``;
this file is their command line.

    python benchmarks/tables.py [build|archive|restore|status|collect] [--out outputs/tables] [--docs DOCS]
    python benchmarks/tables.py pending KSTAR_BENCHMARK_ARGS...
    python benchmarks/tables.py pending - <QUEUE_ARGS   (one command a line: prints those with a cell left)
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import shutil
import sys
import tempfile
from pathlib import Path

from kstar.benchmark import (
    PAPER_ABLATION,
    PAPER_TABLE1,
    PUBLISHED_ALOHA,
    paired_comparison,
    write_report,
)
from kstar.stats import sign_test


def _sibling(name: str):
    """``benchmarks/NAME.py``, beside this file (loaded by path: ``benchmarks/`` is no package)."""
    spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name(f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


table_cells = _sibling("tables_cells")
PANDA, ALOHA, PLANS, DIRS = table_cells.PANDA, table_cells.ALOHA, table_cells.PLANS, table_cells.DIRS

NAMES = {"kstar": "KStar", "dp-ee": "DP-EE", "st-only": "ST-only", "dp-j": "DP-J"}


def _mean_std(vals: list[float]) -> tuple[float, float]:
    """Mean and population std over the training seeds."""
    mean = sum(vals) / len(vals)
    return mean, (sum((v - mean) ** 2 for v in vals) / len(vals)) ** 0.5


def _cell(rows: list[dict], task: str, policy: str) -> str:
    vals = [r["success_rate"] for r in rows if (r["task"], r["policy"]) == (task, policy)]
    if not vals:
        return "-"
    mean, std = _mean_std(vals)
    if len(vals) == 1:
        return f"{100 * mean:.0f} (1 seed)"
    return f"{100 * mean:.1f} ± {100 * std:.1f} ({len(vals)} seeds)"


def _overall(rows: list[dict], tasks, policy: str) -> tuple[list[float], int]:
    """The policy's success averaged over ``tasks``, one value per training seed that every task has (a seed
    still missing on some task is left out), and how many seeds any task has."""
    by_seed: dict[int, dict[str, float]] = {}
    for r in rows:
        if r["policy"] == policy and r["task"] in tasks:
            by_seed.setdefault(r["seed"], {})[r["task"]] = r["success_rate"]
    full = [sum(v.values()) / len(tasks) for _, v in sorted(by_seed.items()) if len(v) == len(tasks)]
    return full, len(by_seed)


def figure_rates(rows: dict[str, list[dict]]) -> dict[str, dict[tuple[str, str], list[float]]]:
    """Success in % per training seed for ``benchmarks/tables_figure.py``: ``[table][(policy, task)]``, and
    ``[table][(policy, "overall")]`` (:func:`_overall`: the seeds every task has; the figure draws the Panda
    tables' only)."""
    rates: dict[str, dict[tuple[str, str], list[float]]] = {}
    for name, cells in rows.items():
        found = rates.setdefault(name, {})
        for c in cells:
            found.setdefault((c["policy"], c["task"]), []).append(100 * c["success_rate"])
        for policy in {c["policy"] for c in cells}:
            if full := _overall(cells, PLANS[name].tasks, policy)[0]:
                found[(policy, "overall")] = [100 * v for v in full]
    return rates


def _overall_cell(rows: list[dict], tasks, policy: str) -> str:
    full, any_seed = _overall(rows, tasks, policy)
    if not full:
        return "-"
    mean, std = _mean_std(full)
    rate = f"{100 * mean:.1f}" if len(full) == 1 else f"{100 * mean:.1f} ± {100 * std:.1f}"
    return rate + f" ({len(full)} seed{'s' * (len(full) > 1)}{' of every task' if any_seed > len(full) else ''})"


def _table(rows: list[dict], tasks, policies, paper, overall: bool = False) -> list[str]:
    """Success per policy and task; ``overall``: a last column averaged over the tasks (:func:`_overall`)."""
    heads = [*tasks, "overall"] if overall else list(tasks)
    lines = ["| policy | " + " | ".join(heads) + " |", "|---" * (len(heads) + 1) + "|"]
    for p in policies:
        cells = []
        for t in tasks:
            ref = paper(p, t)
            cells.append(_cell(rows, t, p) + (f" [{ref:.1f}]" if ref is not None else ""))
        if overall:
            ref = paper(p, "overall")  # the paper's own overall, over the same five tasks
            cells.append(_overall_cell(rows, tasks, p) + (f" [{ref:.1f}]" if ref is not None else ""))
        lines.append(f"| {NAMES[p]} | " + " | ".join(cells) + " |")
    return lines


def pooled(found: list[dict]) -> dict | None:
    """Paired comparisons of two or more tasks (:func:`kstar.benchmark.paired_comparison`, the same two
    policies) pooled into one sign test over every discordant episode of every task and seed. Exact under the
    null that on each task either policy is as likely to be the one that solves a discordant episode (each is
    then a fair coin whatever its task); it weighs a task by how many of its episodes split, not equally."""
    if len(found) < 2:
        return None
    if len({(c["a"], c["b"]) for c in found}) != 1:
        raise ValueError("pooled: the comparisons are of different pairs of policies")
    only_a, only_b = sum(c["only_a"] for c in found), sum(c["only_b"] for c in found)
    pairs = sum(c["pairs"] for c in found)
    return {
        "task": f"pooled ({len(found)} tasks)", "demos": found[0]["demos"], "a": found[0]["a"], "b": found[0]["b"],
        "pairs": pairs, "only_a": only_a, "only_b": only_b, "difference": (only_a - only_b) / pairs,
        "p_value": sign_test(only_a, only_b), "tasks": [c["task"] for c in found],
    }  # fmt: skip


def _with_pooled(found: list[dict]) -> list[dict]:
    """``found`` (one plan's comparisons), then per opponent the pooled comparison of its tasks (:func:`pooled`)."""
    rows = list(found)
    for b in dict.fromkeys(c["b"] for c in found):
        if (c := pooled([c for c in found if c["b"] == b])) is not None:
            rows.append(c)
    return rows


def _pairs(title: str, a: str, b: str, found: list[dict]) -> list[str]:
    """A section of paired comparisons (:func:`kstar.benchmark.paired_comparison`), one row per task and the
    tasks pooled (:func:`pooled`)."""
    if not found:
        return []
    found = _with_pooled(found)
    lines = [f"## {title} (the same episodes)", "", f"| task | pairs | only {a} | only {b} | p (sign test) |",
             "|---|---|---|---|---|"]  # fmt: skip
    lines += [f"| {c['task']} | {c['pairs']} | {c['only_a']} | {c['only_b']} | {c['p_value']:.2g} |" for c in found]
    return lines + [""]


def _rate(vals: list[float], ci: list[float] | None = None) -> str:
    """Success of one policy on one task: with one seed the rate and its Wilson interval, else mean ± std."""
    if not vals:
        return "-"
    mean, std = _mean_std(vals)
    if len(vals) == 1:
        return f"{100 * mean:.0f}" + (f" [{100 * ci[0]:.0f}, {100 * ci[1]:.0f}]" if ci else "")
    return f"{100 * mean:.1f} ± {100 * std:.1f}"


def _pct(vals: list[float]) -> str:
    """A small rate (contacts, IK failures) in %, one decimal, mean ± std over the seeds."""
    mean, std = _mean_std(vals)
    return f"{100 * mean:.1f}%" if len(vals) == 1 else f"{100 * mean:.1f} ± {100 * std:.1f}%"


def _policy_rate(rows: list[dict], task: str, policy: str) -> str:
    found = [r for r in rows if (r["task"], r["policy"]) == (task, policy)]
    return _rate([r["success_rate"] for r in found], found[0]["ci95"] if len(found) == 1 else None)


def _pair(rows: list[dict], task: str, demos: int, a: str, b: str) -> str:
    return _pair_text(paired_comparison(rows, task, demos, a, b))


def _pair_text(c: dict | None) -> str:
    return "-" if c is None else f"{c['only_a']} / {c['only_b']}, p = {c['p_value']:.2g}"


def _pooled_pair(rows: list[dict], tasks, demos: int, a: str, b: str) -> str:
    """:func:`_pair` of ``tasks`` pooled (:func:`pooled`)."""
    found = [c for t in tasks if (c := paired_comparison(rows, t, demos, a, b)) is not None]
    return _pair_text(pooled(found))


def _seeds(rows: list[dict], task: str, policies) -> str:
    seeds = [sorted({r["seed"] for r in rows if (r["task"], r["policy"]) == (task, p)}) for p in policies]
    return "/".join(str(len(s)) for s in seeds)


def _plan(name: str) -> tuple[int, tuple[str, ...]]:
    """The demonstrations and tasks of the table ``name`` (its plan in :data:`PLANS`)."""
    return PLANS[name].demos[0], PLANS[name].tasks


def _paper(demos: int, task: str) -> str:
    """The published figures beside a row: ACT's for an ALOHA task, else the paper's KStar / DP-EE."""
    if task in PUBLISHED_ALOHA:
        return f"ACT {PUBLISHED_ALOHA[task]:.0f}"
    ref = PAPER_TABLE1[demos]
    return f"{ref['kstar'][task]:.1f} / {ref['dp-ee'][task]:.1f}"


#: the marked blocks :func:`claim_blocks` writes: claim1-4 in docs/results/claims.md, readme in README.md
CLAIM_BLOCKS = ("claim1", "claim2", "claim3", "claim4", "readme")


def _overall_row(cells: list[dict], predicted: list[dict], demos: int) -> str:
    """The README's row of the five Panda tasks averaged, per policy over the seeds every task has."""
    done = {p: _overall(cells, PANDA, p) for p in ("kstar", "st-only", "dp-ee", "dp-j")}
    done["predicted"] = _overall(predicted, PANDA, "kstar")
    counts = sorted({len(full) for full, _ in done.values() if full})
    seeds = "-" if not counts else f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
    rates = []
    for p in ("kstar", "predicted", "st-only", "dp-ee", "dp-j"):
        mean, std = _mean_std(done[p][0]) if done[p][0] else (None, None)
        rates.append(
            "-" if mean is None else f"{100 * mean:.1f}" + (f" ± {100 * std:.1f}" if len(done[p][0]) > 1 else "")
        )
    ref = PAPER_TABLE1[demos]
    paper = f"{ref['kstar']['overall']:.1f} / {ref['dp-ee']['overall']:.1f}"
    return f"| **overall** (the five Panda tasks) | {demos} | {seeds} | " + " | ".join(rates) + f" | {paper} |"


def readme_block(rows: dict[str, list[dict]]) -> list[str]:
    """The README's results table: every policy of every task the tables have, one row per task and
    column of demonstrations, the rate (one seed) or mean ± std (more), the paper's figures beside."""
    predicted = rows.get("panda100_ik_predicted", [])
    lines = ["| task | demos | training seeds | KStar | KStar, IK seeded by its predicted joints | ST-only | DP-EE "
             "| DP-J | paper KStar / DP-EE |",
             "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    commits = set()
    for key in ("panda100", "panda20", "aloha"):
        (demos, tasks), found = _plan(key), rows.get(key, [])
        for task in tasks:
            cells = [r for r in found if r["task"] == task]
            if not cells:
                continue
            commits |= {r["train_commit"] for r in cells}
            counts = sorted({len({r["seed"] for r in cells if r["policy"] == p}) for p in {r["policy"] for r in cells}})
            seeds = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"  # the policies differ
            mine = [r for r in predicted if r["task"] == task] if key == "panda100" else []
            rates = [_policy_rate(cells, task, "kstar"), _policy_rate(mine, task, "kstar") if mine else "-"]
            rates += [_policy_rate(cells, task, p) for p in ("st-only", "dp-ee", "dp-j")]
            lines.append(f"| {task} | {demos} | {seeds} | " + " | ".join(rates) + f" | {_paper(demos, task)} |")
        if tasks == PANDA and found:
            lines.append(_overall_row(found, predicted if key == "panda100" else [], demos))
    if len(lines) == 2:
        return []
    return lines + [
        "",
        f"Images (`--config cpu`), commit {', '.join(sorted(commits))}, 100 evaluation episodes per cell from "
        "seed 100000, the IK seeded by the current joints unless said; one seed: the rate [95% Wilson "
        "interval], more: mean ± std over the seeds (population std); overall: the mean of the five Panda tasks "
        "over the seeds every task has; `-`: not run yet. "
        "Built by `benchmarks/tables.py`.",
    ]


def demos_comparison(rows: dict[str, list[dict]], task: str, policy: str) -> dict | None:
    """``policy`` trained on 100 demonstrations against the same policy trained on 20 (the first 20 of the same
    store), on the same evaluation episodes, each 20-demo seed matched with its 100-demo seed
    (:func:`kstar.benchmark.paired_comparison` with the two columns as its two policies)."""
    both = [
        {**r, "policy": f"d{demos}", "demos": 20}
        for demos, key in ((100, "panda100"), (20, "panda20"))
        for r in rows.get(key, [])
        if (r["task"], r["policy"]) == (task, policy)
    ]
    found = paired_comparison(both, task, 20, "d100", "d20")
    return None if found is None else {**found, "policy": policy}


def _demos_found(rows: dict[str, list[dict]], tasks, policy: str) -> list[dict]:
    """:func:`demos_comparison` of ``policy`` on each of ``tasks`` that has one."""
    return [c for t in tasks if (c := demos_comparison(rows, t, policy)) is not None]


def _demos_columns(rows: dict[str, list[dict]], tasks) -> str:
    """Claim 2's last columns: KStar's and DP-EE's 100 demos against 20, of one task or ``tasks`` pooled."""
    cols = []
    for p in ("kstar", "dp-ee"):
        found = _demos_found(rows, tasks, p)
        cols.append(_pair_text(found[0] if len(tasks) == 1 and found else pooled(found)))
    return "".join(f" {c} |" for c in cols)


def _demos_pairs(rows: dict[str, list[dict]]) -> list[str]:
    """The tables' section of :func:`demos_comparison`: per policy and task, and each policy's tasks pooled."""
    found = [c for p in ("kstar", "dp-ee", "dp-j") for c in _demos_found(rows, PANDA, p)]
    if not found:
        return []
    lines = ["## 20 demonstrations against 100 (the same policy and training seed, the same episodes)", "",
             "| policy | task | pairs | only 100 demos | only 20 demos | p (sign test) |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for p in dict.fromkeys(c["policy"] for c in found):
        mine = [c for c in found if c["policy"] == p]
        mine += [pool] if (pool := pooled(mine)) is not None else []
        lines += [f"| {NAMES[p]} | {c['task']} | {c['pairs']} | {c['only_a']} | {c['only_b']} | {c['p_value']:.2g} |"
                  for c in mine]  # fmt: skip
    return lines + [""]


def _comparison_blocks(rows: dict[str, list[dict]]) -> dict[str, list[str]]:
    """claim1 (KStar against DP-EE at 100 demos and on ALOHA) and claim2 (at 20 demos)."""
    blocks: dict[str, list[str]] = {}
    head = ["| task | demos | seeds (KStar/DP-EE) | KStar | DP-EE | only KStar / only DP-EE | paper KStar / DP-EE |",
            "|---|---|---|---|---|---|---|"]  # fmt: skip
    few = [" KStar: only 100 / only 20 demos | DP-EE: only 100 / only 20 demos |", "---|---|"]
    for name, key in (("claim1", "panda100"), ("claim1", "aloha"), ("claim2", "panda20")):
        (demos, tasks), found = _plan(key), rows.get(key, [])
        for task in tasks:
            if not any(r["task"] == task for r in found):
                continue
            paper = _paper(demos, task) + (" (published, sim)" if task in PUBLISHED_ALOHA else "")
            lost = _demos_columns(rows, [task]) if key == "panda20" else ""
            blocks.setdefault(name, [h + (few[i] if key == "panda20" else "") for i, h in enumerate(head)]).append(
                f"| {task} | {demos} | {_seeds(found, task, ('kstar', 'dp-ee'))} | "
                f"{_policy_rate(found, task, 'kstar')} | {_policy_rate(found, task, 'dp-ee')} | "
                f"{_pair(found, task, demos, 'kstar', 'dp-ee')} | {paper} |" + lost
            )  # fmt: skip
        pooled_pair = _pooled_pair(found, tasks, demos, "kstar", "dp-ee")
        if pooled_pair != "-":
            ref = PAPER_TABLE1.get(demos) if tasks == PANDA else None  # the paper's overall: its five tasks
            paper = "-" if ref is None else f"{ref['kstar']['overall']:.1f} / {ref['dp-ee']['overall']:.1f}"
            lost = _demos_columns(rows, tasks) if key == "panda20" else ""
            blocks[name].append(
                f"| {'both' if len(tasks) == 2 else f'all {len(tasks)}'}: average; episodes pooled | {demos} | - | "
                f"{_overall_cell(found, tasks, 'kstar')} | {_overall_cell(found, tasks, 'dp-ee')} | {pooled_pair} | "
                f"{paper} |" + lost
            )  # fmt: skip
    return blocks


def _ablation_block(p100: list[dict]) -> list[str]:
    """claim3: full / ST-only / DP-EE per task, with what the graph and the regularizer each add, paired."""
    lines = ["| task | seeds (full/ST-only/DP-EE) | KStar (full) | ST-only (no regularizer) | DP-EE (neither) | "
             "the graph: only ST-only / only DP-EE | the regularizer: only KStar / only ST-only | "
             "paper full / ST-only / DP-EE |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for task in PANDA:
        if not any(r["task"] == task and r["policy"] == "st-only" for r in p100):
            continue
        paper = " / ".join(f"{PAPER_ABLATION[p]:.1f}" for p in ("kstar", "st-only", "dp-ee"))
        lines.append(
            f"| {task} | {_seeds(p100, task, ('kstar', 'st-only', 'dp-ee'))} | "
            + " | ".join(_policy_rate(p100, task, p) for p in ("kstar", "st-only", "dp-ee"))
            + f" | {_pair(p100, task, 100, 'st-only', 'dp-ee')} | {_pair(p100, task, 100, 'kstar', 'st-only')} | "
            + (paper if task == "handover_item_easy" else "-") + " |"
        )  # fmt: skip
    graph, regularizer = (_pooled_pair(p100, PANDA, 100, a, b) for a, b in (("st-only", "dp-ee"), ("kstar", "st-only")))
    if len(lines) > 3 and graph != "-":
        lines.append(
            f"| all {len(PANDA)}: average; episodes pooled | - | "
            + " | ".join(_overall_cell(p100, PANDA, p) for p in ("kstar", "st-only", "dp-ee"))
            + f" | {graph} | {regularizer} | - |"
        )  # fmt: skip
    return lines if len(lines) > 2 else []


def _feasibility_block(rows: dict[str, list[dict]]) -> list[str]:
    """claim4: IK failures and arm-arm contacts per policy, and KStar with its IK seeded by its predicted joints."""
    p100, predicted_ik = rows.get("panda100", []), rows.get("panda100_ik_predicted", [])
    lines = ["| task | demos | IK failures / decision: KStar | ST-only | DP-EE | arm-arm contacts / decision: KStar | "
             "ST-only | DP-EE | KStar, IK seeded by its predicted joints: success | its IK failures / decision | "
             "only predicted / only current |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    both = p100 + [{**r, "policy": "predicted"} for r in predicted_ik]
    policies = ("kstar", "st-only", "dp-ee")
    for key in ("panda100", "aloha"):
        (demos, tasks), found = _plan(key), rows.get(key, [])
        for task in tasks:
            cells = [r for r in found if r["task"] == task]
            if not cells:
                continue
            mine = {p: [r for r in cells if r["policy"] == p] for p in policies}
            ik = [_pct([r["ik_failure_rate"] for r in mine[p]]) if mine[p] else "-" for p in policies]
            contacts = []
            for p in policies:
                per_episode = [r["arm_contact_episode_rate"] for r in mine[p]]
                contacts.append(
                    "-"
                    if not mine[p]
                    else _pct([r["arm_contact_rate"] for r in mine[p]])
                    + (f" ({_pct(per_episode)} of episodes)" if any(per_episode) else "")
                )
            seeded = [r for r in predicted_ik if r["task"] == task] if key == "panda100" else []
            predicted = [
                _policy_rate(seeded, task, "kstar") if seeded else "-",
                _pct([r["ik_failure_rate"] for r in seeded]) if seeded else "-",
                _pair(both, task, 100, "predicted", "kstar") if seeded else "-",
            ]
            lines.append(f"| {task} | {demos} | " + " | ".join(ik + contacts + predicted) + " |")
    return lines if len(lines) > 2 else []


def claim_blocks(rows: dict[str, list[dict]]) -> dict[str, list[str]]:
    """The tables of ``docs/results/claims.md`` that quote issue 17's cells (``rows``: each plan's cells), and the
    README's (:data:`CLAIM_BLOCKS`). One seed: the rate and its 95% Wilson interval; more: mean ± std over the
    seeds. The paired columns count the episodes (of every seed) only one of the two policies solved, with the
    sign test. A block with no cells yet is left out."""
    blocks = _comparison_blocks(rows)
    for name, lines in (
        ("claim3", _ablation_block(rows.get("panda100", []))),
        ("claim4", _feasibility_block(rows)),
        ("readme", readme_block(rows)),
    ):
        if lines:
            blocks[name] = lines
    return blocks


def write_claims(path: Path, blocks: dict[str, list[str]]) -> None:
    """Replace each block of ``path`` between the lines ``<!-- tables:NAME -->`` and ``<!-- /tables:NAME -->``
    (markers are whole lines, so prose may quote them) with ``blocks[NAME]`` (a block with no cells yet says so);
    a file without the markers is left as it is."""
    lines = path.read_text().split("\n")
    for name in CLAIM_BLOCKS:
        start, end = f"<!-- tables:{name} -->", f"<!-- /tables:{name} -->"
        if start not in lines:
            continue
        i = lines.index(start)
        if end not in lines[i + 1 :]:
            raise SystemExit(f"error: {path} opens {start} but never closes it with {end}: add the closing marker")
        j = lines.index(end, i + 1)
        lines[i + 1 : j] = blocks.get(name) or ["(no cells of the tables yet)"]
    path.write_text("\n".join(lines))


def restore_view(view: Path, cells: Path) -> list[str]:
    """Restore the archived ``cells`` under ``view``, with every plan's folder made (an empty plan too): the
    tables as the archive alone gives them, for the build and for ``tests/test_tables.py``."""
    restored = table_cells.restore(view, cells)
    for name in PLANS:
        (view / DIRS.get(name, name)).mkdir(parents=True, exist_ok=True)
    return restored


def build(
    out: Path, docs: Path, claims: Path | None = None, readme: Path | None = None, shown_as: Path | None = None
) -> dict:
    """Rebuild the reports and ``docs / README.md`` from the cells under ``out``, and the marked blocks of
    ``claims`` (``docs/results/claims.md`` beside ``docs`` by default) when it exists, and of ``readme``
    (the project's README) when given. ``shown_as``: the folder the reports name as the cells' home instead
    of ``out`` (a scratch copy of the archive stands for ``outputs/tables``)."""
    docs.mkdir(parents=True, exist_ok=True)
    reports, commits = {}, set()
    for name, plan in PLANS.items():
        bench = out / DIRS.get(name, name)
        if not bench.exists():
            continue
        summary = write_report(bench, plan)
        reports[name] = summary
        commits |= {c for r in summary["cells"] for c in (r["train_commit"], r["eval_commit"])}
        (docs / name).mkdir(exist_ok=True)
        shutil.copy(bench / "report.md", docs / name / "report.md")
        slim = {k: v for k, v in summary.items() if k != "report"}
        if shown_as is not None:
            slim["cells"] = [{**r, "run": str(shown_as / Path(r["run"]).relative_to(out))} for r in slim["cells"]]
        (docs / name / "report.json").write_text(json.dumps(slim, indent=1))
        if (bench / "plots").exists():
            shutil.copytree(bench / "plots", docs / name / "plots", dirs_exist_ok=True)
    if len(commits) > 1:
        raise SystemExit(f"error: the cells come from {len(commits)} commits ({', '.join(sorted(commits))}); "
                         "one table, one commit: rerun the odd cells at the tables' tag")  # fmt: skip
    rows = {name: s["cells"] for name, s in reports.items()}
    done = {name: len(s["cells"]) for name, s in reports.items()}
    filling = any(done.get(n, 0) < len(plan.cells()) for n, plan in PLANS.items())
    lines = [
        "# Issue 17: the paper's claims, tested" + (" (tables filling)" if filling else ""),
        "",
        "> **Read this first: simulator labels, task v1, seeds also used for recipe search.** Tables v1's "
        "image recipe (`--config cpu` at the tag, now named `cpu-privileged`) trains with the simulator's "
        "object poses as labels (keypoint supervision and an object-state head), which no robot records and "
        "the paper does not use; the recipe was chosen on the same evaluation seeds (100000 upward) these "
        "tables report; the tasks are easier than RLBench2's (issue 58); and the sign tests pool training "
        "seeds x the same scenes. The label-free `cpu` recipe, searched on the development band and reported "
        "once on the sealed test band, is issue 57's work (`docs/results/search/`).",
        "",
        "Built by `python benchmarks/tables.py` from the cells `benchmarks/tables.sh` has finished; every cell "
        f"at commit {', '.join(sorted(commits)) or '-'}. Images (`--config cpu`: three 96 px RGB-D views), "
        "100 evaluation episodes per cell from seed 100000 (no demonstration used them), the IK seeded by the "
        "current joints, each checkpoint's own 10 DDIM steps, checkpoints chosen by 10 validation episodes "
        "from seed 50000. Success in %, mean ± std (population std) over the training seeds done; the "
        "paper's figures (RLBench2, images) in brackets. Per-cell Wilson intervals, phases, kinematic "
        "feasibility and paired sign tests are in each directory's `report.md`.",
        "",
        "Cells done: " + ", ".join(f"{n} {done[n]} of {len(PLANS[n].cells())}" for n in done) + ".",
        "",
        "![Success per task and policy: bars the mean over training seeds, dots the seeds, lines the paper's "
        "figures](success.png)",
        "(drawn by `benchmarks/tables_figure.py` from the same cells as these tables)",
        "",
    ]
    p100 = PAPER_TABLE1[100]
    if "panda100" in rows:
        lines += ["## Table 1, 100 demonstrations", ""]
        lines += _table(
            rows["panda100"], PANDA, ("kstar", "dp-ee", "dp-j"), lambda p, t: p100.get(p, {}).get(t), overall=True
        )
        if rows.get("panda100_ik_predicted"):
            lines += _table(rows["panda100_ik_predicted"], PANDA, ("kstar",), lambda p, t: None, overall=True)[2:]
            lines[-1] = lines[-1].replace("| KStar |", "| KStar, IK seeded by its predicted joints |")
        lines += ["", "## Table 3, the ablation on every task (the paper shows handover only)", ""]
        lines += _table(
            rows["panda100"], PANDA, ("kstar", "st-only", "dp-ee"),
            lambda p, t: PAPER_ABLATION.get(p) if t == "handover_item_easy" else None, overall=True,
        )  # fmt: skip
        lines.append("")
    if "panda20" in rows:
        p20 = PAPER_TABLE1[20]
        lines += ["## Table 1, 20 demonstrations", ""]
        lines += _table(
            rows["panda20"], PANDA, ("kstar", "dp-ee", "dp-j"), lambda p, t: p20.get(p, {}).get(t), overall=True
        )
        lines.append("")
    if "aloha" in rows:
        lines += ["## ALOHA (gym-aloha's tasks, 50 scripted demonstrations)", ""]
        lines += _table(rows["aloha"], ALOHA, ("kstar", "dp-ee"), lambda p, t: None)
        lines.append("| ACT, published | " + " | ".join(f"[{PUBLISHED_ALOHA[t]:.0f}]" for t in ALOHA) + " |")
        lines.append("")
    paired = [c for n in ("panda100", "aloha", "panda20") for c in _with_pooled(reports.get(n, {}).get("paired", []))]
    if paired:
        lines += ["## Paired comparisons (KStar against each, the same episodes of every seed)", "",
                  "| task | demos | against | pairs | only KStar | only the other | p (sign test) |",
                  "|---|---|---|---|---|---|---|"]  # fmt: skip
        for c in paired:
            lines.append(f"| {c['task']} | {c['demos']} | {NAMES[c['b']]} | {c['pairs']} | {c['only_a']} | "
                         f"{c['only_b']} | {c['p_value']:.2g} |")  # fmt: skip
        lines.append("")
    cells100 = rows.get("panda100", [])
    ablation = [c for t in PANDA if (c := paired_comparison(cells100, t, 100, "st-only", "dp-ee")) is not None]
    lines += _pairs("The ablation, paired: what the graph adds, ST-only against DP-EE", "ST-only", "DP-EE", ablation)
    both = cells100 + [{**r, "policy": "predicted"} for r in rows.get("panda100_ik_predicted", [])]
    ik = [c for t in PANDA if (c := paired_comparison(both, t, 100, "predicted", "kstar")) is not None]
    lines += _pairs("KStar's IK seeded by its predicted joints against the current joints", "predicted", "current", ik)
    lines += _demos_pairs(rows)
    fo = _sibling("failure_overlap")
    overlap = {name: fo.by_task(rows[name]) for name in ("panda100", "panda20", "aloha") if name in rows}
    if any(overlap.values()):
        lines += ["## Which episodes fail: the scene or the run", "",
                  "Per task, every finished cell (policy and training seed) on the same 100 evaluation episodes: the "
                  "failures two cells share, summed over every pair of cells, against what cells failing as often but "
                  "independently of the scene would share (a permutation test, `benchmarks/failure_overlap.py`). A "
                  "ratio well above 1: some scenes are hard for every policy and seed; near 1: which episodes fail is "
                  "up to the run. A cell that solves or fails every episode says nothing about which scenes are hard "
                  "and is left out.", ""]  # fmt: skip
        for found in overlap.values():
            if found:
                lines += fo.table(found, NAMES)[2 if lines[-1].startswith("|") else 0 :]
        lines.append("")
    for name, found in (("panda100/ablation_paired.json", ablation), ("panda100_ik_predicted/paired.json", ik)):
        if found:
            (docs / name).write_text(json.dumps(found, indent=1))
    (docs / "README.md").write_text("\n".join(lines))
    note = f"commit {sorted(commits)[0][:10]}" if len(commits) == 1 else ""
    _sibling("tables_figure").success_figure(figure_rates(rows), docs / "success.png", PANDA, ALOHA, NAMES, note)
    claims = docs.parent / "claims.md" if claims is None else claims
    blocks = claim_blocks(rows)
    for path in (claims, readme):
        if path is not None and path.is_file():
            write_claims(path, blocks)
    return {"commits": sorted(commits), "cells": done}


def main() -> None:
    if sys.argv[1:] == ["pending", "-"]:  # the queue's commands (their arguments) on stdin: those with a cell left
        for line in sys.stdin.read().splitlines():
            if line.strip() and table_cells.pending(line.split()):
                print(line, flush=True)
        return
    if sys.argv[1:2] == ["pending"]:  # tables.py pending ARGS...: exit 1 when the command has nothing left to do
        left = table_cells.pending(sys.argv[2:])
        print(json.dumps({"pending": left}))
        sys.exit(0 if left else 1)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "action",
        nargs="?",
        choices=("build", "archive", "restore", "status", "collect"),
        default="build",
        help="build the tables from the archived cells (default; it archives the finished cells first); "
        "archive the finished cells to DOCS/cells; restore them to OUT; "
        "status: cells finished per plan and those in progress; collect: the demonstration stores the cells "
        "need, those of the earliest unfinished cells first, skipping any another process is collecting. "
        "`tables.py pending ARGS` (a queue command's benchmark arguments) exits 1 when none of its cells is left; "
        "`tables.py pending -` prints those of the commands on stdin (one a line) that have a cell left",
    )
    ap.add_argument("--json", action="store_true", help="status as JSON")
    ap.add_argument("--first", type=int, default=2, help="collect: how many of the stores needed first (one a lane)")
    ap.add_argument("--out", type=Path, default=Path("outputs/tables"))
    ap.add_argument("--docs", type=Path, default=Path("docs/results/tables"))
    ap.add_argument("--readme", type=Path, default=Path("README.md"), help="the README whose results block to rewrite")
    args = ap.parse_args()
    if args.action == "archive":
        print(json.dumps({"archived": table_cells.archive(args.out, args.docs / "cells")}))
    elif args.action == "status":
        st = table_cells.status(args.out)
        if args.json:
            print(json.dumps(st))
            return
        print("finished: " + ", ".join(f"{n} {d} of {t}" for n, (d, t) in st["finished"].items()))
        print(f"left: {st['left']['to_train']} cells to train, {st['left']['to_evaluate']} trained cells to evaluate")
        for c in st["in_progress"]:
            rate = f", {c['steps_per_minute']} steps/min" if c["steps_per_minute"] else ""
            print(f"  {c['cell']}: step {c['step']} of {c['steps']}{rate}, last logged {c['idle_minutes']} min ago")
    elif args.action == "collect":
        print(
            json.dumps({"stores": table_cells.collect_stores(args.out, args.first, log=lambda s: print(s, flush=True))})
        )
    elif args.action == "restore":
        print(json.dumps({"restored": table_cells.restore(args.out, args.docs / "cells")}))
    else:
        # a lane archives a task's cells only once its whole command is done, and a cell only once all its
        # evaluations are there (the `predicted` IK row comes after the `current` one): archive here first, then
        # build from the archive restored in a scratch folder, as tests/test_tables.py does, so that the tables
        # committed always rebuild from the cells committed
        archived = table_cells.archive(args.out, args.docs / "cells") if args.out.is_dir() else []
        with tempfile.TemporaryDirectory() as tmp:
            view = Path(tmp)
            restore_view(view, args.docs / "cells")
            summary = build(view, args.docs, readme=args.readme, shown_as=args.out)
        print(json.dumps({**summary, "archived": len(archived)}))


if __name__ == "__main__":
    main()
