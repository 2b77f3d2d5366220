"""The bimanual Panda scene as a robosuite environment: the base class of the five tasks.

:class:`BimanualTaskEnv` is a robosuite ``ManipulationEnv`` with two Pandas (PandaGripper) placed as
:mod:`kstar.scene` says (facing each other across the table along x), a table 0.8 x 1.6 m with its
top at z = 0.8, the six cameras of :mod:`kstar.sim.cameras`, and robosuite's joint-position
controller taking *absolute* joint targets (mass-matrix PD with gravity compensation). A task
subclass adds its objects, samples its variation from the episode seed only, and defines its
instruction(s) and success check.

Stepping: :meth:`step_joints` applies one control step (``1 / control_freq`` s) toward joint targets
``[14]`` with gripper commands ``[2]`` (True = open) and then checks the task's success, the
simulator's health (NaN, MuJoCo warnings) and contacts between the two robots.
"""

from __future__ import annotations

import mujoco
import numpy as np

from kstar import scene
from kstar.sim.cameras import FIXED_CAMERAS, PANDA_CAMERAS, CameraRig, look_at_quat
from kstar.sim.light_meshes import DEFAULT_RATIO, lighten_visual_meshes
from kstar.sim.mujoco_task import FATAL_WARNINGS, MujocoTask, SimulationUnstable, StepInfo, geom_owners, pose7
from kstar.sim.panda_model import euler_xyz
from kstar.sim.robosuite_import import import_robosuite

import_robosuite()
from robosuite.controllers import load_composite_controller_config  # noqa: E402
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv  # noqa: E402
from robosuite.models.arenas import TableArena  # noqa: E402
from robosuite.models.tasks import ManipulationTask  # noqa: E402

TABLE_SIZE = (1.0, 1.6, 0.05)
MOUNT_HEIGHT = 0.912  # robosuite's RethinkMount: link0 above the robot's root
GRIPPER_RANGE = 0.08  # Panda finger opening (sum of both finger joints), metres

__all__ = ["FATAL_WARNINGS", "BimanualTaskEnv", "SimulationUnstable", "StepInfo", "pose7"]


def joint_position_controller(kp: float) -> dict:
    """robosuite's BASIC composite config with an absolute JOINT_POSITION arm and a GRIP gripper."""
    cfg = load_composite_controller_config(robot="Panda")
    arm = {
        "type": "JOINT_POSITION",
        "input_type": "absolute",
        "kp": kp,
        "damping_ratio": 1.0,
        "impedance_mode": "fixed",
        "kp_limits": [0, 1000],
        "damping_ratio_limits": [0, 10],
        "qpos_limits": None,
        "interpolation": None,
        "ramp_ratio": 0.2,
        "input_max": 10.0,
        "input_min": -10.0,
        "output_max": 10.0,
        "output_min": -10.0,
        "gripper": {"type": "GRIP"},
    }
    cfg["body_parts"] = {"right": arm}
    return cfg


class BimanualTaskEnv(MujocoTask, ManipulationEnv):
    """Two Pandas facing each other over a table; subclasses add the task."""

    robot_name = "panda_pair"
    gripper_range = GRIPPER_RANGE
    camera_map = PANDA_CAMERAS
    hidden_geom_groups = (0,)  # robosuite's collision geoms; visual geoms are group 1
    lightens_visual_meshes = True
    arm_dof = (7, 7)
    start_joints = np.tile(scene.PANDA_START_JOINTS, 2)

    def __init__(
        self,
        seed: int = 0,
        image_size: int = scene.IMAGE_SIZE,
        kp: float = 150.0,
        control_freq: int = 20,
        visual_mesh_ratio: float = DEFAULT_RATIO,
    ):
        self.seed = seed
        self.visual_mesh_ratio = visual_mesh_ratio
        self.image_size = image_size
        self._variation_rng = np.random.default_rng(seed)
        self._rig: CameraRig | None = None
        cfg = joint_position_controller(kp)
        super().__init__(
            robots=["Panda", "Panda"],
            controller_configs=[cfg, cfg],
            initialization_noise=None,
            use_camera_obs=False,
            has_renderer=False,
            has_offscreen_renderer=False,
            control_freq=control_freq,
            horizon=10**7,
            ignore_done=True,
            hard_reset=False,
            camera_names=[],
            seed=seed,
        )

    # ------------------------------------------------------------------ robosuite hooks
    def _load_robots(self):
        super()._load_robots()
        for robot in self.robots:
            robot.init_qpos = scene.PANDA_START_JOINTS.copy()

    def _load_model(self):
        super()._load_model()
        for robot, (pos, quat) in zip(self.robots, scene.PANDA_PAIR_BASES, strict=True):
            # robosuite stands the robot on its mount: the root is the mount's foot on the floor and
            # link0 ends up MOUNT_HEIGHT above it (checked in _setup_references)
            robot.robot_model.set_base_xpos([pos[0], pos[1], pos[2] - MOUNT_HEIGHT])
            robot.robot_model.set_base_ori(euler_xyz(quat))
        arena = TableArena(table_full_size=TABLE_SIZE, table_offset=(0, 0, scene.TABLE_TOP_Z))
        arena.set_origin([0, 0, 0])
        for name, (pos, target, fovy) in FIXED_CAMERAS.items():
            arena.set_camera(name, pos, look_at_quat(pos, target), camera_attribs={"fovy": str(fovy)})
        self.model = ManipulationTask(
            mujoco_arena=arena,
            mujoco_robots=[robot.robot_model for robot in self.robots],
            mujoco_objects=self._make_objects(),
        )
        if self.visual_mesh_ratio < 1.0:  # same physics, a fifth of the triangles to draw
            lighten_visual_meshes(self.model.root, self.visual_mesh_ratio)

    def _setup_references(self):
        super()._setup_references()
        m = self.mj_model
        self.arm_qpos = [np.array(r._ref_joint_pos_indexes) for r in self.robots]
        self.arm_qvel = [np.array(r._ref_joint_vel_indexes) for r in self.robots]
        self.finger_qpos = [np.array(r._ref_gripper_joint_pos_indexes["right"]) for r in self.robots]
        self.grip_sites = [m.site(r.gripper["right"].important_sites["grip_site"]).id for r in self.robots]
        joint_ids = np.concatenate([[m.joint(j).id for j in r.robot_model.joints] for r in self.robots])
        self.joint_lower, self.joint_upper = m.jnt_range[joint_ids, 0].copy(), m.jnt_range[joint_ids, 1].copy()
        # which robot (0, 1) each geom belongs to, -1 for the rest of the scene
        self.geom_owner = geom_owners(m, tuple((f"robot{i}_", f"gripper{i}_", f"mount{i}_") for i in range(2)))
        for i, (pos, _) in enumerate(scene.PANDA_PAIR_BASES):
            link0 = self.sim.data._data.xpos[m.body(f"robot{i}_link0").id]
            mujoco.mj_kinematics(m, self.sim.data._data)
            if np.abs(link0 - pos).max() > 1e-6:
                raise RuntimeError(f"robot{i}_link0 is at {link0}, the scene says {pos}; robosuite's mount changed")
        self.object_bodies = {n: m.body(self._object_body(n)).id for n in self.object_names}
        self._body_geoms: dict[str, set[int]] = {}  # body name -> geom ids, filled by body_geoms
        grippers = [r.gripper["right"] for r in self.robots]
        #: per arm: the geoms of each finger (robosuite's pads included), and of the whole gripper
        self.finger_geoms = [
            [{m.geom(g).id for g in gr.important_geoms[k]} for k in ("left_finger", "right_finger")] for gr in grippers
        ]
        self.gripper_geoms = [{m.geom(g).id for g in gr.contact_geoms} for gr in grippers]

    def body_geoms(self, body: str) -> set[int]:
        """Geoms of a body and of the bodies below it (computed once per model: phase checks ask every step)."""
        if body not in self._body_geoms:
            m = self.mj_model
            root = m.body(body).id
            below = {b for b in range(m.nbody) if self._below(b, root)}
            self._body_geoms[body] = {g for g in range(m.ngeom) if m.geom_bodyid[g] in below}
        return self._body_geoms[body]

    def _below(self, b: int, root: int) -> bool:
        while b > 0:
            if b == root:
                return True
            b = int(self.mj_model.body_parentid[b])
        return b == root

    def held_by(self, arm: int, geoms: set[int]) -> bool:
        """Both fingers of ``arm`` touch ``geoms`` (a grasp or a pinch)."""
        return all(self.touching(f, geoms) for f in self.finger_geoms[arm])

    def _reset_internal(self):
        super()._reset_internal()
        self.mj_data.qvel[:] = 0
        m = self.mj_model
        for idx in self.finger_qpos:  # start fully open (robosuite starts the Panda gripper half-open)
            for adr in idx:
                j = int(np.nonzero(m.jnt_qposadr == adr)[0][0])
                lo, hi = m.jnt_range[j]
                self.mj_data.qpos[adr] = hi if abs(hi) > abs(lo) else lo
        for robot in self.robots:  # and commanded open (robosuite's PandaGripper starts its command at 0)
            robot.gripper["right"].current_action = np.array([1.0, -1.0])
        self._place_objects(self._variation_rng)
        mujoco.mj_forward(self.mj_model, self.mj_data)
        self.succeeded = False
        self.phases_hit: set[int] = set()
        self.gripper_cmd_open = np.array([True, True])
        self.q_target = self.joint_positions()

    def reward(self, action=None):
        return float(self._check_success())

    def _check_success(self):
        return bool(self.success())

    # ------------------------------------------------------------------ task hooks
    def _make_objects(self) -> list:
        """robosuite objects of the task."""
        return []

    def _object_body(self, name: str) -> str:
        return name + "_main"

    def set_free_pose(self, obj, pos, quat=(1.0, 0.0, 0.0, 0.0)) -> None:
        """Put a robosuite object with a free joint at ``pos`` / ``quat`` (wxyz), at rest."""
        m = self.mj_model
        free = next(j for j in obj.joints if m.jnt_type[m.joint(j).id] == mujoco.mjtJoint.mjJNT_FREE)
        self.sim.data.set_joint_qpos(free, np.concatenate([np.asarray(pos, float), np.asarray(quat, float)]))
        self.sim.data.set_joint_qvel(free, np.zeros(6))

    def _place_objects(self, rng: np.random.Generator) -> None:
        """Sample the variation (only from ``rng``) and put the objects there."""

    # ------------------------------------------------------------------ kstar interface
    def reset(self, seed: int | None = None):
        """Reset to the scene of ``seed`` (the same seed always gives the same scene)."""
        if seed is not None:
            self.seed = seed
        self._variation_rng = np.random.default_rng(self.seed)
        self.rng = np.random.default_rng(self.seed)
        super().reset()
        return self.lowdim_state()

    @property
    def mj_model(self) -> mujoco.MjModel:
        return self.sim.model._model

    @property
    def mj_data(self) -> mujoco.MjData:
        return self.sim.data._data

    def _advance(self, q_target: np.ndarray, gripper_open: np.ndarray) -> None:
        """robosuite's step: per arm 7 absolute joint targets and the gripper (-1 open, 1 closed)."""
        action = []
        for arm in range(2):
            action += list(q_target[self.arm_slice(arm)]) + [-1.0 if gripper_open[arm] else 1.0]
        self.step(np.asarray(action))

    def close(self):
        self.close_cameras()
        super().close()
