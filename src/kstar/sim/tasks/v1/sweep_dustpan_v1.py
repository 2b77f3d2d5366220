"""``sweep_dustpan_v1``: ``sweep_dustpan`` as tables v1 measured it (the default ``sweep_dustpan`` follows RLBench2).

v1: "sweep dirt to dustpan" (RLBench2 ``bimanual_sweep_to_dustpan``).

A broom (handle 0.6 m, 0.011 m square; head 0.26 x 0.0375 x 0.0375 m; 0.1 kg) stands on its head in a
fixed rack on the left half of the table; a fixed dustpan (walls 0.05 m high, open toward -y, a
near-vertical 0.2 m handle post at its +x side) stands beside it; five dirt particles (1 cm cubes,
5 g) are scattered at random, at least 2 cm apart, in a 0.19 x 0.27 m patch between them (the only
randomness of the task: broom and pan stay put). The sweep runs along +y in front of the left arm.

Expert: the left arm takes the top of the broom handle from above (fingers closing along y), lifts the
broom clear of its rack, lowers the head behind the dirt onto the table and sweeps 0.44 m toward
the pan; the right arm takes the top of the pan's handle and holds it.

Success: all five particles inside the pan's region (0.29 x 0.15 m in plan, below 0.05 m).

Phases: ``broom_grasped`` (both left fingers on the broom), ``broom_lifted`` (held, 3 cm above its
rack), ``pan_held`` (both right fingers on the pan), ``dirt_in_pan`` (a particle inside the pan's
region), ``swept`` (success).

Deviations from RLBench2: the handle's top 6 cm carry a 3 cm square grip sleeve (the Panda
gripper's position servo squeezes a 1.1 cm handle with only a few newtons); the broom is lighter
(0.1 kg, RLBench2 about 0.45) so the fingertip grip on the handle's top does not turn under the
sweep; the pan's floor is the table itself (no lip to climb) and it is 0.29 m wide so the 0.26 m
head fits between its side walls; the sweep runs along y (the left arm's lateral direction), where
the left arm can reach the whole 0.45 m stroke.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from kstar import scene
from kstar.sim.env import BimanualTaskEnv
from kstar.sim.executor import ArmCommand
from kstar.sim.poses import tool_quat
from kstar.sim.tasks import register_task
from kstar.sim.xml_object import xml_object

T = scene.TABLE_TOP_Z
HEAD = np.array([0.13, 0.01875, 0.01875])  # half sizes
HANDLE_HALF = np.array([0.0055, 0.0055, 0.30])
GRIP_HALF = np.array([0.015, 0.015, 0.03])  # a 3 cm sleeve on the handle's top, where the hand takes it
BROOM_AT = np.array([-0.20, -0.40])  # head centre, on the table
PATCH_X = (-0.295, -0.105)  # 0.19 m across the head
PATCH_Y = (-0.17, 0.10)  # 0.27 m along the sweep
PAN_X = (-0.345, -0.055)
PAN_Y = (0.13, 0.28)
PAN_HANDLE = np.array([-0.03, 0.205])
PAN_HANDLE_HEIGHT = 0.20
SWEEP_START_Y = PATCH_Y[0] - 0.02 - HEAD[1]
SWEEP_END_Y = PAN_Y[1] - HEAD[1] - 0.03
N_DIRT = 5
SWEEP_CLEARANCE = 0.002  # head bottom above the table while sweeping
DIRT_HALF = 0.005
DOWN_LEFT = tool_quat((0, 0, -1), (0, 1, 0))
DOWN_RIGHT = tool_quat((0, 0, -1), (0, -1, 0))

_BROOM = f"""<body name="object">
  <geom name="head" type="box" size="{HEAD[0]} {HEAD[1]} {HEAD[2]}" mass="0.06" rgba="0.7 0.5 0.2 1"
        friction="0.3 0.005 0.0001" group="0"/>
  <geom name="handle" type="box" pos="0 0 {HEAD[2] + HANDLE_HALF[2]}"
        size="{HANDLE_HALF[0]} {HANDLE_HALF[1]} {HANDLE_HALF[2]}"
        mass="0.04" rgba="0.45 0.3 0.15 1" friction="1.2 0.005 0.0001" group="0"/>
  <geom name="grip" type="box" pos="0 0 {HEAD[2] + 2 * HANDLE_HALF[2] - GRIP_HALF[2]}"
        size="{GRIP_HALF[0]} {GRIP_HALF[1]} {GRIP_HALF[2]}" mass="0.01" rgba="0.2 0.2 0.2 1"
        friction="1.2 0.005 0.0001" group="0"/>
</body>"""


def _fixed_body(geoms: str) -> str:
    return f'<body name="object">{geoms}</body>'


def _box(name: str, centre, half, rgba: str, group: int = 0) -> str:
    c = " ".join(f"{v:.5f}" for v in centre)
    h = " ".join(f"{v:.5f}" for v in half)
    extra = ' contype="0" conaffinity="0"' if group == 1 else ""
    return f'<geom name="{name}" type="box" pos="{c}" size="{h}" rgba="{rgba}" group="{group}"{extra}/>'


def _pan() -> str:
    cx, cy = np.mean(PAN_X), np.mean(PAN_Y)
    hx, hy, wall, h = (PAN_X[1] - PAN_X[0]) / 2, (PAN_Y[1] - PAN_Y[0]) / 2, 0.005, 0.025
    geoms = [
        _box("back", (0, hy + wall, h), (hx + 2 * wall, wall, h), "0.2 0.3 0.7 1"),
        _box("side_l", (-hx - wall, 0, h), (wall, hy, h), "0.2 0.3 0.7 1"),
        _box("side_r", (hx + wall, 0, h), (wall, hy, h), "0.2 0.3 0.7 1"),
        _box("floor", (0, 0, 0.0005), (hx, hy, 0.0005), "0.3 0.4 0.8 1", group=1),
        _box(
            "handle",
            (PAN_HANDLE[0] - cx, PAN_HANDLE[1] - cy, PAN_HANDLE_HEIGHT / 2),
            (0.0075, 0.0075, PAN_HANDLE_HEIGHT / 2),
            "0.2 0.3 0.7 1",
        ),
    ]
    return _fixed_body("".join(geoms))


def _rack() -> str:
    gap = HEAD[1] + 0.004
    return _fixed_body(
        "".join(
            _box(f"bar{i}", (0, s * (gap + 0.01), 0.015), (HEAD[0] + 0.01, 0.01, 0.015), "0.3 0.3 0.3 1")
            for i, s in enumerate((-1, 1))
        )
    )


@register_task
class SweepDustpanV1(BimanualTaskEnv):
    task_name = "sweep_dustpan_v1"
    instructions = ("sweep dirt to dustpan", "sweep the dirt into the dustpan")
    object_names = ("broom",) + tuple(f"dirt{i}" for i in range(N_DIRT))
    phases = ("broom_grasped", "broom_lifted", "pan_held", "dirt_in_pan", "swept")

    def _make_objects(self):
        from robosuite.models.objects import BoxObject  # robosuite, for the Panda tasks only (slow to import)

        self.broom = xml_object("broom", _BROOM)
        self.pan = xml_object("pan", _pan(), free=False)
        self.rack = xml_object("rack", _rack(), free=False)
        self.dirt = [
            BoxObject(
                name=f"dirt{i}",
                size=[DIRT_HALF] * 3,
                density=0.005 / (2 * DIRT_HALF) ** 3,
                friction=(0.5, 0.005, 0.0001),
                rgba=(0.35, 0.25, 0.15, 1),
            )
            for i in range(N_DIRT)
        ]
        return [self.broom, self.pan, self.rack, *self.dirt]

    def _place_objects(self, rng):
        for name, xy in (("pan_main", (np.mean(PAN_X), np.mean(PAN_Y))), ("rack_main", BROOM_AT)):
            self.mj_model.body_pos[self.mj_model.body(name).id] = (*xy, T)
        self.set_free_pose(self.broom, (*BROOM_AT, T + HEAD[2] + 0.0005))
        placed: list[np.ndarray] = []
        while len(placed) < N_DIRT:
            p = np.array([rng.uniform(*PATCH_X), rng.uniform(*PATCH_Y)])
            if all(np.linalg.norm(p - q) >= 0.02 for q in placed):
                placed.append(p)
        for obj, p in zip(self.dirt, placed, strict=True):
            self.set_free_pose(obj, (*p, T + DIRT_HALF + 0.0002))

    def dirt_positions(self) -> np.ndarray:
        poses = self.object_poses()
        return np.stack([poses[f"dirt{i}"][:3] for i in range(N_DIRT)])

    def _in_pan(self) -> np.ndarray:
        p = self.dirt_positions()
        inside = (p[:, 0] > PAN_X[0]) & (p[:, 0] < PAN_X[1]) & (p[:, 1] > PAN_Y[0]) & (p[:, 1] < PAN_Y[1])
        return inside & (p[:, 2] < T + 0.05)

    def phase_checks(self) -> list[bool]:
        broom = self.held_by(0, self.body_geoms("broom_main"))
        lifted = broom and self.object_poses()["broom"][2] > T + HEAD[2] + 0.03
        pan = self.held_by(1, self.body_geoms("pan_main"))
        inside = self._in_pan()
        return [broom, lifted, pan, bool(inside.any()), bool(inside.all())]

    def success(self) -> bool:
        p = self.dirt_positions()
        inside = (p[:, 0] > PAN_X[0]) & (p[:, 0] < PAN_X[1]) & (p[:, 1] > PAN_Y[0]) & (p[:, 1] < PAN_Y[1])
        return bool(np.all(inside & (p[:, 2] < T + 0.05)))

    def expert(self) -> Iterator[list[ArmCommand]]:
        broom = self.object_poses()["broom"][:3]
        top = broom + np.array([0, 0, HEAD[2] + 2 * HANDLE_HALF[2]])
        grasp = top - np.array([0, 0, 0.025])  # fingers over the handle's top 3 cm
        pan_top = np.array([*PAN_HANDLE, T + PAN_HANDLE_HEIGHT])
        pan_grasp = pan_top - np.array([0, 0, 0.012])
        hold = ArmCommand(pan_grasp, DOWN_RIGHT, False)
        yield [ArmCommand(top + [0, 0, 0.08], DOWN_LEFT, True), ArmCommand(pan_top + [0, 0, 0.08], DOWN_RIGHT, True)]
        yield [ArmCommand(grasp, DOWN_LEFT, False), hold]
        yield [ArmCommand(grasp + [0, 0, 0.12], DOWN_LEFT, False), hold]
        # where the head hangs below the fingers, as grasped
        head = self.object_poses()["broom"][:3]
        offset = self.tool_poses()[0, :3] - head
        sweep_z = T + HEAD[2] + SWEEP_CLEARANCE + offset[2]
        start = np.array([BROOM_AT[0] + offset[0], SWEEP_START_Y + offset[1], sweep_z])
        yield [ArmCommand(start + [0, 0, 0.05], DOWN_LEFT, False), hold]
        yield [ArmCommand(start, DOWN_LEFT, False), hold]
        yield [ArmCommand(start + [0, SWEEP_END_Y - SWEEP_START_Y, 0], DOWN_LEFT, False), hold]
