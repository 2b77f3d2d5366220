"""``aloha_insertion``: gym-aloha's ``AlohaInsertion-v0`` (ACT's simulated insertion task).

A red peg (12 x 2 x 2 cm) lies at x in [0.1, 0.2] and a blue socket (a 12 cm square tube with a pin in
its middle) at x in [-0.2, -0.1], both at y in [0.4, 0.6] (gym-aloha's sampler). The right arm picks
the peg by its outer end, the left arm the socket by its outer end, both lift them to face each other
in mid-air, and the right arm aligns the peg with the socket's axis (from the poses it measures) and
pushes it in until it touches the pin.

Success (gym-aloha, reward 4): the peg touches the pin inside the socket.

Phases (gym-aloha's reward stages 1-4): ``both_touched`` (each gripper on its object), ``both_grasped``
(and neither object on the table), ``peg_touches_socket``, ``inserted`` (success).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from kstar.robots.transforms import pose_matrix
from kstar.sim.aloha import AlohaTaskEnv
from kstar.sim.executor import ArmCommand
from kstar.sim.mujoco_task import pose7
from kstar.sim.poses import tool_quat
from kstar.sim.tasks import register_task

#: each arm approaches pitched 60 deg down toward the middle, fingers closing along y
APPROACH = (
    np.array([np.cos(np.pi / 3), 0.0, -np.sin(np.pi / 3)]),
    np.array([-np.cos(np.pi / 3), 0.0, -np.sin(np.pi / 3)]),
)
PICK = (tool_quat(APPROACH[0], (0.0, 1.0, 0.0)), tool_quat(APPROACH[1], (0.0, -1.0, 0.0)))
GRASP_DEPTH = 0.02  # the object sits this far ahead of the tool tip (the pads span 0 to 5 cm)
GRIP_OFFSET = 0.03  # grasp each object this far from its centre, at its outer end
HALF_LENGTH = 0.06  # peg and socket
MEET = (np.array([-0.12, 0.5, 0.22]), np.array([0.12, 0.5, 0.22]))  # where the objects meet
STANDOFF = 0.03  # peg tip before the socket's opening while aligning
PUSH = 0.035  # then this far into the socket (the pin starts 0.02 in)


def _matrix(pose: np.ndarray) -> np.ndarray:
    return pose_matrix(pose[:3], pose[3:])


@register_task
class AlohaInsertion(AlohaTaskEnv):
    task_name = "aloha_insertion"
    phases = ("both_touched", "both_grasped", "peg_touches_socket", "inserted")
    instructions = ("pick up the peg and the socket and insert the peg into the socket",)
    object_names = ("peg", "socket")
    object_body_names = {"peg": "peg", "socket": "socket"}
    xml = "bimanual_viperx_insertion.xml"
    gym_task = "InsertionTask"

    def sample_scene(self, seed: int) -> np.ndarray:
        from gym_aloha.utils import sample_insertion_pose  # gym-aloha's stack, for the ALOHA tasks only

        return np.concatenate(sample_insertion_pose(seed))

    def _tool_for_peg(self, peg_target: np.ndarray) -> ArmCommand:
        """Right tool pose that puts the peg at ``peg_target`` (4x4), keeping the grasp as it is now."""
        tool, peg = _matrix(self.tool_poses()[1]), _matrix(self.object_poses()["peg"])
        target = peg_target @ np.linalg.inv(peg) @ tool
        return ArmCommand.from_vector(np.append(pose7(target[:3, 3], target[:3, :3]), 0.0))

    def _peg_at(self, depth: float) -> np.ndarray:
        """Peg pose (4x4) on the socket's axis with its tip ``depth`` inside the socket's opening."""
        socket = _matrix(self.object_poses()["socket"])
        peg = np.eye(4)
        peg[:3, :3] = socket[:3, :3]
        peg[:3, 3] = socket[:3, 3] + socket[:3, 0] * (2 * HALF_LENGTH - depth)
        return peg

    def expert(self) -> Iterator[list[ArmCommand]]:
        poses = self.object_poses()
        grasp = [
            poses["socket"][:3] + np.array([-GRIP_OFFSET, 0.0, 0.0]) - GRASP_DEPTH * APPROACH[0],
            poses["peg"][:3] + np.array([GRIP_OFFSET, 0.0, 0.0]) - GRASP_DEPTH * APPROACH[1],
        ]
        up = np.array([0.0, 0.0, 0.08])
        yield [ArmCommand(grasp[a] + up, PICK[a], True) for a in range(2)]  # above the objects
        yield [ArmCommand(grasp[a], PICK[a], True) for a in range(2)]  # down
        yield [ArmCommand(grasp[a], PICK[a], False) for a in range(2)]  # grasp
        yield [ArmCommand(MEET[a], PICK[a], False) for a in range(2)]  # lift to face each other
        left = ArmCommand(MEET[0], PICK[0], False)
        yield [left, self._tool_for_peg(self._peg_at(-STANDOFF))]  # peg on the socket's axis
        yield [left, self._tool_for_peg(self._peg_at(-STANDOFF))]  # corrected from what it measures
        yield [left, self._tool_for_peg(self._peg_at(PUSH))]  # push it in
