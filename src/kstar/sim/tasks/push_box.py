"""``push_box``: "push the box to the red area" (RLBench2 ``bimanual_push_box``).

RLBench2's scene, read from ``bimanual_push_box.py`` and its ``.ttm`` (``docs/tasks.md``): a box
0.384 x 0.192 x 0.128 m, long side along the task frame's x, starts at (-0.0075, -0.2195); a red area
0.333 x 0.198 m lies at (0.013, 0.296), 0.52 m to its +y side, with a 0.10 x 0.10 m success sensor under
its centre. The whole task turns by a yaw of +/-10 deg and is placed anywhere in the workspace
(:func:`TaskFrame.sample`, ``scene.TASK_SHIFT``). Expert: each arm lowers its open, downward-pointing
gripper behind the box's -y face near its own end, then both push it 0.57 m toward the target.

Success (RLBench2's sensor): any part of the box's footprint overlaps the 0.10 x 0.10 m square at the
target centre, the box still on the table.

Phases: ``touched`` (a gripper touches the box), ``pushed_halfway`` (the box has covered half the way
to the target), ``at_target`` (success).

Deviations from RLBench2, each the nearest two Pandas in MuJoCo allow:
- **mass** :data:`MASS` (RLBench2: 50 kg). Under robosuite's joint-position PD (kp 150) two Pandas
  cannot slide 50 kg (about 300 N of friction). :data:`MASS` is the heaviest of 1.5, 5, 7, 8.5 and 10 kg
  that the expert's two arms push to the target (20 scenes each: 20, 20, 9, 4, 1 successes).
- **direction**: the task frame's x is kstar's arm axis, so the push runs across it, as the numbers are
  written. RLBench2 pushes along its arm-to-arm axis; with two facing Pandas 1.3 m apart the left arm
  would have to reach the box's far face about 0.98 m from its base (a Panda reaches 0.855 m).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from kstar import scene
from kstar.sim.env import BimanualTaskEnv
from kstar.sim.executor import ArmCommand
from kstar.sim.poses import TaskFrame, rects_overlap, tool_quat, yaw_of, yaw_quat
from kstar.sim.tasks import register_task

HALF = np.array([0.192, 0.096, 0.064])
MASS = 5.0
FRICTION = 0.6
BOX_START = np.array([-0.0075, -0.2195, 0.0])
TARGET = np.array([0.013, 0.296, 0.0])
TARGET_HALF = np.array([0.1665, 0.099])  # the red area
SENSOR_HALF = np.array([0.05, 0.05])  # RLBench2's success sensor under the area's centre
MAX_YAW = np.pi / 18
PUSH = 0.57


@register_task
class PushBox(BimanualTaskEnv):
    task_name = "push_box"
    instructions = ("push the box to the red area",)
    object_names = ("box",)
    phases = ("touched", "pushed_halfway", "at_target")

    def _make_objects(self):
        from robosuite.models.objects import BoxObject  # robosuite, for the Panda tasks only (slow to import)

        self.box = BoxObject(
            name="box",
            size=HALF,
            density=MASS / np.prod(2 * HALF),
            friction=(FRICTION, 0.005, 0.0001),
            rgba=(0.3, 0.4, 0.8, 1),
        )
        self.target_geom = BoxObject(
            name="target", size=[*TARGET_HALF, 0.001], rgba=(0.9, 0.1, 0.1, 1), obj_type="visual", joints=None
        )
        return [self.box, self.target_geom]

    def _place_objects(self, rng):
        self.frame = TaskFrame.sample(rng, MAX_YAW)
        z = scene.TABLE_TOP_Z
        self.box_start = self.frame.point(BOX_START) + np.array([0, 0, z + HALF[2]])
        self.target = self.frame.point(TARGET) + np.array([0, 0, z])
        self.set_free_pose(self.box, self.box_start, yaw_quat(self.frame.yaw))
        body = self.mj_model.body(self.target_geom.root_body).id
        self.mj_model.body_pos[body] = self.target + np.array([0, 0, 0.001])
        self.mj_model.body_quat[body] = yaw_quat(self.frame.yaw)

    def success(self) -> bool:
        box = self.object_poses()["box"]
        on_table = box[2] - HALF[2] < scene.TABLE_TOP_Z + 0.01  # the sensor is 1 cm tall
        return bool(
            on_table and rects_overlap(box[:2], HALF[:2], yaw_of(box[3:]), self.target, SENSOR_HALF, self.frame.yaw)
        )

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
        push = float(np.dot(self.target[:2] - box[:2], f.vector((0, 1, 0))[:2]))

        def both(dy: float, dz: float) -> list[ArmCommand]:
            return [
                ArmCommand(box + f.vector((sx * 0.14, behind + dy, 0)) + np.array([0, 0, dz - HALF[2]]), q, True)
                for sx, q in zip((-1, 1), quats, strict=True)
            ]

        yield both(0.0, 0.20)  # above the -y face
        yield both(0.0, 0.05)  # lowered behind it
        yield both(push + 0.05, 0.05)  # push until the box's centre passes the target's
