"""``handover_item_easy``: "bring me the item" (RLBench2 ``bimanual_handover_item_easy``).

RLBench2's scene (``bimanual_handover_item_easy.py`` and its ``.ttm``, ``docs/tasks.md``): a block
0.04 x 0.04 x 0.08 m (0.128 kg) stands upright on the left arm's side of the table, 0.225 m from the
centre; RLBench2 turns its boundary plane by +/-22.5 deg and places it anywhere in the workspace while
the handover point stays fixed. Here the block's yaw is +/-22.5 deg about its own centre and its position
is shifted over ``scene.TASK_SHIFT``. Expert: the left arm grasps the block's upper half from above,
lifts it 0.30 m and presents it at the table centre, 0.31 m above the table; the right arm waits near
the centre, gripper open and pointing toward the left arm (along -x), moves in, closes on the block's
lower half; the left arm opens and retreats 0.12 m up. Seven keyframes.

Success (all three, as RLBench2): the block is in the right gripper (its grip site, between the
fingertips, lies inside the block grown by 5 mm: RLBench2's attach sensor), not in the left gripper, and
its centre is at least 0.048 m above the table top (RLBench2's z >= 0.80 over a 0.752 table, 0.9 cm above
its rest).

Phases: ``grasped_by_left`` (both left fingers on the block), ``lifted_by_left`` (so, and the block
0.05 m above the table), ``held_by_both`` (both grippers' fingers on it), ``released_by_left`` (the right
gripper holds it, the left touches it no more), ``held_at_height`` (success).

Deviations from RLBench2: the left gripper presents the block pointing down (RLBench2: horizontal,
toward the right arm), so the right arm can take its lower half from the side without the two hands
meeting; grasps hold by friction (RLBench2 attaches a grasped object to the gripper).
"""

from __future__ import annotations

from collections.abc import Iterator

import mujoco
import numpy as np

from kstar import scene
from kstar.sim.env import BimanualTaskEnv
from kstar.sim.executor import ArmCommand
from kstar.sim.poses import TaskFrame, rot_z, tool_quat, yaw_quat
from kstar.sim.tasks import register_task

HALF = np.array([0.02, 0.02, 0.04])
MASS = 0.128
ITEM_AT = np.array([-0.225, 0.0])  # RLBench2's boundary at (0, 0.225): the left arm's side
MAX_YAW = np.pi / 8
LIFTED = 0.048  # item centre above the table top (RLBench2: z >= 0.80, table 0.752)
SENSOR_MARGIN = 0.005
PRESENT = np.array([0.0, 0.0, scene.TABLE_TOP_Z + 0.31])  # left tool tip at the handover
DOWN_Y = tool_quat((0, 0, -1), (0, 1, 0))
TOWARD_LEFT = tool_quat((-1, 0, 0), (0, -1, 0))


@register_task
class HandoverItemEasy(BimanualTaskEnv):
    task_name = "handover_item_easy"
    instructions = ("bring me the item", "hand over the object")  # PerAct2 uses [0]
    object_names = ("item",)

    def _make_objects(self):
        from robosuite.models.objects import BoxObject  # robosuite, for the Panda tasks only (slow to import)

        self.item = BoxObject(
            name="item",
            size=HALF,
            density=MASS / np.prod(2 * HALF),
            friction=(1.2, 0.005, 0.0001),
            rgba=(0.2, 0.7, 0.3, 1),
        )
        return [self.item]

    def _setup_references(self):
        super()._setup_references()
        m = self.mj_model
        self.item_geoms = {m.geom(g).id for g in self.item.contact_geoms}
        self.left_gripper_geoms = {m.geom(g).id for g in self.robots[0].gripper["right"].contact_geoms}

    def _place_objects(self, rng):
        frame = TaskFrame.sample(rng, MAX_YAW)
        self.set_free_pose(
            self.item,
            np.array([*(ITEM_AT + frame.shift[:2]), scene.TABLE_TOP_Z + HALF[2]]),
            yaw_quat(frame.yaw),
        )

    def _item_touches(self, geoms: set[int]) -> bool:
        d = self.mj_data
        for c in d.contact[: d.ncon]:
            if (c.geom1 in self.item_geoms and c.geom2 in geoms) or (c.geom2 in self.item_geoms and c.geom1 in geoms):
                return True
        return False

    phases = ("grasped_by_left", "lifted_by_left", "held_by_both", "released_by_left", "held_at_height")

    def phase_checks(self) -> list[bool]:
        left, right = self.held_by(0, self.item_geoms), self.held_by(1, self.item_geoms)
        lifted = self.object_poses()["item"][2] - HALF[2] > scene.TABLE_TOP_Z + 0.05
        released = right and not self._item_touches(self.left_gripper_geoms)
        return [left, left and lifted, left and right, released, self.success()]

    def in_gripper(self, arm: int) -> bool:
        """Whether ``arm``'s grip site is inside the block grown by :data:`SENSOR_MARGIN` (RLBench2's attach sensor)."""
        item = self.object_poses()["item"]
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, item[3:])
        local = mat.reshape(3, 3).T @ (self.mj_data.site_xpos[self.grip_sites[arm]] - item[:3])
        return bool(np.all(np.abs(local) <= HALF + SENSOR_MARGIN))

    def success(self) -> bool:
        lifted = self.object_poses()["item"][2] >= scene.TABLE_TOP_Z + LIFTED
        return bool(lifted and self.in_gripper(1) and not self.in_gripper(0))

    def expert(self) -> Iterator[list[ArmCommand]]:
        item = self.object_poses()["item"]
        pos = item[:3]
        # close along the block's face axis nearest to the left gripper's (world y), at most 45 deg away
        w, z = item[3], item[6]
        yaw = 2 * np.arctan2(z, w)
        yaw = (yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4
        grasp_q = tool_quat((0, 0, -1), rot_z(yaw) @ np.array([0, 1, 0]))
        grasp = pos + np.array([0, 0, HALF[2] - 0.025])  # fingers on the upper half
        wait = PRESENT + np.array([0.20, 0, -0.045])
        take = PRESENT + np.array([0.0, 0, -0.045])
        right_wait = ArmCommand(wait, TOWARD_LEFT, True)
        yield [ArmCommand(grasp + [0, 0, 0.10], grasp_q, True), right_wait]
        yield [ArmCommand(grasp, grasp_q, False), right_wait]
        yield [ArmCommand(grasp + [0, 0, 0.30], grasp_q, False), right_wait]
        yield [ArmCommand(PRESENT, DOWN_Y, False), right_wait]
        yield [ArmCommand(PRESENT, DOWN_Y, False), ArmCommand(take, TOWARD_LEFT, False)]
        yield [ArmCommand(PRESENT, DOWN_Y, True), ArmCommand(take, TOWARD_LEFT, False)]
        yield [ArmCommand(PRESENT + [0, 0, 0.12], DOWN_Y, True), ArmCommand(take, TOWARD_LEFT, False)]
