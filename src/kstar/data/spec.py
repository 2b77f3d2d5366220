"""What a policy asks of its data (:class:`DataSpec`): declared by its config
(:meth:`kstar.policy.config.PolicyConfig.data_spec`), served by its dataset (lerobot's
``delta_timestamps`` role): history and chunk of keyframes, observation mode and cameras, and for
DP-J the observation and prediction horizons in control steps.
"""

from __future__ import annotations

from dataclasses import dataclass

from kstar.scene import IMAGE_SIZE

#: the keyframe recipe every preset trains with (docs/results/sampling.md): keyframes whose tool tips moved
#: less than 1 cm merged into the next, the settling keyframes at the start dropped, and samples only where the
#: closed loop decides (step 0 and the keyframes)
RECIPE_KEYFRAMES = {"keyframe_merge": 0.01, "keyframe_samples": True, "keyframe_merge_start": True}
#: the paper's PerAct2 keyframes, every step between two of them a sample
PERACT2_KEYFRAMES = {"keyframe_merge": 0.0, "keyframe_samples": False, "keyframe_merge_start": False}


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
    keyframe_merge: float = RECIPE_KEYFRAMES["keyframe_merge"]  # > 0: merge keyframes closer than this (m) into
    # the next (kstar.data.keyframes)
    keyframe_samples: bool = RECIPE_KEYFRAMES["keyframe_samples"]  # keyframe policies: samples only at step 0 and
    # the keyframes (False: every step between keyframes too, PerAct2's)
    keyframe_merge_start: bool = RECIPE_KEYFRAMES["keyframe_merge_start"]  # with keyframe_merge: also drop leading
    # keyframes at the start pose
    object_state: bool = True  # the state vector holds the simulator's object state (lowdim input, privileged
    # labels); False: only what a robot records, and a store without object state serves it
