"""Killed / survived counts per module from a `mutmut run` (issue: tests that fail when behaviour breaks).

    python benchmarks/mutation_report.py [--mutants mutants] [--out docs/results/mutation.json]
        [--previous docs/results/mutation.json]

Reads the ``*.py.meta`` files mutmut 3 writes under ``mutants/`` (each mutant's exit code: 1 or 3 =
killed by a failing test, 0 = survived, 5 / 33 = no test reached the mutated function, 36 / 24 / 255
= timeout, which counts as killed: the mutant made a test hang). Prints a markdown table and writes
the counts and the names of the surviving mutants as JSON; `mutmut show NAME` prints a mutant's diff.
``--previous FILE``: a run over some modules only (``mutmut run "kstar.protocol*" ...``, the modules that
changed) keeps FILE's rows and survivors for every module this run checked no mutant of, each row marked
with the commit it was measured at.
"""

from __future__ import annotations

import argparse
import json
import subprocess
from collections import Counter
from pathlib import Path

KILLED = {1, 3, 36, 24, -24, 152, 255}
SURVIVED = {0}
NO_TESTS = {5, 33}


def classify(code: int | None) -> str:
    if code is None:
        return "not checked"
    if code in KILLED:
        return "killed"
    if code in SURVIVED:
        return "survived"
    if code in NO_TESTS:
        return "no tests"
    return "other"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mutants", default="mutants")
    ap.add_argument("--out", default="docs/results/mutation.json")
    ap.add_argument("--previous", help="an earlier mutation.json whose rows stand in for modules not checked here")
    args = ap.parse_args()
    previous = json.loads(Path(args.previous).read_text()) if args.previous else None
    rows, survivors = [], {}
    for meta in sorted(Path(args.mutants).rglob("*.py.meta")):
        codes = json.loads(meta.read_text())["exit_code_by_key"]
        if not codes:
            continue
        counts = Counter(classify(c) for c in codes.values())
        module = str(meta.relative_to(args.mutants)).removesuffix(".meta")
        old = {r["module"]: r for r in previous["modules"]} if previous else {}
        if counts["not checked"] == len(codes) and module in old:  # not rerun: the earlier run's figures
            rows.append({**old[module], "commit": old[module].get("commit", previous["commit"])})
            survivors[module] = previous["survivors"].get(module, [])
            continue
        rows.append({"module": module, "mutants": len(codes), **counts})
        survivors[module] = sorted(k for k, c in codes.items() if classify(c) in ("survived", "no tests"))
    total = Counter()
    for r in rows:
        total.update({k: v for k, v in r.items() if k not in ("module", "commit")})
    checked = total["killed"] + total["survived"] + total["no tests"]
    score = total["killed"] / checked if checked else float("nan")
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    print("| module | mutants | killed | survived | no test reached it | not checked |")
    print("|---|---|---|---|---|---|")
    for r in [*rows, {"module": "**all**", **total}]:
        print(
            f"| {r['module']} | {r.get('mutants', 0)} | {r.get('killed', 0)} | {r.get('survived', 0)} | "
            f"{r.get('no tests', 0)} | {r.get('not checked', 0)} |"
        )
    print(f"\nkilled {total['killed']} of {checked} checked mutants: {score:.1%}")
    out = {"commit": commit, "score": score, "totals": dict(total), "modules": rows, "survivors": survivors}
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
