"""An exclusive claim on an output directory, so two processes never write one run or one store.

A training run or an episode store written by two processes at once would be corrupt (both append
episodes, both rotate checkpoints). :class:`DirectoryLock` claims ``DIR`` by creating the file
``.DIR.lock`` beside it with ``O_EXCL``, holding the owner's host, PID and process start time:

- a second process gets :class:`~kstar.exceptions.BusyError` (``kstar train`` / ``kstar collect``) or,
  in ``kstar benchmark``, skips that cell and goes on with the next one, so the same benchmark command
  started in two shells shares the cells between them;
- a lock whose process is gone (same host, PID not running or reused by a younger process) is stale and
  is taken over, so an interrupted run resumes without any manual clean-up;
- the ranks of one ``torchrun`` training share rank 0's claim;
- a process that already holds the lock may take it again (``kstar benchmark`` holds a cell's lock
  across training and evaluation, and the training inside takes it too); only the outermost holder
  removes the file.
"""

from __future__ import annotations

import functools
import inspect
import json
import os
import socket
from collections.abc import Callable
from pathlib import Path

from kstar.exceptions import BusyError
from kstar.paths import ensure_writable_dir


def _start_time(pid: int) -> str | None:
    """The process's start time in clock ticks since boot (Linux ``/proc``), else None."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]  # field 22 of proc(5), counted after the command name


def _alive(pid: int, started: str | None) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    now = _start_time(pid)
    return started is None or now is None or now == started  # a PID reused by a younger process: stale


class DirectoryLock:
    """``with DirectoryLock(path, "run directory"):`` -- held for the block; see the module docstring."""

    def __init__(self, path: str | Path, what: str = "directory"):
        self.path = Path(path)
        self.what = what
        self.file = self.path.parent / f".{self.path.name}.lock"
        self._owned = False
        self._me = {"host": socket.gethostname(), "pid": os.getpid(), "started": _start_time(os.getpid())}

    def holder(self) -> dict | None:
        """The live process holding the lock (``host``, ``pid``, ``started``), or None when free or stale."""
        try:
            info = json.loads(self.file.read_text())
        except FileNotFoundError:
            return None
        except (OSError, ValueError):  # half-written by a process that died at once: stale
            return None
        if info.get("host") == self._me["host"] and not _alive(int(info.get("pid", -1)), info.get("started")):
            return None
        return info

    def acquire(self) -> bool:
        """Claim the directory; False when another live process holds it (never blocks). Under ``torchrun``
        only rank 0 claims it, for the whole process group (every rank trains into the same run)."""
        if os.environ.get("RANK", "0") != "0":
            return True
        ensure_writable_dir(self.file.parent, f"folder of the {self.what}")
        for _ in range(3):
            try:
                fd = os.open(self.file, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                info = self.holder()
                if info == self._me:  # re-entered by the process that holds it
                    return True
                if info is not None:
                    return False
                self.file.unlink(missing_ok=True)  # stale: its process is gone
                continue
            with os.fdopen(fd, "w") as f:
                json.dump(self._me, f)
            self._owned = True
            return True
        return False

    def release(self) -> None:
        if self._owned:
            self.file.unlink(missing_ok=True)
            self._owned = False

    def holder_text(self) -> str:
        info = self.holder() or {}
        return f"process {info.get('pid', '?')} on {info.get('host', '?')}"

    def busy_message(self) -> str:
        return (
            f"the {self.what} {self.path} is in use by {self.holder_text()}; "
            f"wait for it to finish or stop it (a lock left by a process that no longer runs, {self.file}, "
            "is taken over automatically on this host)"
        )

    def __enter__(self) -> DirectoryLock:
        if not self.acquire():
            raise BusyError(self.busy_message())
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def holds_lock(param: str, what: str) -> Callable:
    """Decorator: the function runs holding :class:`DirectoryLock` on its argument ``param`` (a path)."""

    def wrap(fn: Callable) -> Callable:
        sig = inspect.signature(fn)

        @functools.wraps(fn)
        def inner(*args, **kwargs):
            with DirectoryLock(sig.bind(*args, **kwargs).arguments[param], what):
                return fn(*args, **kwargs)

        return inner

    return wrap
