"""Where a result came from: the code's commit and a hash of the config (issue 17's "one code version").

``kstar train`` records :func:`code_commit` in ``run.json``, ``kstar eval`` in its results file, and
``kstar benchmark`` puts both and :func:`config_hash` beside every cell, so a table can say (and a
reader check) that all its cells came from one commit and one configuration.
"""

from __future__ import annotations

import functools
import hashlib
import json
import subprocess
from pathlib import Path


@functools.cache
def code_commit() -> str:
    """The git commit of the installed kstar source (``+dirty`` with uncommitted changes), else ``unknown``."""
    src = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short=10", "HEAD"], cwd=src, capture_output=True, text=True)
        if head.returncode != 0:
            return "unknown"
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", "."], cwd=src, capture_output=True, text=True
        )
        return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except OSError:  # no git on this machine
        return "unknown"


def config_hash(config: dict) -> str:
    """12 hex digits of the SHA-256 of ``config`` as canonical JSON (sorted keys)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()[:12]
