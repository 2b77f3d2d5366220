"""``aloha_transfer_cube``: gym-aloha's ``AlohaTransferCube-v0`` (ACT's simulated transfer task).

A 4 cm red cube (50 g) lies on the table at x in [0, 0.2], y in [0.4, 0.6] (gym-aloha's sampler,
right arm's half). The right arm picks it from above and lifts it to a meeting point in the middle;
the left arm grasps the part of the cube that sticks out of the right gripper; the right arm lets go
and backs off.

Success (gym-aloha, reward 4): the cube touches the left arm's left finger and not the table.

Phases (gym-aloha's reward stages 1-4): ``touched_by_right``, ``lifted_by_right``,
``touched_by_left`` (the attempted transfer), ``transferred`` (success).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from kstar.sim.aloha import AlohaTaskEnv
from kstar.sim.executor import ArmCommand
from kstar.sim.poses import tool_quat
from kstar.sim.tasks import register_task

#: right arm: approach pitched 60 deg down toward -x, fingers closing along y (as at its start pose)
APPROACH_RIGHT = np.array([-np.cos(np.pi / 3), 0.0, -np.sin(np.pi / 3)])
PICK = tool_quat(APPROACH_RIGHT, (0.0, -1.0, 0.0))
#: the left arm reaches in along +x with its fingers closing along z (top and bottom faces)
MEET_LEFT = tool_quat((1.0, 0.0, 0.0), (0.0, 0.0, 1.0))
MEET = np.array([0.0, 0.5, 0.25])  # the right tool tip at the hand-over
#: the ViperX finger pads span 0 to 5 cm ahead of kstar's tool tip: how far ahead an object sits
PICK_DEPTH = 0.02
LEFT_DEPTH = 0.045
#: the pads sit 1 cm to one side of the tool tip (tool -y): centre them on the cube, clear of the right fingers
PAD_OFFSET = 0.01


@register_task
class AlohaTransferCube(AlohaTaskEnv):
    task_name = "aloha_transfer_cube"
    phases = ("touched_by_right", "lifted_by_right", "touched_by_left", "transferred")
    instructions = ("pick up the red cube with the right arm and hand it over to the left arm",)
    object_names = ("cube",)
    object_body_names = {"cube": "box"}
    xml = "bimanual_viperx_transfer_cube.xml"
    gym_task = "TransferCubeTask"

    def sample_scene(self, seed: int) -> np.ndarray:
        from gym_aloha.utils import sample_box_pose  # gym-aloha's stack, for the ALOHA tasks only

        return sample_box_pose(seed)

    def expert(self) -> Iterator[list[ArmCommand]]:
        home = self.tool_poses()[0]
        left = ArmCommand(home[:3], home[3:], True)
        cube = self.object_poses()["cube"][:3]
        grasp = cube - PICK_DEPTH * APPROACH_RIGHT
        yield [left, ArmCommand(grasp + np.array([0.0, 0.0, 0.08]), PICK, True)]  # above the cube
        yield [left, ArmCommand(grasp, PICK, True)]  # down
        yield [left, ArmCommand(grasp, PICK, False)]  # grasp
        right = ArmCommand(MEET, PICK, False)
        cube = MEET + PICK_DEPTH * APPROACH_RIGHT
        yield [ArmCommand(cube + np.array([-0.15, 0.0, 0.0]), MEET_LEFT, True), right]  # lift; left waits beside
        cube = self.object_poses()["cube"][:3]
        reach = cube + np.array([-LEFT_DEPTH, -PAD_OFFSET, 0.0])
        yield [ArmCommand(reach, MEET_LEFT, True), right]  # left reaches in
        yield [ArmCommand(reach, MEET_LEFT, False), right]  # left grasps
        yield [ArmCommand(reach, MEET_LEFT, False), ArmCommand(MEET, PICK, True)]  # right lets go
        yield [ArmCommand(reach, MEET_LEFT, False), ArmCommand(MEET - 0.08 * APPROACH_RIGHT, PICK, True)]  # backs off
