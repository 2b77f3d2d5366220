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

from dataclasses import dataclass, field
from typing import ClassVar

import mujoco
import numpy as np

from kstar import scene
from kstar.exceptions import KStarError
from kstar.sim.cameras import CAMERA_NAMES, FIXED_CAMERAS, CameraFrame, CameraRig, look_at_quat
from kstar.sim.light_meshes import DEFAULT_RATIO, lighten_visual_meshes
from kstar.sim.panda_model import _euler_xyz
from kstar.sim.robosuite_import import import_robosuite

import_robosuite()
from robosuite.controllers import load_composite_controller_config  # noqa: E402
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv  # noqa: E402
from robosuite.models.arenas import TableArena  # noqa: E402
from robosuite.models.tasks import ManipulationTask  # noqa: E402

TABLE_SIZE = (1.0, 1.6, 0.05)
MOUNT_HEIGHT = 0.912  # robosuite's RethinkMount: link0 above the robot's root
GRIPPER_RANGE = 0.08  # Panda finger opening (sum of both finger joints), metres
#: MuJoCo warnings that mean the simulation can no longer be trusted.
FATAL_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQPOS)


class SimulationUnstable(KStarError):
    """The physics blew up (NaN state or a MuJoCo warning); the episode ends as a failure."""


@dataclass
class StepInfo:
    """What happened during one control step."""

    success: bool
    arm_contact: bool
    contacts: list[tuple[str, str]] = field(default_factory=list)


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


def pose7(pos: np.ndarray, mat: np.ndarray) -> np.ndarray:
    """``[x, y, z, qw, qx, qy, qz]`` from a position and a 3x3 rotation."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.asarray(mat, dtype=np.float64).reshape(9))
    return np.concatenate([pos, quat])


class BimanualTaskEnv(ManipulationEnv):
    """Two Pandas facing each other over a table; subclasses add the task."""

    task_name: ClassVar[str] = ""
    instructions: ClassVar[tuple[str, ...]] = ()
    #: names of the task's objects, whose poses make up the low-dim object state
    object_names: ClassVar[tuple[str, ...]] = ()

    def __init__(
        self,
        seed: int = 0,
        image_size: int = 128,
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
            robot.robot_model.set_base_ori(_euler_xyz(quat))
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
        owner = np.full(m.ngeom, -1)
        prefixes = [(f"robot{i}_", f"gripper{i}_", f"mount{i}_") for i in range(2)]
        for g in range(m.ngeom):
            body = m.body(m.geom_bodyid[g]).name
            for i, pre in enumerate(prefixes):
                if body.startswith(pre):
                    owner[g] = i
        self.geom_owner = owner
        for i, (pos, _) in enumerate(scene.PANDA_PAIR_BASES):
            link0 = self.sim.data._data.xpos[m.body(f"robot{i}_link0").id]
            mujoco.mj_kinematics(m, self.sim.data._data)
            if np.abs(link0 - pos).max() > 1e-6:
                raise RuntimeError(f"robot{i}_link0 is at {link0}, the scene says {pos}; robosuite's mount changed")
        self.object_bodies = {n: m.body(self._object_body(n)).id for n in self.object_names}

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

    def success(self) -> bool:
        raise NotImplementedError

    @property
    def instruction(self) -> str:
        return self.instructions[0]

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

    def joint_positions(self) -> np.ndarray:
        return np.concatenate([self.mj_data.qpos[i] for i in self.arm_qpos])

    def joint_velocities(self) -> np.ndarray:
        return np.concatenate([self.mj_data.qvel[i] for i in self.arm_qvel])

    def gripper_opening(self) -> np.ndarray:
        """Finger opening of each arm in metres (0 closed, about 0.08 fully open)."""
        return np.array([self.mj_data.qpos[i[0]] - self.mj_data.qpos[i[1]] for i in self.finger_qpos])

    def gripper_open(self) -> np.ndarray:
        """Binary gripper state: open when the opening is above 95% of its range (PerAct2)."""
        return self.gripper_opening() > 0.95 * GRIPPER_RANGE

    def tool_poses(self) -> np.ndarray:
        """Tool-tip (grip site) poses ``[2, 7]`` (position, quaternion wxyz) as the simulator measures them."""
        d = self.mj_data
        return np.stack([pose7(d.site_xpos[s], d.site_xmat[s]) for s in self.grip_sites])

    def commanded_tool_poses(self) -> np.ndarray:
        """Tool-tip poses ``[2, 7]`` of the commanded joint targets (where the arms are told to be).

        Differs from :meth:`tool_poses` when an arm presses against something (a squeezed ball).
        """
        if not hasattr(self, "_fk_data"):
            self._fk_data = mujoco.MjData(self.mj_model)
        d = self._fk_data
        d.qpos[:] = self.mj_data.qpos
        for arm, idx in enumerate(self.arm_qpos):
            d.qpos[idx] = self.q_target[7 * arm : 7 * arm + 7]
        mujoco.mj_kinematics(self.mj_model, d)
        return np.stack([pose7(d.site_xpos[s], d.site_xmat[s]) for s in self.grip_sites])

    def object_poses(self) -> dict[str, np.ndarray]:
        d = self.mj_data
        return {n: np.concatenate([d.xpos[b], d.xquat[b]]) for n, b in self.object_bodies.items()}

    def object_state(self) -> np.ndarray:
        poses = self.object_poses()
        return np.concatenate([poses[n] for n in self.object_names]) if poses else np.zeros(0)

    def lowdim_state(self) -> dict[str, np.ndarray]:
        """The low-dim observation (see ``docs/interfaces.md``)."""
        return {
            "joint_positions": self.joint_positions(),
            "joint_velocities": self.joint_velocities(),
            "gripper_opening": self.gripper_opening(),
            "gripper_open": self.gripper_open(),
            "tool_poses": self.tool_poses(),
            "object_state": self.object_state(),
        }

    def sim_state(self) -> np.ndarray:
        """Full physics state (``mjSTATE_PHYSICS``: time, qpos, qvel, actuator activations)."""
        spec = mujoco.mjtState.mjSTATE_PHYSICS
        out = np.zeros(mujoco.mj_stateSize(self.mj_model, spec))
        mujoco.mj_getState(self.mj_model, self.mj_data, out, spec)
        return out

    def set_sim_state(self, state: np.ndarray) -> None:
        mujoco.mj_setState(self.mj_model, self.mj_data, np.asarray(state, np.float64), mujoco.mjtState.mjSTATE_PHYSICS)
        mujoco.mj_forward(self.mj_model, self.mj_data)

    def render(self, cameras=None, size: int | None = None) -> dict[str, CameraFrame]:
        """Render cameras (default all six) at ``size`` (default ``image_size``) px: RGB-D + calibration."""
        size = size or self.image_size
        if self._rig is None or self._rig.size != size:
            if self._rig is not None:
                self._rig.close()
            self._rig = CameraRig(self.mj_model, size)
        return self._rig.render(self.mj_data, cameras or CAMERA_NAMES)

    def arm_contacts(self) -> list[tuple[str, str]]:
        """Pairs of geoms in contact between robot 0 and robot 1 (arms, grippers, mounts) right now."""
        d, owner, out = self.mj_data, self.geom_owner, []
        for c in d.contact[: d.ncon]:
            a, b = owner[c.geom1], owner[c.geom2]
            if a >= 0 and b >= 0 and a != b:
                out.append((self.mj_model.geom(c.geom1).name, self.mj_model.geom(c.geom2).name))
        return out

    def step_joints(self, q_target: np.ndarray, gripper_open: np.ndarray) -> StepInfo:
        """One control step toward absolute joint targets ``[14]`` with gripper commands ``[2]``."""
        action = []
        for arm in range(2):
            action += list(q_target[7 * arm : 7 * arm + 7]) + [-1.0 if gripper_open[arm] else 1.0]
        self.gripper_cmd_open = np.asarray(gripper_open, dtype=bool).copy()
        self.q_target = np.asarray(q_target, dtype=float).copy()
        before = self.mj_data.warning.number.copy()
        self.step(np.asarray(action))
        d = self.mj_data
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            raise SimulationUnstable(f"{self.task_name}: the simulation state became NaN")
        for w in FATAL_WARNINGS:
            if d.warning.number[w] > before[w]:
                raise SimulationUnstable(f"{self.task_name}: MuJoCo warning {mujoco.mjtWarning(w).name}")
        contacts = self.arm_contacts()
        if self._check_success():
            self.succeeded = True
        return StepInfo(success=self.succeeded, arm_contact=bool(contacts), contacts=contacts)

    def close(self):
        if self._rig is not None:
            self._rig.close()
            self._rig = None
        super().close()
