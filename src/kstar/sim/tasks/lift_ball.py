"""``lift_ball``: "lift the ball" (RLBench2 ``bimanual_lift_ball``).

RLBench2's scene (``bimanual_lift_ball.py`` and its ``.ttm``, ``docs/tasks.md``): a ball 0.30 m across,
1 kg, rests 5 cm toward the right arm and 2.5 cm across from the task base; the task turns by a yaw of
+/-22.5 deg about its base and is placed anywhere in the workspace (:func:`TaskFrame.sample`). Both
arms, grippers open and pointing down, press the ball from opposite sides along the arm axis and lift
it: pre-contact 0.15 m out from its surface, contact, press 0.03 m in, lift 0.25 m. No grasp: the ball
is squeezed between the finger faces.

Success (RLBench2): the ball's centre at least 0.05 m above its resting height.

Phases: ``touched_by_both`` (the ball touches both grippers), ``lifted`` (success).

Deviations from RLBench2: the tools point down (RLBench2's expert tilts them about 40 deg below the
horizontal); the friction of ball and fingers is :data:`FRICTION` (MuJoCo's default is 1; RLBench2
does not set one).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from kstar import scene
from kstar.sim.env import BimanualTaskEnv
from kstar.sim.executor import ArmCommand
from kstar.sim.poses import TaskFrame, tool_quat
from kstar.sim.tasks import register_task

RADIUS = 0.15
MASS = 1.0
FRICTION = 1.0
BALL_AT = (0.05, -0.025, 0.0)  # task frame: 5 cm toward the right arm (+x), as RLBench2's (-0.025, -0.05)
MAX_YAW = np.pi / 8
DOWN_LEFT = tool_quat((0, 0, -1), (0, 1, 0))
DOWN_RIGHT = tool_quat((0, 0, -1), (0, -1, 0))


@register_task
class LiftBall(BimanualTaskEnv):
    task_name = "lift_ball"
    instructions = ("lift the ball",)
    object_names = ("ball",)
    phases = ("touched_by_both", "lifted")

    def _make_objects(self):
        from robosuite.models.objects import BallObject  # robosuite, for the Panda tasks only (slow to import)

        density = MASS / (4 / 3 * np.pi * RADIUS**3)
        self.ball = BallObject(
            name="ball", size=[RADIUS], density=density, friction=(FRICTION, 0.005, 0.0001), rgba=(0.85, 0.2, 0.2, 1)
        )
        return [self.ball]

    def _place_objects(self, rng):
        self.frame = TaskFrame.sample(rng, MAX_YAW)
        self.rest_pos = self.frame.point(BALL_AT) + np.array([0, 0, scene.TABLE_TOP_Z + RADIUS])
        self.set_free_pose(self.ball, self.rest_pos)

    def success(self) -> bool:
        return bool(self.object_poses()["ball"][2] >= self.rest_pos[2] + 0.05)

    def phase_checks(self) -> list[bool]:
        ball = self.body_geoms("ball_main")
        return [all(self.touching(g, ball) for g in self.gripper_geoms), self.success()]

    def expert(self) -> Iterator[list[ArmCommand]]:
        ball = self.object_poses()["ball"][:3]

        def both(dx: float, dz: float = 0.0) -> list[ArmCommand]:
            return [
                ArmCommand(ball + np.array([-dx, 0, dz]), DOWN_LEFT, True),
                ArmCommand(ball + np.array([dx, 0, dz]), DOWN_RIGHT, True),
            ]

        yield both(RADIUS + 0.15, 0.0)  # pre-contact, 0.15 out from the surface
        yield both(RADIUS + 0.012)  # contact (finger half-thickness)
        yield both(RADIUS - 0.03)  # press
        yield both(RADIUS - 0.03, 0.25)  # lift
