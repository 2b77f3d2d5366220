"""The keyframe-pose policies' side of the closed loop (KStar, ST-only, DP-EE): an observation in, the
next-best pose per arm out.

:class:`KeyframeAgent` is what the registry's ``agent`` factory makes of a loaded checkpoint for
:func:`kstar.rollout.rollout` (the one episode loop): ``select_action`` builds the policy's input from a
:class:`~kstar.data.observation.RobotObservation` exactly as :class:`~kstar.data.dataset.KeyframeDataset`
builds it from a stored step (:func:`snapshot_observation`; ``docs/interfaces.md``) and answers element 0
of the predicted chunk: ``{"pos" [2, 3] m, "quat" [2, 4] wxyz, "gripper_open" [2] bool, "joints" [J] rad or
None}``, which the loop's pose executor sends through IK.
"""

from __future__ import annotations

import numpy as np
import torch

from kstar.data.frames import camera_arrays
from kstar.data.observation import RobotObservation, batched, raw_observation, step_state


def snapshot_observation(
    config, snapshot: dict, now: tuple | None, history: list[np.ndarray], frames: list | None = None
) -> dict:
    """The policy's raw input batch (B = 1) from one snapshot of the robot, as the dataset serves it in
    training (:mod:`kstar.data.observation`; the policy normalises it). The one path of the simulator's
    closed loop (:func:`observation`) and of the policy server (:mod:`kstar.serve`).

    ``snapshot``: ``joint_positions [J]``, ``gripper_open [2]``, ``tool_poses [2, 7]`` (and
    ``object_state`` for a config that reads it); ``now``: this decision's ``(rgb, points)`` of the
    config's cameras (:func:`~kstar.data.frames.stack_views`; rgbd only); ``history``: the joints at the
    previous decisions; ``frames`` (rgbd with ``image_history > 0``): the views of the previous decisions,
    this decision's appended to it.
    """
    cfg = config
    state = step_state(snapshot, object_state=cfg.object_state)
    past = history[-cfg.history :] if cfg.history > 0 else []
    first = history[0] if history else snapshot["joint_positions"]  # the episode's first joints, as in training
    past = [first] * (cfg.history - len(past)) + past
    rgb = points = None
    if cfg.obs_mode == "rgbd":
        n = cfg.image_history if cfg.action_space == "keyframe_pose" else 0
        views = [now]
        if n > 0:
            frames = [] if frames is None else frames
            earlier = frames[-n:]
            views = [(frames or [now])[0]] * (n - len(earlier)) + earlier + [now]
            frames.append(now)
        rgb, points = np.concatenate([v[0] for v in views]), np.concatenate([v[1] for v in views])
    joint_history = np.stack([*past, snapshot["joint_positions"]])
    return batched(raw_observation(state=state, joint_history=joint_history, rgb=rgb, points=points))


def observation(policy, env, history: list[np.ndarray], frames: list | None = None) -> dict:
    """:func:`snapshot_observation` of a simulator's (``lowdim_state()``, ``render()``) current state and
    cameras (the analyses of ``benchmarks/`` that replay the closed loop step by step use it)."""
    return robot_observation(policy.config, RobotObservation(env.lowdim_state(), "", env.render), history, frames)


def robot_observation(config, obs: RobotObservation, history: list[np.ndarray], frames: list | None = None) -> dict:
    """:func:`snapshot_observation` of a :class:`RobotObservation` (its cameras rendered only for ``rgbd``)."""
    now = None
    if config.obs_mode == "rgbd":
        now = camera_arrays(obs.frames(config.cameras, config.image_size), config.cameras)
    return snapshot_observation(config, obs.state, now, history, frames)


class KeyframeAgent:
    """An in-process keyframe-pose policy over episodes: it keeps the joints (and frames) of the episode's
    previous decisions and the episode's sampling generator (seeded by the episode's seed)."""

    action_space = "keyframe_pose"

    def __init__(self, policy):
        self.policy = policy
        self.text, self.gen = None, None  # set by reset() at the start of each episode
        self.history: list[np.ndarray] = []
        self.frames: list = []

    def reset(self, instruction: str, seed: int) -> None:
        self.text = self.policy.text.encode([instruction])
        self.gen = torch.Generator().manual_seed(int(seed))
        self.history: list[np.ndarray] = []
        self.frames: list = []

    def decision_budget(self, max_decisions: int) -> int:
        return max_decisions

    def predict(self, obs: RobotObservation) -> dict:
        """The whole predicted chunk (``KStarPolicy.predict_action``'s dict, B = 1) for ``obs``."""
        batch = robot_observation(self.policy.config, obs, self.history, self.frames)
        pred = self.policy.model.predict_action(batch, self.text, generator=self.gen)
        self.history.append(np.asarray(obs.state["joint_positions"], dtype=np.float32))
        return pred

    def select_action(self, obs: RobotObservation) -> dict:
        return first_keyframe(self.predict(obs))


def first_keyframe(pred: dict) -> dict:
    """Element 0 of a predicted chunk (B = 1) as the pose executor's action (numpy, float64)."""
    joints = pred.get("joints")
    return {
        "pos": pred["pos"][0, 0].double().numpy(),
        "quat": pred["quat"][0, 0].double().numpy(),
        "gripper_open": pred["gripper_open"][0, 0].numpy().astype(bool),
        "joints": joints[0, 0].double().numpy() if joints is not None else None,
    }


__all__ = ["KeyframeAgent", "first_keyframe", "observation", "robot_observation", "snapshot_observation"]
