"""The scene's foreground from what a robot records: pixels that are neither the robot nor the table.

A robot knows its own body (URDF + joint encoders: forward kinematics places every link) and its
cameras' calibration (depth -> world XYZ), and a tabletop robot sees one dominant horizontal plane.
So, without any object label, every pixel can be told apart as

- **robot**: its world point lies in one of the capsules around the links that forward kinematics places
  (base to first joint, joint to joint, the hand's axis up to a point ``HAND_CLEARANCE`` short of the tool
  tip, bars across the palm and the fingers along the tool's two lateral axes; an object approached from
  a few centimetres stays foreground, one held between the fingers is hidden with the hand);
- **table**: its height is within ``TABLE_MARGIN`` of the table plane, estimated per sample from the
  points inside the workspace box (the most populated 1 cm height bin, refined to its points' mean
  height; no scene constant), so an object's lowest ``TABLE_MARGIN`` counts as table;
- **outside**: beyond the workspace box (walls, floor, the far plane);
- **foreground**: everything else, i.e. the objects on the table.

:func:`foreground_mask` computes it for a batch of samples (the policy passes each view as its own
sample, so each view estimates its own table plane); the vision backbone restricts the attention of the
last ``vit_keypoint_foreground`` keypoints of every view to it (:mod:`kstar.policy.backbone`), so
those keypoints read out the objects' mean world position without ever being told where they are
(the privileged recipe of tables v1 learned the same readout from the simulator's object poses).
Not in the paper, which leaves the pooling of its ViT unspecified.
"""

from __future__ import annotations

import torch

from kstar.robots import BimanualRobot

ARM_RADIUS = 0.14  # m: a Panda link casing reaches 0.09-0.13 m from the line through the joint anchors
BASE_RADIUS = 0.2  # m: the base capsule (link 0 and the mount are wider than the links)
PEDESTAL = 0.3  # m: the base capsule starts this far below the arm's base (its mount or pedestal)
HAND_RADIUS = 0.07  # m: around the hand's axis, from the last anchor to HAND_CLEARANCE short of the tool tip
HAND_CLEARANCE = 0.06  # m: the hand segment stops this short of the tool tip (the fingers' reach)
PALM = (0.09, 0.09, 0.045)  # m: the palm bars, this far above the tool tip, this half-width along each of
# the tool's x and y axes (either may be the fingers' closing axis), this radius
FINGERS = (0.03, 0.05, 0.045)  # m: the finger bars (the fingers open), likewise: what they hold is hidden
TABLE_MARGIN = 0.012  # m: points this close to the table plane are table
TABLE_BIN = 0.01  # m: height bins of the table-plane estimate


def robot_segments(robot: BimanualRobot, joints: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The robot's body as capsules for joints ``[B, J]``: ``start, end [B, S, 3]`` world metres and
    ``radius [S]``. Per arm: from ``PEDESTAL`` below the base to the first joint anchor (``BASE_RADIUS``), between
    consecutive anchors (``ARM_RADIUS``), the last anchor to ``HAND_CLEARANCE`` short of the tool tip
    (``HAND_RADIUS``), and bars along the tool's x and y axes across the palm (``PALM``) and the fingers
    (``FINGERS``)."""
    fk = robot.forward_kinematics(joints.double())
    anchors, tools = fk.joint_positions, fk.tool_poses  # [B, J, 3], [B, 2, 4, 4]
    bases = torch.as_tensor(robot.base_poses[:, :3, 3], dtype=anchors.dtype, device=anchors.device)
    base_up = torch.as_tensor(robot.base_poses[:, :3, 2], dtype=anchors.dtype, device=anchors.device)
    starts, ends, radii, lo = [], [], [], 0
    for arm, dof in enumerate(robot.dof):
        a = anchors[:, lo : lo + dof]
        tip, x, y, z = (tools[:, arm, :3, i] for i in (3, 0, 1, 2))  # z: toward the grasp
        foot = bases[arm] - PEDESTAL * base_up[arm]
        chain = torch.cat([foot.expand(len(a), 1, 3), a, (tip - HAND_CLEARANCE * z).unsqueeze(1)], dim=1)
        bars = [
            (tip - up * z - half * ax, tip - up * z + half * ax) for up, half, _ in (PALM, FINGERS) for ax in (x, y)
        ]
        starts += [chain[:, :-1], torch.stack([b[0] for b in bars], dim=1)]
        ends += [chain[:, 1:], torch.stack([b[1] for b in bars], dim=1)]
        radii += [BASE_RADIUS] + [ARM_RADIUS] * (dof - 1) + [HAND_RADIUS] + [PALM[2]] * 2 + [FINGERS[2]] * 2
        lo += dof
    radius = torch.as_tensor(radii, dtype=anchors.dtype, device=anchors.device)
    return torch.cat(starts, dim=1), torch.cat(ends, dim=1), radius


def _inside_capsules(
    points: torch.Tensor, start: torch.Tensor, end: torch.Tensor, radius: torch.Tensor
) -> torch.Tensor:
    """Whether each of ``points [B, N, 3]`` lies in any capsule ``start, end [B, S, 3]``, ``radius [S]``.

    The squared distance to segment ``a + t d`` is expanded into batched matrix products,
    ``|p - a|^2 - 2 t (p - a).d + t^2 |d|^2`` with ``t = clamp((p - a).d / |d|^2, 0, 1)``, so that the
    ``[B, N, S]`` work is a few element-wise passes."""
    d = end - start  # [B, S, 3]
    pd = points @ d.transpose(1, 2) - (start * d).sum(-1).unsqueeze(1)  # (p - a).d  [B, N, S]
    pa = (points * points).sum(-1, keepdim=True) - 2 * points @ start.transpose(1, 2)
    pa = pa + (start * start).sum(-1).unsqueeze(1)  # |p - a|^2
    dd = (d * d).sum(-1).clamp_min(1e-12).unsqueeze(1)  # |d|^2  [B, 1, S]
    t = (pd / dd).clamp(0, 1)
    dist2 = pa - 2 * t * pd + t * t * dd
    return (dist2 <= radius * radius).any(dim=-1)


def table_height(points: torch.Tensor, inside: torch.Tensor, low: float, high: float) -> torch.Tensor:
    """Per sample, the table plane's height: the most populated ``TABLE_BIN`` height bin of the points
    inside the workspace box, refined to the mean height of the points within a bin of its centre:
    ``points [B, N, 3]``, ``inside [B, N]`` bool -> ``[B]`` metres."""
    bins = max(1, int(round((high - low) / TABLE_BIN)))
    z = points[..., 2]
    idx = ((z - low) / TABLE_BIN).long().clamp(0, bins - 1)
    counts = torch.zeros(points.shape[0], bins, device=points.device)
    counts.scatter_add_(1, idx, inside.float())
    centre = low + (counts.argmax(dim=1).to(points.dtype) + 0.5) * TABLE_BIN
    near = (inside & ((z - centre.unsqueeze(1)).abs() <= TABLE_BIN)).to(points.dtype)
    return (z * near).sum(1) / near.sum(1).clamp_min(1)


def foreground_mask(
    points: torch.Tensor, joints: torch.Tensor, robot: BimanualRobot, bounds: torch.Tensor | None = None
) -> torch.Tensor:
    """``points [B, V, 3, H, W]`` world metres of every view, the robot's joints ``[B, J]`` radians at the
    frame -> ``[B, V, H, W]`` bool: the pixels that are neither robot nor table and lie inside the
    workspace box ``bounds [2, 3]`` (default: the robot's)."""
    b, v, _, h, w = points.shape
    box = torch.as_tensor(robot.workspace_bounds if bounds is None else bounds, dtype=torch.float32)
    p = points.float().permute(0, 1, 3, 4, 2).reshape(b, -1, 3)  # [B, V*H*W, 3]
    lo, hi = box[0].to(p.device), box[1].to(p.device)
    inside = ((p >= lo) & (p <= hi)).all(dim=-1) & torch.isfinite(p).all(dim=-1)
    table = table_height(p, inside, float(lo[2]), float(hi[2]))
    above = p[..., 2] > table.unsqueeze(1) + TABLE_MARGIN
    start, end, radius = robot_segments(robot, joints)
    off_robot = ~_inside_capsules(p, start.to(p), end.to(p), radius.to(p))
    return (inside & above & off_robot).reshape(b, v, h, w)
