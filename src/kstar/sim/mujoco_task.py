"""What every kstar task environment offers, whichever simulator stack builds its MuJoCo model.

:class:`MujocoTask` is the interface the pose executor, the experts, collection and evaluation use:
the low-dim state, the tool-tip poses, simulator state save/restore, the cameras, arm-arm contacts
and the health check of a control step. It reads everything from the MuJoCo model and data and a few
attributes a concrete environment sets when its model is built:

=====================  =======================================================================
``robot_name``         the kstar robot (:func:`kstar.robots.load_robot`) of the task
``arm_dof``            joints per arm, e.g. ``(7, 7)`` (Panda pair) or ``(6, 6)`` (ALOHA)
``start_joints``       ``[J]`` the arms' start pose (an IK seed of last resort)
``gripper_range``      finger opening (sum of both finger joints) of a fully open gripper, m
``arm_qpos/arm_qvel``  per arm, the qpos / dof addresses of its joints
``finger_qpos``        per arm, the qpos addresses of its two finger joints (opening = a - b)
``grip_sites``         per arm, the site id of its tool tip
``joint_lower/upper``  ``[J]`` joint limits
``geom_owner``         ``[ngeom]`` which arm (0, 1) a geom belongs to, -1 for the rest
``object_bodies``      object name -> body id, in the order of ``object_names``
``q_target``           ``[J]`` the joint targets last commanded
``camera_map``         kstar camera name -> MuJoCo camera name
=====================  =======================================================================
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import mujoco
import numpy as np

from kstar.data.observation import RobotObservation
from kstar.exceptions import SimulationUnstable
from kstar.sim.cameras import CAMERA_NAMES, CameraFrame, CameraRig

#: MuJoCo warnings that mean the simulation can no longer be trusted.
FATAL_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQPOS)


@dataclass
class StepInfo:
    """What happened during one control step."""

    success: bool
    arm_contact: bool
    contacts: list[tuple[str, str]] = field(default_factory=list)


def geom_owners(model: mujoco.MjModel, prefixes: tuple[tuple[str, ...], tuple[str, ...]]) -> np.ndarray:
    """``[ngeom]``: the arm (0, 1) whose body name starts with one of ``prefixes[arm]``, else -1."""
    owner = np.full(model.ngeom, -1)
    for g in range(model.ngeom):
        body = model.body(model.geom_bodyid[g]).name
        for arm, pre in enumerate(prefixes):
            if body.startswith(pre):
                owner[g] = arm
    return owner


def pose7(pos: np.ndarray, mat: np.ndarray) -> np.ndarray:
    """``[x, y, z, qw, qx, qy, qz]`` from a position and a 3x3 rotation."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.asarray(mat, dtype=np.float64).reshape(9))
    return np.concatenate([pos, quat])


class MujocoTask:
    """The kstar task interface over a MuJoCo model (a mixin; see the module docstring)."""

    task_name: ClassVar[str] = ""
    instructions: ClassVar[tuple[str, ...]] = ()
    #: names of the task's objects, whose poses make up the low-dim object state
    object_names: ClassVar[tuple[str, ...]] = ()
    robot_name: ClassVar[str] = ""
    gripper_range: ClassVar[float] = 0.0
    camera_map: ClassVar[dict[str, str]] = {}
    #: geom groups the cameras do not draw (e.g. robosuite's collision geoms, group 0)
    hidden_geom_groups: ClassVar[tuple[int, ...]] = ()
    #: whether ``visual_mesh_ratio`` simplifies the scene's visual meshes (:mod:`kstar.sim.light_meshes`)
    lightens_visual_meshes: ClassVar[bool] = False
    #: the task's ordered phases (the last one is success); :meth:`phase_checks` tests each on the state
    phases: ClassVar[tuple[str, ...]] = ("success",)

    arm_dof: tuple[int, ...]
    start_joints: np.ndarray
    image_size: int
    _rig: CameraRig | None

    # ------------------------------------------------------------------ to provide
    @property
    def mj_model(self) -> mujoco.MjModel:
        raise NotImplementedError

    @property
    def mj_data(self) -> mujoco.MjData:
        raise NotImplementedError

    def success(self) -> bool:
        raise NotImplementedError

    def phase_checks(self) -> list[bool]:
        """Whether the state now shows each of :attr:`phases` (one bool per phase, success last)."""
        return [self.success()]

    def _advance(self, q_target: np.ndarray, gripper_open: np.ndarray) -> None:
        """Send the targets to the simulator's controller and advance one control period."""
        raise NotImplementedError

    # ------------------------------------------------------------------ shared
    def step_joints(self, q_target: np.ndarray, gripper_open: np.ndarray) -> StepInfo:
        """One control step toward absolute joint targets ``[J]`` with gripper commands ``[2]`` (True = open).

        Then checks the simulator's health, the contacts between the two arms and the task's success
        (which stays true once reached).
        """
        self.gripper_cmd_open = np.asarray(gripper_open, dtype=bool).copy()
        self.q_target = np.asarray(q_target, dtype=float).copy()
        before = self.mj_data.warning.number.copy()
        self._advance(self.q_target, self.gripper_cmd_open)
        # the last physics sub-step leaves body and site poses one step behind qpos: bring them up to
        # date so that tool and object poses (observations, success checks) match the joints exactly
        mujoco.mj_kinematics(self.mj_model, self.mj_data)
        self.check_health(before)
        contacts = self.arm_contacts()
        if self.success():
            self.succeeded = True
        self.phases_hit |= {k for k, ok in enumerate(self.phase_checks()) if ok}
        return StepInfo(success=self.succeeded, arm_contact=bool(contacts), contacts=contacts)

    @property
    def furthest_phase(self) -> int:
        """Index of the furthest phase the episode has shown so far (-1: none yet)."""
        return max(self.phases_hit, default=-1)

    def touching(self, a: set[int], b: set[int]) -> bool:
        """Whether any geom of ``a`` is in contact with any geom of ``b``."""
        d = self.mj_data
        for c in d.contact[: d.ncon]:
            if (c.geom1 in a and c.geom2 in b) or (c.geom2 in a and c.geom1 in b):
                return True
        return False

    @property
    def instruction(self) -> str:
        return self.instructions[0]

    def arm_slice(self, arm: int) -> slice:
        """The joints of ``arm`` in a ``[J]`` joint vector."""
        start = int(sum(self.arm_dof[:arm]))
        return slice(start, start + self.arm_dof[arm])

    def joint_positions(self) -> np.ndarray:
        return np.concatenate([self.mj_data.qpos[i] for i in self.arm_qpos])

    def joint_velocities(self) -> np.ndarray:
        return np.concatenate([self.mj_data.qvel[i] for i in self.arm_qvel])

    def gripper_opening(self) -> np.ndarray:
        """Finger opening of each arm in metres (0 closed, about ``gripper_range`` fully open)."""
        return np.array([self.mj_data.qpos[i[0]] - self.mj_data.qpos[i[1]] for i in self.finger_qpos])

    def gripper_open(self) -> np.ndarray:
        """Binary gripper state: open when the opening is above 95% of its range (PerAct2)."""
        return self.gripper_opening() > 0.95 * self.gripper_range

    def tool_poses(self) -> np.ndarray:
        """Tool-tip poses ``[2, 7]`` (position, quaternion wxyz) as the simulator measures them."""
        d = self.mj_data
        return np.stack([pose7(d.site_xpos[s], d.site_xmat[s]) for s in self.grip_sites])

    def commanded_tool_poses(self) -> np.ndarray:
        """Tool-tip poses ``[2, 7]`` of the commanded joint targets (where the arms are told to be).

        Differs from :meth:`tool_poses` when an arm presses against something (a squeezed ball).
        """
        if getattr(self, "_fk_data", None) is None:
            self._fk_data = mujoco.MjData(self.mj_model)
        d = self._fk_data
        d.qpos[:] = self.mj_data.qpos
        for arm, idx in enumerate(self.arm_qpos):
            d.qpos[idx] = self.q_target[self.arm_slice(arm)]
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

    def observation(self) -> RobotObservation:
        """What a robot would report now (:class:`~kstar.data.observation.RobotObservation`: the low-dim
        state, the instruction, the cameras on demand), as a policy's ``select_action`` reads it."""
        state = self.lowdim_state()
        return RobotObservation(state, self.instruction, self.render, [state])

    def render(self, cameras=None, size: int | None = None) -> dict[str, CameraFrame]:
        """Render cameras (default all six) at ``size`` (default ``image_size``) px: RGB-D + calibration."""
        size = size or self.image_size
        if self._rig is None or self._rig.size != size:
            if self._rig is not None:
                self._rig.close()
            self._rig = CameraRig(self.mj_model, size, self.camera_map, self.hidden_geom_groups)
        return self._rig.render(self.mj_data, cameras or CAMERA_NAMES)

    def close_cameras(self) -> None:
        if self._rig is not None:
            self._rig.close()
            self._rig = None

    def arm_contacts(self) -> list[tuple[str, str]]:
        """Pairs of geoms in contact between arm 0 and arm 1 (links, grippers, mounts) right now."""
        d, owner, out = self.mj_data, self.geom_owner, []
        for c in d.contact[: d.ncon]:
            a, b = owner[c.geom1], owner[c.geom2]
            if a >= 0 and b >= 0 and a != b:
                out.append((self.mj_model.geom(c.geom1).name, self.mj_model.geom(c.geom2).name))
        return out

    def check_health(self, warnings_before: np.ndarray) -> None:
        """Raise :class:`SimulationUnstable` on a NaN state or a new fatal MuJoCo warning."""
        d = self.mj_data
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            raise SimulationUnstable(f"{self.task_name}: the simulation state became NaN")
        for w in FATAL_WARNINGS:
            if d.warning.number[w] > warnings_before[w]:
                raise SimulationUnstable(f"{self.task_name}: MuJoCo warning {mujoco.mjtWarning(w).name}")
