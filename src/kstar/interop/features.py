"""How an episode store's arrays map onto LeRobotDataset features (``docs/interop.md``).

LeRobot's convention (its ALOHA datasets): ``observation.state`` and ``action`` are ``[n + 2]``, per
arm its joints then its gripper (``left_waist, ..., left_gripper, right_waist, ..., right_gripper``),
the gripper as an opening normalised to [0, 1] (1 = open); camera ``c`` is the video
``observation.images.c``. kstar's store has more than that, and a round trip must give it back bit for
bit, so the export adds extra features (:data:`EXTRA_STEP_FEATURES`, the per-camera depth and
calibration of :func:`camera_features`) that LeRobot carries along and a LeRobot policy ignores.

Frames: a store renders cameras at its ``frame_steps`` only (keyframes and every ``frame_stride``-th
step), a LeRobotDataset has a frame at every step. The export holds the last rendered frame at the
steps between (``observation.frame_recorded`` marks the steps that have their own), so every control
step keeps its exact joints and actions at the store's control rate.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: control rate of each built-in robot's tasks (Hz): robosuite's 20 Hz, gym-aloha's 50 Hz
FPS = {"panda_pair": 20, "aloha": 50}
#: finger opening of a fully open gripper (m), as the simulator's tasks define it (``gripper_range``)
GRIPPER_RANGE = {"panda_pair": 0.08, "aloha": 0.114}
SIDES = ("left", "right")

IMAGE_KEY = "observation.images.{camera}"
DEPTH_KEY = "observation.depth.{camera}"
EXTRINSICS_KEY = "observation.extrinsics.{camera}"
INTRINSICS_KEY = "observation.intrinsics.{camera}"
FRAME_RECORDED = "observation.frame_recorded"
#: store step array -> (feature, dtype, what it is); exported beside ``observation.state`` and ``action``
EXTRA_STEP_FEATURES = {
    "joint_velocities": ("observation.velocity", "float32", "joint velocities, rad/s"),
    "gripper_opening": ("observation.gripper_opening", "float32", "finger opening per arm, m"),
    "gripper_open": ("observation.gripper_open", "float32", "binary gripper state, 1 = open (opening > 95% of range)"),
    "tool_poses": ("observation.ee_pose", "float32", "tool-tip pose per arm: x, y, z, qw, qx, qy, qz"),
    "commanded_tool_poses": ("action.ee_pose", "float32", "tool-tip pose of the joint targets, per arm"),
}


def short_joint_name(name: str) -> str:
    """A joint's name without the arm's prefix (``vx300s_left/waist`` -> ``waist``)."""
    return name.rsplit("/", 1)[-1]


def state_names(robot) -> list[str]:
    """Names of ``observation.state`` / ``action``: per arm ``SIDE_JOINT...`` then ``SIDE_gripper``."""
    names = []
    for side, joints in zip(SIDES, robot.arm_joint_names, strict=True):
        names += [f"{side}_{short_joint_name(j)}" for j in joints] + [f"{side}_gripper"]
    return names


def pack(joints: np.ndarray, grippers: np.ndarray, dof: Sequence[int]) -> np.ndarray:
    """``[T, n]`` joints and ``[T, 2]`` gripper values -> ``[T, n + 2]`` in LeRobot's per-arm order."""
    left = dof[0]
    return np.concatenate([joints[:, :left], grippers[:, :1], joints[:, left:], grippers[:, 1:2]], axis=1).astype(
        np.float32
    )


def unpack(vector: np.ndarray, dof: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`pack`: ``[T, n + 2]`` -> joints ``[T, n]``, gripper values ``[T, 2]``."""
    left = dof[0]
    joints = np.concatenate([vector[:, :left], vector[:, left + 1 : left + 1 + dof[1]]], axis=1)
    grippers = np.stack([vector[:, left], vector[:, left + 1 + dof[1]]], axis=1)
    return joints, grippers


def held_frames(frame_steps: np.ndarray, length: int) -> np.ndarray:
    """For every step of an episode, the index of the last camera frame at or before it ``[T]``."""
    return np.maximum(np.searchsorted(np.asarray(frame_steps), np.arange(length), side="right") - 1, 0)


def step_features(robot, gripper_range: float) -> dict[str, dict]:
    """The LeRobot features of the per-step arrays (shapes as lists, as ``meta/info.json`` writes them)."""
    n, names = robot.n_joints, state_names(robot)
    per_arm = [f"{s}_{k}" for s in SIDES for k in ("x", "y", "z", "qw", "qx", "qy", "qz")]
    feats = {
        "observation.state": {"dtype": "float32", "shape": [n + 2], "names": names},
        "action": {"dtype": "float32", "shape": [n + 2], "names": names},
    }
    extra_names = {
        "joint_velocities": list(robot.joint_names),
        "gripper_opening": [f"{s}_gripper" for s in SIDES],
        "gripper_open": [f"{s}_gripper" for s in SIDES],
        "tool_poses": per_arm,
        "commanded_tool_poses": per_arm,
    }
    for array, (key, dtype, _) in EXTRA_STEP_FEATURES.items():
        feats[key] = {"dtype": dtype, "shape": [len(extra_names[array])], "names": extra_names[array]}
    # 0/1 as float32, not bool: LeRobot's normaliser standardises every observation.* feature (lerobot-train
    # on a bool one fails: "Subtraction ... with two bool tensors is not supported")
    feats[FRAME_RECORDED] = {"dtype": "float32", "shape": [1], "names": None}
    feats["observation.state"]["info"] = {"gripper": f"opening / {gripper_range} m (1 = open)"}
    feats["action"]["info"] = {"gripper": "command, 1 = open, 0 = closed"}
    return feats


def camera_features(camera: str, size: int, fps: int, codec: str) -> dict[str, dict]:
    """The LeRobot features of one camera: its video, depth (m) and calibration (OpenCV axes)."""
    return {
        IMAGE_KEY.format(camera=camera): {
            "dtype": "video",
            "shape": [size, size, 3],
            "names": ["height", "width", "channels"],
            "info": {
                "video.height": size,
                "video.width": size,
                "video.codec": codec,
                "video.pix_fmt": "yuv420p",
                "video.is_depth_map": False,
                "video.fps": fps,
                "video.channels": 3,
                "has_audio": False,
            },
        },
        DEPTH_KEY.format(camera=camera): {"dtype": "float16", "shape": [size, size], "names": ["height", "width"]},
        EXTRINSICS_KEY.format(camera=camera): {"dtype": "float32", "shape": [4, 4], "names": None},
        INTRINSICS_KEY.format(camera=camera): {"dtype": "float64", "shape": [3, 3], "names": None},
    }


DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}


def cameras_of(features: dict) -> list[str]:
    """The cameras of a LeRobot feature dict (its ``observation.images.*`` videos or images)."""
    prefix = IMAGE_KEY.format(camera="")
    return [k[len(prefix) :] for k, f in features.items() if k.startswith(prefix) and f["dtype"] in ("video", "image")]
