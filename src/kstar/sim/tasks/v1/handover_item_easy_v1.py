"""``handover_item_easy_v1``: ``handover_item_easy`` as tables v1 measured it (the default follows RLBench2).

v1: "hand over the object" (RLBench2 ``bimanual_handover_item_easy``).

A block 0.04 x 0.04 x 0.08 m (0.128 kg) stands upright on the left arm's half of the table, at
(-0.22, 0.05) in the task frame; variation: a yaw of +/-22.5 deg about the table centre (the block
turns with it) plus +/-2 cm. Expert: the left arm grasps the block's upper half from above, lifts it
0.30 m and presents it at the table centre, 0.31 m above the table; the right arm waits near the
centre, gripper open and pointing toward the left arm (along -x), moves in, closes on the block's
lower half; the left arm opens and retreats 0.12 m up. Seven keyframes.

Success (all three, as RLBench2): the block touches both fingers of the right gripper, touches no
part of the left gripper, and is more than 0.05 m above the table top.

Phases: ``grasped_by_left`` (both left fingers on the block), ``lifted_by_left`` (so, and the block
0.05 m above the table), ``held_by_both`` (both grippers' fingers on it), ``released_by_left`` (the right
gripper holds it, the left touches it no more), ``held_at_height`` (success).

Deviation from RLBench2: the left gripper presents the block pointing down (not toward the right
arm), so the right arm can take its lower half from the side without the two hands meeting.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from kstar import scene
from kstar.sim.env import BimanualTaskEnv
from kstar.sim.executor import ArmCommand
from kstar.sim.poses import TaskFrame, rot_z, tool_quat, yaw_quat
from kstar.sim.tasks import register_task

HALF = np.array([0.02, 0.02, 0.04])
MASS = 0.128
PRESENT = np.array([0.0, 0.0, scene.TABLE_TOP_Z + 0.31])  # left tool tip at the handover
DOWN_Y = tool_quat((0, 0, -1), (0, 1, 0))
TOWARD_LEFT = tool_quat((-1, 0, 0), (0, -1, 0))


@register_task
class HandoverItemEasyV1(BimanualTaskEnv):
    task_name = "handover_item_easy_v1"
    instructions = ("hand over the object", "bring me the item")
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
        right = self.robots[1].gripper["right"]
        self.right_fingers = [{m.geom(g).id for g in right.important_geoms[k]} for k in ("left_finger", "right_finger")]
        self.left_gripper_geoms = {m.geom(g).id for g in self.robots[0].gripper["right"].contact_geoms}

    def _place_objects(self, rng):
        frame = TaskFrame(rng.uniform(-np.pi / 8, np.pi / 8), rng.uniform(-0.02, 0.02, size=2))
        self.item_yaw = frame.yaw
        self.set_free_pose(
            self.item,
            frame.point((-0.22, 0.05, 0)) + np.array([0, 0, scene.TABLE_TOP_Z + HALF[2]]),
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

    def success(self) -> bool:
        lifted = self.object_poses()["item"][2] - HALF[2] > scene.TABLE_TOP_Z + 0.05
        held = all(self._item_touches(f) for f in self.right_fingers)
        return bool(lifted and held and not self._item_touches(self.left_gripper_geoms))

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
