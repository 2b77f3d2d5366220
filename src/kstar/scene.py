"""The world frame and fixed geometry shared by the simulated benchmark and the robots.

kstar's world frame is the MuJoCo world frame of the bimanual Panda scene: origin on the floor
under the centre of the table, z up, x from the left arm's base to the right arm's base
(``docs/tasks.md`` gives heights above the table top as well; add :data:`TABLE_TOP_Z`).

- The table top is at ``z = TABLE_TOP_Z`` (0.8 m, robosuite's table height).
- The two Pandas face each other across the table, their bases (``panda_link0``) 1.3 m apart on
  the x axis: the left arm at ``x = -0.65`` facing +x, the right arm at ``x = +0.65`` facing -x,
  both at robosuite's standard mounted height (``link0`` 0.112 m above the table top).
  The project's first task notes put them about 1.1 m apart (RLBench2's base poses live only in its
  binary scene file, ``docs/tasks.md``); with robosuite's Panda (a pointing-down tool
  tip cannot come closer than about 0.3 m to its own base at table height) 1.1 m leaves no room to
  approach the 0.30 m ball from the side, so kstar moves each base 0.1 m back.
- :data:`PANDA_PAIR_BOUNDS` is the workspace box used to normalise positions (RLBench2 style:
  1.2 x 1.2 x 1.0 m starting just under the table top); it contains every keyframe of every task.
"""

from __future__ import annotations

import numpy as np

TABLE_TOP_Z = 0.8
#: camera resolution when none is asked for: RLBench2's 128 x 128 (PerAct2's conf/config.yaml)
IMAGE_SIZE = 128
#: the benchmark's six RGB-D cameras (RLBench2's), in the order configs and stores list them
CAMERA_NAMES = ("front", "overhead", "over_shoulder_left", "over_shoulder_right", "wrist_left", "wrist_right")
PANDA_BASE_X = 0.65
PANDA_BASE_Z = TABLE_TOP_Z + 0.112

#: RLBench2's start joints of each Panda, radians. In this layout (bases 1.1 m apart, facing each
#: other) they put both tool tips at the table centre, 0.8 m up, touching each other.
RLBENCH2_START_JOINTS = np.array([0.0, 0.1745, 0.0, -0.8727, 0.0, 1.2217, 0.7854])

#: kstar's start joints of each Panda: gripper open, pointing down, its tool tip 0.43 m in front of
#: its base and 0.34 m above the table (the two tips 0.45 m apart), fingers closing along y.
PANDA_START_JOINTS = np.array([0.0, -0.2, 0.0, -2.6, 0.0, 2.4, 0.7854])

#: (position, quaternion wxyz) of each Panda's ``link0`` in the world frame, left then right.
PANDA_PAIR_BASES: tuple[tuple[tuple[float, float, float], tuple[float, float, float, float]], ...] = (
    ((-PANDA_BASE_X, 0.0, PANDA_BASE_Z), (1.0, 0.0, 0.0, 0.0)),
    ((PANDA_BASE_X, 0.0, PANDA_BASE_Z), (0.0, 0.0, 0.0, 1.0)),
)

#: Where a task's frame may be shifted on the table, metres: uniform in [-x, x] x [-y, y] about the task's
#: nominal centre. RLBench2 samples each task base uniformly over a ``workspace`` plane of its scene file
#: (``task_design_bimanual.ttt``, not public), shrunk by the task's rotated extent; kstar's box is the
#: largest over which both Pandas reach every expert keyframe of every task (measured by ``kstar expert``,
#: ``docs/tasks.md``): along the arm axis a pointing-down tool tip cannot come within about 0.35 m of its
#: own base, so at +/-0.10 the ball of lift_ball, 5 cm toward the right arm, left the right arm's reach
#: in 15 of 200 scenes (+/-0.07: 0 of 200). Tables v1 used +/-0.02.
TASK_SHIFT = (0.07, 0.10)

#: Workspace box [[xmin, ymin, zmin], [xmax, ymax, zmax]] in metres.
PANDA_PAIR_BOUNDS = np.array([[-0.6, -0.6, TABLE_TOP_Z - 0.05], [0.6, 0.6, TABLE_TOP_Z + 0.95]])

#: gym-aloha's own world frame: table centre at (0, 0.6), top at z = 0 (the arms stand on it).
ALOHA_BOUNDS = np.array([[-0.6, 0.1, -0.05], [0.6, 1.1, 0.75]])
