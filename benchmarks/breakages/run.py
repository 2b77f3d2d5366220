"""The breakage battery: apply each hand-written breakage to a clean copy of the code and see whether the tests fail.

    python benchmarks/breakages/run.py [--only NN ...] [--full] [--out docs/results/breakages] [--jobs 1]
    python benchmarks/breakages/run.py --list

Each ``benchmarks/breakages/NN_name.patch`` is a small ``git diff`` that breaks one thing this project exists
to get right (what an action means, the paper's own terms, what gets reported), after a header::

    # breakage: <what is broken, one sentence>
    # family: action | paper | reported
    # tests: <pytest node ids or files expected to catch it>   (or: NONE (gap))

For every selected patch the runner makes a clean copy of the base commit (``git worktree add --detach``,
default ``HEAD``: committed code and tests only, whatever this checkout has uncommitted), applies the patch
there and runs ``python -m pytest -x -q -p no:cacheprovider <the header's tests>`` in it (the whole
``tests/`` with ``--full``; a ``NONE (gap)`` patch runs ``--gap-tests``), with ``PYTHONPATH`` set to the
copy's ``src`` (checked: ``kstar`` must import from the copy, not from the editable install),
``OMP_NUM_THREADS=1`` and ``MUJOCO_GL=egl``, under a timeout per patch. The copy is removed afterwards.

Status per patch: ``caught`` (pytest exit code 1: a test failed), ``missed`` (exit code 0: every test
passed with the code broken), ``error`` (any other exit code: a collection error, no tests collected, the
timeout, kstar imported from elsewhere), ``does not apply`` (``git apply`` refused the patch).

One line per patch is printed as it finishes (under a tqdm bar when tqdm is installed); ``OUT.json``
(per patch: name, family, breakage, tests run, status, seconds, the failing test if caught) and ``OUT.md``
(a table, counts per family and status, the command and the commit) are rewritten after every patch.
The run is resumable: a patch already recorded in ``OUT.json`` for the same commit and the same tests is
skipped unless ``--rerun``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
GAP = "NONE (gap)"
FAMILIES = ("action", "paper", "reported")
STATUSES = ("caught", "missed", "error", "does not apply")
DEFAULT_GAP_TESTS = ("tests/test_semantics.py", "tests/test_policy.py")
PYTEST_ARGS = ("-m", "pytest", "-x", "-q", "-p", "no:cacheprovider")
FAILED_LINE = re.compile(r"^(FAILED|ERROR) (\S+)")

_git_lock = threading.Lock()  # one `git worktree` command at a time (they share the repository's metadata)
_live: set[subprocess.Popen] = set()  # the running commands, killed (with their process groups) on Ctrl-C
_live_lock = threading.Lock()
_stopping = threading.Event()


@dataclass(frozen=True)
class Breakage:
    """One patch file and its header."""

    path: Path
    number: str  # "01"
    name: str  # "01_rollout_arms_swapped"
    breakage: str
    family: str
    tests: tuple[str, ...]  # empty for a gap

    @property
    def gap(self) -> bool:
        return not self.tests


def read_breakage(path: Path) -> Breakage:
    """The header of ``path`` (the lines before its first ``diff --git``); a malformed header exits."""
    fields: dict[str, str] = {}
    for line in path.read_text().splitlines():
        if line.startswith("diff --git"):
            break
        m = re.match(r"#\s*(breakage|family|tests):\s*(.*)$", line)
        if m:
            fields[m.group(1)] = m.group(2).strip()
    missing = [k for k in ("breakage", "family", "tests") if not fields.get(k)]
    if missing:
        sys.exit(f"{path}: the header lacks {', '.join(missing)}")
    if fields["family"] not in FAMILIES:
        sys.exit(f"{path}: family {fields['family']!r} is not one of {', '.join(FAMILIES)}")
    tests = () if fields["tests"].upper().startswith("NONE") else tuple(fields["tests"].split())
    return Breakage(path, path.name.split("_", 1)[0], path.stem, fields["breakage"], fields["family"], tests)


def discover(folder: Path, only: list[str] | None) -> list[Breakage]:
    """The patches of ``folder`` in order; ``only``: their numbers (``01``, ``1``) or names."""
    found = [read_breakage(p) for p in sorted(folder.glob("[0-9]*_*.patch"))]
    if not only:
        return found
    wanted = {o.zfill(2) if o.isdigit() else o for o in only}
    chosen = [b for b in found if b.number in wanted or b.name in wanted or b.name.split("_", 1)[1] in wanted]
    unknown = wanted - {b.number for b in chosen} - {b.name for b in chosen} - {b.name.split("_", 1)[1] for b in chosen}
    if unknown:
        sys.exit(f"no breakage {', '.join(sorted(unknown))} in {folder}")
    return chosen


def git(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True)


def tests_for(b: Breakage, full: bool, gap_tests: list[str]) -> list[str]:
    if full:
        return ["tests"]
    return list(b.tests) if not b.gap else list(gap_tests)


def _run(cmd: list[str], cwd: Path, env: dict, timeout: float) -> tuple[int | None, str]:
    """``cmd``'s exit code (None on the timeout, its whole process group killed) and its output."""
    proc = subprocess.Popen(
        cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )
    with _live_lock:
        _live.add(proc)
    try:
        out, _ = proc.communicate(timeout=timeout)
        return proc.returncode, out
    except subprocess.TimeoutExpired:
        _kill(proc)
        out, _ = proc.communicate()
        return None, out
    finally:
        with _live_lock:
            _live.discard(proc)


def _kill(proc: subprocess.Popen) -> None:
    """Kill ``proc``'s process group (pytest and whatever it started: CLI calls, evaluation workers)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _tail(text: str, lines: int = 15) -> str:
    return "\n".join(text.strip().splitlines()[-lines:])


def run_breakage(b: Breakage, commit: str, tests: list[str], python: str, timeout: float, workdir: Path | None) -> dict:
    """Apply ``b`` to a fresh worktree of ``commit``, run ``tests`` there and classify the outcome."""
    record = {
        "name": b.name,
        "family": b.family,
        "breakage": b.breakage,
        "expected_tests": list(b.tests) or GAP,
        "tests": tests,
        "commit": commit,
        "status": "error",
        "seconds": 0.0,
        "failing_test": None,
        "detail": "",
    }
    t0 = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix=f"breakage_{b.number}_", dir=workdir))
    tree = tmp / "tree"
    try:
        with _git_lock:
            made = git("worktree", "add", "--detach", str(tree), commit)
        if made.returncode != 0:
            record["detail"] = f"git worktree add failed: {_tail(made.stderr)}"
            return record
        applied = git("apply", str(b.path), cwd=tree)
        if applied.returncode != 0:
            record.update(status="does not apply", detail=_tail(applied.stderr))
            return record
        env = {**os.environ, "PYTHONPATH": str(tree / "src"), "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}
        env.pop("PYTEST_ADDOPTS", None)
        code, out = _run([python, "-c", "import kstar; print(kstar.__file__)"], tree, env, 120)
        where = out.strip().splitlines()[-1] if out.strip() else ""
        if code != 0 or not Path(where).resolve().is_relative_to(tree.resolve()):
            record["detail"] = f"kstar imports from {where or '(nothing)'}, not from the patched copy {tree}"
            return record
        record["kstar_imported_from"] = where
        code, out = _run([python, *PYTEST_ARGS, *tests], tree, env, timeout)
        failed = [m.group(2) for line in out.splitlines() if (m := FAILED_LINE.match(line))]
        if code is None:
            record["detail"] = f"timed out after {timeout:.0f} s\n{_tail(out)}"
        elif code == 1:
            record.update(status="caught", failing_test=failed[-1] if failed else None)
            why = next((ln.strip() for ln in out.splitlines() if ln.startswith("E ")), "")
            record["detail"] = why or _tail(out, 3)
        elif code == 0:
            record.update(status="missed")
        else:
            record["detail"] = f"pytest exit code {code}\n{_tail(out)}"
        return record
    finally:
        record["seconds"] = round(time.perf_counter() - t0, 1)
        with _git_lock:
            git("worktree", "remove", "--force", str(tree))
        shutil.rmtree(tmp, ignore_errors=True)
        with _git_lock:
            git("worktree", "prune")


# ---------------------------------------------------------------------------------------------- reports
def load(path: Path) -> dict:
    if path.is_file():
        try:
            return json.loads(path.read_text())
        except json.JSONDecodeError:
            sys.exit(f"{path} is not valid JSON; move it aside or pass another --out")
    return {"results": {}}


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def markdown(data: dict, names: list[str]) -> str:
    """The table of every recorded patch that still exists, the counts, the command and the commit."""
    rows = [data["results"][n] for n in names if n in data["results"]]
    commits = sorted({r["commit"] for r in rows})
    lines = [
        "# Breakage battery",
        "",
        "Each breakage (`benchmarks/breakages/NN_name.patch`) applied to a clean copy of the code; **caught** = the",
        "tests it names failed, **missed** = they all passed with the code broken (`NONE (gap)`: no test was",
        "expected to catch it; the gap tests were run instead).",
        "",
        f"- command: `{data.get('command', '')}`",
        f"- commit: {', '.join(f'`{c}`' for c in commits) or '-'}",
        "",
        "| family | " + " | ".join(STATUSES) + " | total |",
        "|---|" + "---|" * (len(STATUSES) + 1),
    ]
    counts = Counter((r["family"], r["status"]) for r in rows)
    for fam in (*FAMILIES, "all"):
        cells = [sum(v for (f, s), v in counts.items() if s == st and fam in (f, "all")) for st in STATUSES]
        lines.append(f"| {fam} | " + " | ".join(str(c) for c in cells) + f" | {sum(cells)} |")
    lines += [
        "",
        "| patch | family | status | s | breakage | tests run | failing test |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        tests = " ".join(r["tests"]) + (" (gap)" if r["expected_tests"] == GAP else "")
        fail = f"`{r['failing_test']}`" if r.get("failing_test") else ""
        lines.append(
            f"| {r['name']} | {r['family']} | {r['status']} | {r['seconds']:.0f} | {r['breakage']} | {tests} | {fail} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog=__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--only", nargs="+", metavar="NN", help="patch numbers (01 or 1) or names to run")
    ap.add_argument("--full", action="store_true", help="run the whole tests/ for every patch")
    ap.add_argument("--out", default="docs/results/breakages", help="writes OUT.json and OUT.md")
    ap.add_argument("--jobs", type=int, default=1, help="patches run at once (each in its own copy)")
    ap.add_argument("--timeout", type=float, default=900, help="seconds per patch (default 900)")
    ap.add_argument("--gap-tests", nargs="+", default=list(DEFAULT_GAP_TESTS), help="what a NONE (gap) patch runs")
    ap.add_argument("--rerun", action="store_true", help="run patches already recorded for this commit again")
    ap.add_argument("--base", default="HEAD", help="the commit the patches are applied to (default HEAD)")
    ap.add_argument("--patches", default=str(HERE), help="folder of the NN_name.patch files")
    ap.add_argument("--python", default=None, help="interpreter (default: the checkout's .venv, else this one)")
    ap.add_argument("--workdir", default=None, help="where the temporary copies go (default: the system's tmp)")
    ap.add_argument("--list", action="store_true", help="print the patches and their headers, run nothing")
    args = ap.parse_args(argv)

    breakages = discover(Path(args.patches), args.only)
    if args.list:
        for b in breakages:
            print(f"{b.name}\t{b.family}\t{' '.join(b.tests) or GAP}\t{b.breakage}")
        return 0
    if args.jobs < 1:
        sys.exit("--jobs must be at least 1")
    rev = git("rev-parse", "--verify", f"{args.base}^{{commit}}")
    if rev.returncode != 0:
        sys.exit(f"--base {args.base!r} is not a commit of {ROOT}")
    commit = rev.stdout.strip()
    venv = ROOT / ".venv" / "bin" / "python"
    python = args.python or (str(venv) if venv.exists() else sys.executable)
    out = Path(args.out)
    if not out.is_absolute():
        out = ROOT / out
    out.parent.mkdir(parents=True, exist_ok=True)
    json_path, md_path = out.with_suffix(".json"), out.with_suffix(".md")
    data = load(json_path)
    data["command"] = "python benchmarks/breakages/run.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    workdir = Path(args.workdir) if args.workdir else None
    if workdir is not None:
        workdir.mkdir(parents=True, exist_ok=True)

    todo, skipped = [], 0
    for b in breakages:
        tests = tests_for(b, args.full, args.gap_tests)
        old = data["results"].get(b.name)
        if not args.rerun and old and old.get("commit") == commit and old.get("tests") == tests:
            skipped += 1
            continue
        todo.append((b, tests))
    all_names = [b.name for b in discover(Path(args.patches), None)]
    say = print
    bar = None
    try:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), unit="patch", desc="breakages", file=sys.stderr)
        say = bar.write
    except ImportError:
        pass
    say(f"{len(todo)} breakage(s) to run on {commit[:10]}" + (f", {skipped} already recorded" if skipped else ""))

    def finished(record: dict) -> None:
        if _stopping.is_set():  # interrupted: not a result
            return
        data["results"][record["name"]] = record
        _write(json_path, json.dumps(data, indent=1) + "\n")
        _write(md_path, markdown(data, all_names))
        extra = f"  {record['failing_test']}" if record.get("failing_test") else ""
        if record["status"] in ("error", "does not apply"):
            extra = "  " + record["detail"].splitlines()[0] if record["detail"] else ""
        say(f"{record['name']:<45} {record['family']:<9} {record['status']:<15} {record['seconds']:7.1f} s{extra}")
        if bar is not None:
            bar.update(1)

    pool = ThreadPoolExecutor(max_workers=args.jobs)
    futures = [pool.submit(run_breakage, b, commit, tests, python, args.timeout, workdir) for b, tests in todo]
    try:
        for f in as_completed(futures):
            finished(f.result())
    except KeyboardInterrupt:
        _stopping.set()
        for f in futures:
            f.cancel()
        with _live_lock:
            for proc in list(_live):
                _kill(proc)
        say("interrupted: the finished patches are recorded; run again to go on")
        return 130
    finally:
        pool.shutdown(wait=True, cancel_futures=True)  # the copies of running patches are removed
        if bar is not None:
            bar.close()
    _write(md_path, markdown(data, all_names))
    rows = [data["results"][n] for n in all_names if n in data["results"] and data["results"][n]["commit"] == commit]
    counts = Counter(r["status"] for r in rows)
    print(", ".join(f"{counts[s]} {s}" for s in STATUSES if counts[s]) + f"; {json_path}, {md_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
