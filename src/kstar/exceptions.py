"""Every error kstar raises on bad user input, in one place.

Each message says what is wrong and how to fix it, on one line. The command line prints
``error: <message>`` and exits with status 2 for any :class:`KStarError`; anything else is a bug
and keeps its traceback.
"""

from __future__ import annotations


class KStarError(Exception):
    """Base class of every user-facing kstar error."""


class UnknownRobotError(KStarError, KeyError):
    """A robot name that is neither built in nor a description file."""

    def __init__(self, name: str, known: list[str]):
        super().__init__(
            f"unknown robot {name!r}; known robots: {', '.join(known)} (or pass a .json/.toml robot description file)"
        )

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class RobotDescriptionError(KStarError, ValueError):
    """A robot description (URDF/MJCF + arms) that cannot be turned into a bimanual robot."""


class JointMismatchError(RobotDescriptionError):
    """Joint names or counts that do not match what the caller or the data expects."""


class ShapeError(KStarError, ValueError):
    """A tensor or array whose shape does not match the interface."""


class DatasetError(KStarError, ValueError):
    """An episode store that is missing, foreign, truncated, newer, or of another task or robot."""


class CheckpointError(KStarError, ValueError):
    """A training run or checkpoint that is missing, corrupt, or for another task or robot."""


class UnknownTaskError(KStarError, KeyError):
    """A task name that is not registered."""

    def __init__(self, name: str, known):
        super().__init__(f"unknown task {name!r}; known tasks: {', '.join(known)}")

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class InvalidTarget(KStarError, ValueError):
    """A target pose that must not reach the simulator (NaN, infinite, non-unit quaternion)."""


class SimulationUnstable(KStarError):
    """The physics blew up (NaN state or a MuJoCo warning); the episode ends as a failure."""


class OutputError(KStarError, OSError):
    """An output folder that cannot be created or written."""


class TrainingDiverged(KStarError):
    """The loss became NaN or infinite."""


class BusyError(KStarError):
    """An output directory (a run, an episode store) that another live process is writing."""
