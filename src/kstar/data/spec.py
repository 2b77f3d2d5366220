"""What a policy asks of its data (:class:`DataSpec`): declared by its config
(:meth:`kstar.policy.config.PolicyConfig.data_spec`), served by its dataset (lerobot's
``delta_timestamps`` role): history and chunk of keyframes, observation mode and cameras, and for
DP-J the observation and prediction horizons in control steps.
"""

from __future__ import annotations

from dataclasses import dataclass

from kstar.scene import IMAGE_SIZE


@dataclass(frozen=True)
class DataSpec:
    """What a policy needs from the data (declared by its config; see :mod:`kstar.policy.config`)."""

    history: int = 2
    chunk: int = 2
    obs_mode: str = "lowdim"
    cameras: tuple[str, ...] = ()
    image_size: int = IMAGE_SIZE
    action_space: str = "keyframe_pose"  # or "joint_trajectory" (DP-J: dense steps, see kstar.data.dense)
    obs_horizon: int = 2  # joint_trajectory only: observed steps To
    pred_horizon: int = 16  # joint_trajectory only: predicted steps Tp
    image_history: int = 0  # rgbd: images also at this many previous keyframes (paper Sec. 3.2)
    keyframe_merge: float = 0.0  # > 0: merge keyframes closer than this (m) into the next (kstar.data.keyframes)
    keyframe_samples: bool = False  # keyframe policies: samples only at step 0 and the keyframes (PerAct's)
    keyframe_merge_start: bool = False  # with keyframe_merge: also drop leading keyframes at the start pose
    object_state: bool = True  # the state vector holds the simulator's object state (lowdim input, privileged
    # labels); False: only what a robot records, and a store without object state serves it
