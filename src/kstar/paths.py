"""Output folders: created and checked for writability before any work starts."""

from __future__ import annotations

import os
import tempfile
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
