"""gym-aloha's ALOHA scenes behind kstar's task interface: the base class of the two ALOHA tasks.

:class:`AlohaTaskEnv` loads gym-aloha's own MJCF of a task (two 6-DoF ViperX 300s arms on a table,
its objects, its five fixed cameras and two wrist cameras), its dm_control ``Task`` (which sets the
actuators from gym-aloha's 14-D action and computes the staged reward) and its seeded scene sampler
(``gym_aloha.utils``), so seed ``s`` gives the scene ``gym.make("gym_aloha/Aloha...-v0").reset(seed=s)``
gives, and success is gym-aloha's: reward 4 (``max_reward``) at some control step.

What kstar adds, without changing the physics:

- a tool-tip site per arm (massless), at the centre of the finger pads with kstar's tool axes, the
  frame :func:`kstar.robots.load_robot` ("aloha") computes by FK;
- the six kstar cameras (RGB, depth, calibration) mapped onto the scene's cameras: ``front`` =
  ``angle``, ``overhead`` = ``top``, ``over_shoulder_left/right`` = ``left/right_pillar``,
  ``wrist_left/right`` = ``left/right_wrist`` (gym-aloha itself renders only RGB of ``top``);
- control at gym-aloha's 50 Hz (10 physics steps of 2 ms), skipping gym-aloha's per-step rendering
  of three 640x480 images; binary gripper commands (open = gym-aloha's normalised 1, closed = 0).

Deviation: an episode starts with both grippers fully open (gym-aloha's start pose has them nearly
closed and its scripted policies open them first), so PerAct2's keyframe heuristic does not mark the
first opening.
"""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from kstar.robots.builtin import ALOHA_START_ARM, aloha_frames, package_dir
from kstar.scene import IMAGE_SIZE
from kstar.sim.cameras import CameraRig
from kstar.sim.mujoco_task import MujocoTask, SimulationUnstable, geom_owners

#: kstar camera -> gym-aloha camera.
ALOHA_CAMERAS = {
    "front": "angle",
    "overhead": "top",
    "over_shoulder_left": "left_pillar",
    "over_shoulder_right": "right_pillar",
    "wrist_left": "left_wrist",
    "wrist_right": "right_wrist",
}
ARM_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")  # per ViperX
FINGER_OPEN = 0.057  # finger joint limit (each finger), m
PHYSICS_STEPS = 10  # gym-aloha: control every 0.02 s, physics step 0.002 s


class AlohaTaskEnv(MujocoTask):
    """One gym-aloha task (``xml``, ``gym_task``, ``sampler`` set by the subclass) as a kstar task."""

    robot_name = "aloha"
    gripper_range = 2 * FINGER_OPEN
    camera_map = ALOHA_CAMERAS
    hidden_geom_groups = ()
    arm_dof = (6, 6)
    start_joints = np.tile(ALOHA_START_ARM, 2)
    #: gym-aloha's scene file and task class name (``gym_aloha.tasks.sim``)
    xml: ClassVar[str] = ""
    gym_task: ClassVar[str] = ""
    #: object name -> MuJoCo body
    object_body_names: ClassVar[dict[str, str]] = {}

    def __init__(
        self, seed: int = 0, image_size: int = IMAGE_SIZE, control_freq: int = 50, visual_mesh_ratio: float = 1.0
    ):
        # gym-aloha's stack, imported for the ALOHA tasks only
        from dm_control import mujoco as dm_mujoco
        from dm_control.mujoco import wrapper
        from gym_aloha.tasks import sim as aloha_sim

        if control_freq != 50:
            raise ValueError("gym-aloha's tasks run at 50 Hz (control_freq=50)")
        self.seed = seed
        self.image_size = image_size
        self.control_freq = control_freq
        self.visual_mesh_ratio = 1.0  # gym-aloha's meshes are light already (30k triangles in all)
        self._rig: CameraRig | None = None
        self._fk_data = None
        spec = mujoco.MjSpec.from_file(str(package_dir("gym_aloha") / "assets" / self.xml))
        for side, (_, tool) in zip(("left", "right"), aloha_frames(), strict=True):
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, tool[:3, :3].reshape(9))
            spec.body(f"vx300s_{side}/gripper_link").add_site(
                name=f"kstar_{side}_tool", pos=tool[:3, 3], quat=quat, size=[0.004, 0.004, 0.004], rgba=[0, 0, 0, 0]
            )
        self.physics = dm_mujoco.Physics.from_model(wrapper.MjModel(spec.compile()))
        self.task = getattr(aloha_sim, self.gym_task)()
        self._box_pose = aloha_sim.BOX_POSE  # gym-aloha's hand-over of the sampled scene to its Task
        m = self.mj_model
        self.arm_qpos, self.arm_qvel, self.finger_qpos, ids = [], [], [], []
        for side in ("left", "right"):
            joints = [m.joint(f"vx300s_{side}/{j}").id for j in ARM_JOINTS]
            ids += joints
            self.arm_qpos.append(m.jnt_qposadr[joints].copy())
            self.arm_qvel.append(m.jnt_dofadr[joints].copy())
            self.finger_qpos.append(
                np.array([m.jnt_qposadr[m.joint(f"vx300s_{side}/{f}_finger").id] for f in ("left", "right")])
            )
        self.joint_lower, self.joint_upper = m.jnt_range[ids, 0].copy(), m.jnt_range[ids, 1].copy()
        self.grip_sites = [m.site(f"kstar_{side}_tool").id for side in ("left", "right")]
        self.geom_owner = geom_owners(m, (("vx300s_left",), ("vx300s_right",)))
        self.object_bodies = {n: m.body(self.object_body_names[n]).id for n in self.object_names}
        self.reset(seed)

    # ------------------------------------------------------------------ the scene
    @property
    def mj_model(self) -> mujoco.MjModel:
        return self.physics.model.ptr

    @property
    def mj_data(self) -> mujoco.MjData:
        return self.physics.data.ptr

    @property
    def cur_time(self) -> float:
        return float(self.mj_data.time)

    def sample_scene(self, seed: int) -> np.ndarray:
        """gym-aloha's object pose(s) of ``seed`` (``gym_aloha.utils``)."""
        raise NotImplementedError

    def reset(self, seed: int | None = None):
        """Reset to gym-aloha's scene of ``seed``, grippers open."""
        if seed is not None:
            self.seed = seed
        self.rng = np.random.default_rng(self.seed)
        self._box_pose[0] = self.sample_scene(self.seed)
        with self.physics.reset_context():
            self.task.initialize_episode(self.physics)
            for idx in self.finger_qpos:
                self.mj_data.qpos[idx] = (FINGER_OPEN, -FINGER_OPEN)
        self.succeeded = False
        self.phases_hit: set[int] = set()
        self.gripper_cmd_open = np.array([True, True])
        self.q_target = self.joint_positions()
        return self.lowdim_state()

    def success(self) -> bool:
        """gym-aloha's success: the task's reward is at its maximum (4)."""
        return bool(self.task.get_reward(self.physics) == self.task.max_reward)

    def phase_checks(self) -> list[bool]:
        """Phase k is reached when gym-aloha's staged reward (0 .. 4) is at least k + 1.

        The stages are progress, not a sequence every episode shows: the experts go from stage 2 to 4
        (the cube already off the table when the left finger first touches it)."""
        reward = int(self.task.get_reward(self.physics))
        return [reward >= k for k in range(1, len(self.phases) + 1)]

    def gym_action(self, q_target: np.ndarray, gripper_open: np.ndarray) -> np.ndarray:
        """gym-aloha's 14-D action: per arm 6 joint targets and the normalised gripper (1 open, 0 closed)."""
        q = np.asarray(q_target, float)
        return np.concatenate([q[:6], [float(gripper_open[0])], q[6:], [float(gripper_open[1])]])

    def _advance(self, q_target: np.ndarray, gripper_open: np.ndarray) -> None:
        """gym-aloha's step: its task sets the actuators from the 14-D action, 10 physics steps (50 Hz)."""
        from dm_control.rl.control import PhysicsError  # gym-aloha's stack, for the ALOHA tasks only

        self.task.before_step(self.gym_action(q_target, gripper_open), self.physics)
        try:
            self.physics.step(PHYSICS_STEPS)
        except PhysicsError as exc:
            raise SimulationUnstable(f"{self.task_name}: {exc}") from None

    def close(self) -> None:
        self.close_cameras()
