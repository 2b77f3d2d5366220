"""``pick_laptop_v1``: ``pick_laptop`` as tables v1 measured it (the default ``pick_laptop`` follows RLBench2).

v1: "pick up the laptop" (RLBench2 ``bimanual_pick_laptop``; the paper says notebook).

A fixed holder block 0.40 x 0.30 x 0.10 m stands at (-0.08, 0.05) in the task frame. On it lies a laptop:
a base 0.347 x 0.253 x 0.015 m (1.35 kg) flush with the holder's edges but for 2.7 cm on each x side,
and a lid 0.34 x 0.245 x 0.005 m on a passive hinge along the base's -y edge, open 104 deg. Variation:
a yaw of +/-15 deg about the table centre and +/-2 cm. Expert: the left arm closes its gripper, drops
beside the base's -x edge and pushes the laptop 0.06 m toward the right arm so its +x edge overhangs
the holder; the right arm approaches horizontally (pointing -x, fingers closing vertically), pinches
the overhanging edge and lifts it 0.27 m.

Success: the lid's centre at least 0.012 m above its starting height.

Phases: ``pushed`` (the laptop has moved 3 cm toward the right arm), ``pinched`` (both right fingers
on the laptop), ``lifted`` (success).

Deviations from RLBench2: the lid's hinge runs along the arm axis (the laptop is turned 90 deg), so
the pushing arm does not have to reach past the open lid; the holder is fixed to the table (RLBench2:
12 kg); yaw +/-15 deg (RLBench2 allows any) to stay where both arms reach.
"""

from __future__ import annotations

from collections.abc import Iterator

import mujoco
import numpy as np

from kstar import scene
from kstar.sim.env import BimanualTaskEnv
from kstar.sim.executor import ArmCommand
from kstar.sim.poses import TaskFrame, tool_quat, yaw_quat
from kstar.sim.tasks import register_task
from kstar.sim.xml_object import xml_object

HOLDER = np.array([0.20, 0.15, 0.05])  # half sizes
BASE = np.array([0.1735, 0.1265, 0.0075])
LID = np.array([0.17, 0.1225, 0.0025])
OPEN = np.deg2rad(104.0)
PUSH = 0.06
PINCH_TILT = 60.0  # degrees below horizontal of the right gripper's approach
HOLDER_AT = (-0.08, 0.05, 0.0)  # task frame: nearer the left arm, so the right arm has room to pinch

_LAPTOP = f"""<body name="object">
  <geom name="base" type="box" size="{BASE[0]} {BASE[1]} {BASE[2]}" mass="1.35" rgba="0.25 0.25 0.28 1"
        friction="0.4 0.005 0.0001" group="0"/>
  <body name="lid" pos="0 {-BASE[1]} {BASE[2]}" quat="{np.cos(OPEN / 2)} {np.sin(OPEN / 2)} 0 0">
    <joint name="hinge" type="hinge" axis="1 0 0" range="{-OPEN} 0" damping="0.05" limited="true"/>
    <geom name="lid" type="box" pos="0 {LID[1]} {LID[2]}" size="{LID[0]} {LID[1]} {LID[2]}" mass="0.3"
          rgba="0.35 0.35 0.4 1" group="0"/>
  </body>
</body>"""

_HOLDER = f"""<body name="object">
  <geom name="block" type="box" size="{HOLDER[0]} {HOLDER[1]} {HOLDER[2]}" rgba="0.55 0.4 0.25 1"
        friction="0.4 0.005 0.0001" group="0"/>
</body>"""


@register_task
class PickLaptopV1(BimanualTaskEnv):
    task_name = "pick_laptop_v1"
    instructions = ("pick up the laptop", "pick up the notebook")
    object_names = ("laptop", "lid")
    phases = ("pushed", "pinched", "lifted")

    def _make_objects(self):
        self.laptop = xml_object("laptop", _LAPTOP)
        self.holder = xml_object("holder", _HOLDER, free=False)
        return [self.laptop, self.holder]

    def _object_body(self, name: str) -> str:
        return {"laptop": "laptop_main", "lid": "laptop_lid"}[name]

    def _place_objects(self, rng):
        self.frame = f = TaskFrame(rng.uniform(-np.pi / 12, np.pi / 12), rng.uniform(-0.02, 0.02, size=2))
        top = scene.TABLE_TOP_Z + 2 * HOLDER[2]
        centre = f.point(HOLDER_AT)
        body = self.mj_model.body("holder_main").id
        self.mj_model.body_pos[body] = centre + np.array([0, 0, scene.TABLE_TOP_Z + HOLDER[2]])
        self.mj_model.body_quat[body] = yaw_quat(f.yaw)
        self.set_free_pose(self.laptop, centre + np.array([0, 0, top + BASE[2] + 0.0005]), yaw_quat(f.yaw))
        self.sim.data.set_joint_qpos(self.laptop.naming_prefix + "hinge", 0.0)
        self.holder_top = top
        self.laptop_start = centre[:2].copy()
        self._lid_geom = self.mj_model.geom("laptop_lid").id

        mujoco.mj_forward(self.mj_model, self.mj_data)
        self.lid_start_z = float(self.mj_data.geom_xpos[self._lid_geom][2])

    def success(self) -> bool:
        return bool(self.mj_data.geom_xpos[self._lid_geom][2] >= self.lid_start_z + 0.012)

    def phase_checks(self) -> list[bool]:
        moved = self.object_poses()["laptop"][:2] - self.laptop_start
        pushed = float(np.dot(moved, self.frame.vector((1, 0, 0))[:2])) >= 0.03
        return [pushed, self.held_by(1, self.body_geoms("laptop_main")), self.success()]

    def expert(self) -> Iterator[list[ArmCommand]]:
        f = self.frame
        laptop = self.object_poses()["laptop"][:3]
        z = self.holder_top + 0.012  # fingertips just clear of the holder's top
        push_q = tool_quat((0, 0, -1), f.vector((0, 1, 0)))
        t = np.deg2rad(PINCH_TILT)  # approach from +x and above; fingers close across the edge
        pinch_q = tool_quat(f.vector((-np.cos(t), 0, -np.sin(t))), f.vector((-np.sin(t), 0, np.cos(t))))
        behind = laptop + f.vector((-BASE[0] - 0.015, 0, 0))
        edge = laptop + f.vector((BASE[0] + PUSH - 0.008, 0, 0))  # pinch the overhanging edge
        rest = self.tool_poses()[1]
        right_rest = ArmCommand(rest[:3], rest[3:], True)
        yield [ArmCommand(behind + [0, 0, 0.10], push_q, False), right_rest]
        yield [ArmCommand(np.array([*behind[:2], z]), push_q, False), right_rest]
        pushed = ArmCommand(np.array([*(behind + f.vector((PUSH, 0, 0)))[:2], z]), push_q, False)
        yield [pushed, ArmCommand(edge + f.vector((0.10 * np.cos(t), 0, 0)) + [0, 0, 0.10 * np.sin(t)], pinch_q, True)]
        # the push may turn the laptop a little: pinch where its edge is now
        now = self.object_poses()["laptop"]
        g = TaskFrame(2 * np.arctan2(now[6], now[3]))
        pinch_q = tool_quat(g.vector((-np.cos(t), 0, -np.sin(t))), g.vector((-np.sin(t), 0, np.cos(t))))
        edge = now[:3] + g.vector((BASE[0] - 0.008, 0, 0))
        yield [pushed, ArmCommand(edge, pinch_q, False)]
        yield [pushed, ArmCommand(edge + [0, 0, 0.27], pinch_q, False)]
