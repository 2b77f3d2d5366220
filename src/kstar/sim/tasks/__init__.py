"""The task registry: ``make_env(task, ...)`` builds a task by name.

The five RLBench2 tasks (two Pandas, robosuite) and the two gym-aloha tasks (ALOHA, 12 joints).
"""

from __future__ import annotations

from kstar.exceptions import KStarError, UnknownTaskError

__all__ = ["UnknownTaskError"]  # defined with every other user error in kstar.exceptions


def _registry() -> dict:
    from kstar.sim.tasks.aloha_insertion import AlohaInsertion
    from kstar.sim.tasks.aloha_transfer_cube import AlohaTransferCube
    from kstar.sim.tasks.handover_item_easy import HandoverItemEasy
    from kstar.sim.tasks.lift_ball import LiftBall
    from kstar.sim.tasks.pick_laptop import PickLaptop
    from kstar.sim.tasks.push_box import PushBox
    from kstar.sim.tasks.sweep_dustpan import SweepDustpan

    return {
        cls.task_name: cls
        for cls in (PushBox, LiftBall, HandoverItemEasy, PickLaptop, SweepDustpan, AlohaTransferCube, AlohaInsertion)
    }


RLBENCH2_TASKS = ("push_box", "lift_ball", "handover_item_easy", "pick_laptop", "sweep_dustpan")
ALOHA_TASKS = ("aloha_transfer_cube", "aloha_insertion")
TASK_NAMES = RLBENCH2_TASKS + ALOHA_TASKS


def task_class(name: str):
    reg = _registry()
    if name not in reg:
        raise UnknownTaskError(name, [t for t in TASK_NAMES if t in reg])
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


def make_env(task: str, seed: int = 0, image_size: int = 128, **kwargs):
    """The environment of ``task`` reset to the scene of ``seed``."""
    env = task_class(task)(seed=seed, image_size=image_size, **kwargs)
    env.reset(seed)
    return env
