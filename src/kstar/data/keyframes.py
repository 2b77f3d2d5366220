"""PerAct2's bimanual keyframe discovery (``docs/tasks.md``; PerAct's ``keypoint_discovery`` for two arms).

For each frame i > 0: the arms are *stopped* at i when every joint velocity of both arms is within
``stopping_delta`` (0.1 rad/s) of zero, each arm's binary gripper state is the same at i-2, i-1, i
and i+1, i is not one of the last two frames, and the stop buffer has run out (it is set to 4 at
each stop and counts down by one per frame, so two stops are at least 5 frames apart). Frame i is a
keyframe if either arm's gripper state changed since i-1, or i is the last frame, or the arms are
stopped. If the last two keyframes are adjacent, the second-to-last is dropped.

:func:`merge_close_keyframes` is a documented variant, not PerAct2's (``keyframe_merge`` in the policy
config: on in every preset, 1 cm; off in a bare ``DataSpec``, which serves PerAct2's keyframes): a
keyframe is merged into the next one when neither tool tip moved more than ``min_move`` metres between
them and no gripper changed state, which removes the near-duplicate stops the heuristic finds while an
arm waits for the other (17 keyframes in a handover demo where the expert makes 6 decisions).
:func:`drop_start_keyframes` (``keyframe_merge_start``) does the same against the first step: every
Panda demo has a keyframe at step 2, where the arms settle after the reset, 1 mm from where they
started; its state is the start state, so a policy trained on it sees one state with two targets (stay,
or go to the first real keyframe) and wastes its first decision.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def keyframe_discovery(
    joint_velocities: np.ndarray,
    gripper_open: np.ndarray,
    arm_dof: Sequence[int] = (7, 7),
    stopping_delta: float = 0.1,
) -> list[int]:
    """Keyframe indices of a bimanual demo: velocities ``[T, n]``, binary grippers ``[T, 2]``."""
    vel = np.asarray(joint_velocities, dtype=float)
    grip = np.asarray(gripper_open, dtype=bool)
    steps = len(vel)
    if grip.shape != (steps, 2) or vel.ndim != 2 or vel.shape[1] != sum(arm_dof):
        raise ValueError(
            f"expected velocities [T, {sum(arm_dof)}] and gripper states [T, 2], got {vel.shape}, {grip.shape}"
        )
    bounds = np.cumsum([0, *arm_dof])
    keyframes: list[int] = []
    buffer = 0
    for i in range(steps):
        stopped = buffer <= 0 and i < steps - 2 and i >= 2
        if stopped:
            for arm in range(2):
                same = grip[i - 2, arm] == grip[i - 1, arm] == grip[i, arm] == grip[i + 1, arm]
                still = np.all(np.abs(vel[i, bounds[arm] : bounds[arm + 1]]) <= stopping_delta)
                stopped = stopped and bool(same and still)
        buffer = 4 if stopped else buffer - 1
        changed = i > 0 and bool(np.any(grip[i] != grip[i - 1]))
        if i > 0 and (changed or i == steps - 1 or stopped):
            keyframes.append(i)
    if len(keyframes) > 1 and keyframes[-1] - 1 == keyframes[-2]:
        keyframes.pop(-2)
    return keyframes


def merge_close_keyframes(
    keyframes: Sequence[int], tool_positions: np.ndarray, gripper_open: np.ndarray, min_move: float
) -> list[int]:
    """Keyframes without those whose next keyframe is within ``min_move`` (m, both tool tips) and has the
    same gripper states; the last keyframe is always kept. ``tool_positions [T, 2, 3]``, ``gripper_open [T, 2]``."""
    keys = [int(k) for k in keyframes]
    pos = np.asarray(tool_positions, dtype=float)
    grip = np.asarray(gripper_open, dtype=bool)
    if pos.ndim != 3 or pos.shape[1:] != (2, 3) or grip.shape != (len(pos), 2):
        raise ValueError(f"expected tool positions [T, 2, 3] and gripper states [T, 2], got {pos.shape}, {grip.shape}")
    kept = [k for k, nxt in zip(keys[:-1], keys[1:], strict=True) if _moved(pos, grip, k, nxt, min_move)]
    return kept + keys[-1:]


def _moved(pos: np.ndarray, grip: np.ndarray, a: int, b: int, min_move: float) -> bool:
    """Between steps ``a`` and ``b`` a tool tip moved at least ``min_move`` (m) or a gripper changed."""
    return float(np.linalg.norm(pos[b] - pos[a], axis=-1).max()) >= min_move or bool(np.any(grip[b] != grip[a]))


def drop_start_keyframes(
    keyframes: Sequence[int], tool_positions: np.ndarray, gripper_open: np.ndarray, min_move: float
) -> list[int]:
    """Keyframes without the leading ones whose tool tips are within ``min_move`` (m) of step 0's with
    the grippers as at step 0; the last keyframe is always kept. Shapes as :func:`merge_close_keyframes`."""
    keys = [int(k) for k in keyframes]
    pos = np.asarray(tool_positions, dtype=float)
    grip = np.asarray(gripper_open, dtype=bool)
    while len(keys) > 1 and not _moved(pos, grip, 0, keys[0], min_move):
        keys.pop(0)
    return keys
