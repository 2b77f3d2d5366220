"""The task registry: ``make_env(task, ...)`` builds a task by name.

The five RLBench2 tasks (two Pandas, robosuite), their tables-v1 versions (``v1/``, named
``<task>_v1``) and the two gym-aloha tasks (ALOHA, 12 joints), one module each; a new task is a new
module here whose class carries :func:`register_task`.
"""

from __future__ import annotations

import functools
import importlib
import pkgutil

from kstar.exceptions import KStarError, UnknownTaskError
from kstar.scene import IMAGE_SIZE

# UnknownTaskError is defined with every other user error in kstar.exceptions
__all__ = ["UnknownTaskError", "make_env", "register_task", "task_class"]


_REGISTRY: dict[str, type] = {}


def register_task(cls: type) -> type:
    """Class decorator: make a task class (with ``task_name`` and ``robot_name``) known by its name.

    A task is one module in this package that defines its class under this decorator; every module
    here is imported on the first lookup. Code outside the package registers its own tasks the same
    way, before the first ``make_env``.
    """
    name = getattr(cls, "task_name", None)
    if not name or not getattr(cls, "robot_name", None):
        raise KStarError(f"task class {cls.__name__} needs the class attributes task_name and robot_name")
    old = _REGISTRY.get(name, cls)
    if (old.__module__, old.__qualname__) != (cls.__module__, cls.__qualname__):  # a reload replaces itself
        raise KStarError(f"task {name!r} is registered twice ({old.__qualname__} and {cls.__qualname__})")
    _REGISTRY[name] = cls
    return cls


@functools.cache
def _import_task_modules() -> None:
    """Import every module of this package once (robosuite and gym-aloha load here, not at import)."""
    for module in pkgutil.walk_packages(__path__, prefix=f"{__name__}."):
        importlib.import_module(module.name)


def _registry() -> dict[str, type]:
    _import_task_modules()
    return _REGISTRY


RLBENCH2_TASKS = ("push_box", "lift_ball", "handover_item_easy", "pick_laptop", "sweep_dustpan")
#: the same five tasks as tables v1 measured them (``tasks/v1``)
RLBENCH2_TASKS_V1 = tuple(f"{t}_v1" for t in RLBENCH2_TASKS)
ALOHA_TASKS = ("aloha_transfer_cube", "aloha_insertion")
TASK_NAMES = RLBENCH2_TASKS + ALOHA_TASKS


def task_class(name: str):
    reg = _registry()
    if name not in reg:
        raise UnknownTaskError(name, [*[t for t in TASK_NAMES if t in reg], *sorted(set(reg) - set(TASK_NAMES))])
    return reg[name]


def task_robot(name: str) -> str:
    """The kstar robot a task runs on (``panda_pair`` or ``aloha``)."""
    return task_class(name).robot_name


def tasks_robot(names) -> str:
    """The one robot of several tasks; a clear error when they run on different robots."""
    robots = sorted({task_robot(n) for n in names})
    if len(robots) != 1:
        raise KStarError(
            f"tasks {', '.join(names)} run on different robots ({', '.join(robots)}); train one robot at a time"
        )
    return robots[0]


def make_env(task: str, seed: int = 0, image_size: int = IMAGE_SIZE, **kwargs):
    """The environment of ``task`` reset to the scene of ``seed``."""
    env = task_class(task)(seed=seed, image_size=image_size, **kwargs)
    env.reset(seed)
    return env
