"""The task registry: ``make_env(task, ...)`` builds one of the five RLBench2 tasks by name."""

from __future__ import annotations

from kstar.exceptions import KStarError


class UnknownTaskError(KStarError, KeyError):
    def __init__(self, name: str, known):
        super().__init__(f"unknown task {name!r}; known tasks: {', '.join(known)}")

    def __str__(self) -> str:
        return str(self.args[0])


def _registry() -> dict:
    from kstar.sim.tasks.handover_item_easy import HandoverItemEasy
    from kstar.sim.tasks.lift_ball import LiftBall
    from kstar.sim.tasks.pick_laptop import PickLaptop
    from kstar.sim.tasks.push_box import PushBox
    from kstar.sim.tasks.sweep_dustpan import SweepDustpan

    return {cls.task_name: cls for cls in (PushBox, LiftBall, HandoverItemEasy, PickLaptop, SweepDustpan)}


TASK_NAMES = ("push_box", "lift_ball", "handover_item_easy", "pick_laptop", "sweep_dustpan")


def task_class(name: str):
    reg = _registry()
    if name not in reg:
        raise UnknownTaskError(name, [t for t in TASK_NAMES if t in reg])
    return reg[name]


def make_env(task: str, seed: int = 0, image_size: int = 128, **kwargs):
    """The robosuite environment of ``task`` reset to the scene of ``seed``."""
    env = task_class(task)(seed=seed, image_size=image_size, **kwargs)
    env.reset(seed)
    return env
