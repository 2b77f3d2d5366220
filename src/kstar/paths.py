"""Output folders: created and checked for writability before any work starts."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from kstar.exceptions import OutputError


def ensure_writable_dir(path, what: str = "output folder"):
    """Create ``path`` (and parents) and check a file can be written there, before any work starts."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".kstar_write_check_", dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise OutputError(f"the {what} {path} cannot be written ({reason}); choose another path") from None
    return path


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``path`` through a temporary name and ``os.replace``: a reader (or a second process writing the
    same report) never sees half a file."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would hide the report from other users
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def staged_dir(out: str | Path) -> Iterator[Path]:
    """A new folder ``out`` written whole or not at all: the body writes into ``OUT.partial`` (yielded),
    which is renamed to ``out`` when the body returns and removed when it raises. An existing non-empty
    ``out`` is refused before anything is written."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise OutputError(f"{out} exists and is not empty; choose another --out or remove it")
    staging = out.with_name(out.name + ".partial")
    shutil.rmtree(staging, ignore_errors=True)
    try:
        yield staging
        if out.exists():
            out.rmdir()
        os.replace(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
