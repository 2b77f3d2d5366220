"""Import robosuite quietly: its import warns about optional extras kstar does not use."""

from __future__ import annotations

import logging
import os
from types import ModuleType


def import_robosuite() -> ModuleType:
    """``robosuite``, imported with its start-up warnings filtered and ``MUJOCO_GL`` defaulted to egl."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    logging.getLogger("robosuite_logs").addFilter(lambda record: record.levelno >= logging.ERROR)
    import robosuite  # robosuite, for the Panda tasks only (slow to import)

    return robosuite
