"""``push_box_v1``: ``push_box`` as tables v1 measured it (the default ``push_box`` follows RLBench2).

v1: "push the box to the red area" (RLBench2 ``bimanual_push_box``).

A box 0.384 x 0.192 x 0.128 m (long side along the arm axis x, 1.5 kg) starts at (0, -0.22) in the
task frame; a red target area 0.20 x 0.33 m lies 0.52 m to its +y side. Variation: yaw of +/-10 deg
about the table centre (box and target together) and a jitter of +/-2 cm. Expert: each arm lowers its
open, downward-pointing gripper behind the box's -y face near its own end, then both push 0.57 m
toward the target together.

Success: the box centre within 5 cm of the target centre in x and in y.

Phases: ``touched`` (a gripper touches the box), ``pushed_halfway`` (the box has covered half the way
to the target), ``at_target`` (success).

Deviations from RLBench2: 1.5 kg instead of 50 kg (robosuite's Panda under joint control cannot move
50 kg; with two arms the push is still needed to keep the box from turning).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from kstar import scene
from kstar.sim.env import BimanualTaskEnv
from kstar.sim.executor import ArmCommand
from kstar.sim.poses import TaskFrame, rot_z, tool_quat, yaw_quat
from kstar.sim.tasks import register_task

HALF = np.array([0.192, 0.096, 0.064])
MASS = 1.5
BOX_START = np.array([0.0, -0.22, 0.0])
TARGET = np.array([0.0, 0.30, 0.0])
PUSH = 0.55


@register_task
class PushBoxV1(BimanualTaskEnv):
    task_name = "push_box_v1"
    instructions = ("push the box to the red area",)
    object_names = ("box",)
    phases = ("touched", "pushed_halfway", "at_target")

    def _make_objects(self):
        from robosuite.models.objects import BoxObject  # robosuite, for the Panda tasks only (slow to import)

        self.box = BoxObject(
            name="box",
            size=HALF,
            density=MASS / np.prod(2 * HALF),
            friction=(0.6, 0.005, 0.0001),
            rgba=(0.3, 0.4, 0.8, 1),
        )
        self.target_geom = BoxObject(
            name="target", size=[0.10, 0.165, 0.001], rgba=(0.9, 0.1, 0.1, 1), obj_type="visual", joints=None
        )
        return [self.box, self.target_geom]

    def _place_objects(self, rng):
        self.frame = TaskFrame(rng.uniform(-np.pi / 18, np.pi / 18), rng.uniform(-0.02, 0.02, size=2))
        z = scene.TABLE_TOP_Z
        self.box_start = self.frame.point(BOX_START) + np.array([0, 0, z + HALF[2]])
        self.target = self.frame.point(TARGET) + np.array([0, 0, z])
        self.set_free_pose(self.box, self.box_start, yaw_quat(self.frame.yaw))
        body = self.mj_model.body(self.target_geom.root_body).id
        self.mj_model.body_pos[body] = self.target + np.array([0, 0, 0.001])
        self.mj_model.body_quat[body] = yaw_quat(self.frame.yaw)

    def success(self) -> bool:
        box = self.object_poses()["box"][:3]
        d = rot_z(-self.frame.yaw) @ (box - self.target)
        return bool(abs(d[0]) < 0.05 and abs(d[1]) < 0.05)

    def phase_checks(self) -> list[bool]:
        box_geoms = self.body_geoms("box_main")
        box = self.object_poses()["box"][:3]
        way = self.target[:2] - self.box_start[:2]
        covered = float(np.dot(box[:2] - self.box_start[:2], way) / np.dot(way, way))
        return [any(self.touching(g, box_geoms) for g in self.gripper_geoms), covered >= 0.5, self.success()]

    def expert(self) -> Iterator[list[ArmCommand]]:
        f = self.frame
        # fingers side by side along the box's face (closing along x), so the hand clears its top
        quats = [tool_quat((0, 0, -1), f.vector((1, 0, 0))), tool_quat((0, 0, -1), f.vector((-1, 0, 0)))]
        box = self.object_poses()["box"][:3]
        behind = -HALF[1] - 0.04

        def both(dy: float, dz: float) -> list[ArmCommand]:
            return [
                ArmCommand(box + f.vector((sx * 0.14, behind + dy, 0)) + np.array([0, 0, dz - HALF[2]]), q, True)
                for sx, q in zip((-1, 1), quats, strict=True)
            ]

        yield both(0.0, 0.20)  # above the -y face
        yield both(0.0, 0.05)  # lowered behind it
        yield both(PUSH, 0.05)  # push to the target
