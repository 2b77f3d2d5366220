"""The label-free foreground (kstar.policy.foreground): what is neither robot nor table, from FK and depth."""

from __future__ import annotations

import numpy as np
import torch

from kstar.policy.backbone import VisionBackbone
from kstar.policy.foreground import foreground_mask, robot_segments

TABLE_Z = 0.8
BLOCK = np.array([-0.22, 0.05, TABLE_Z + 0.02])  # handover_item_easy's block, 4 cm, on the table


def _scene(robot, joints: np.ndarray) -> tuple[torch.Tensor, np.ndarray]:
    """One synthetic view of world points ``[1, 1, 3, H, W]`` and what each point is (0 table, 1 block,
    2 robot, 3 wall): a table plane, a 4 cm block's surface, points inside every robot capsule, a wall."""
    g = np.linspace(-0.5, 0.5, 40)
    table = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    table = np.c_[table, np.full(len(table), TABLE_Z)]
    table = table[np.linalg.norm(table[:, :2] - BLOCK[:2], axis=1) > 0.04]
    f = np.linspace(-0.02, 0.02, 5)
    block = BLOCK + np.stack(np.meshgrid(f, f, [0.02]), -1).reshape(-1, 3)  # its top face
    up = np.linspace(-0.005, 0.02, 5)  # a side face, above the table margin (its lowest 1.2 cm count as table)
    block = np.r_[block, BLOCK + np.stack(np.meshgrid([0.02], f, up), -1).reshape(-1, 3)]
    start, end, radius = (t.squeeze(0).numpy() for t in robot_segments(robot, torch.tensor(joints)[None]))
    rng = np.random.default_rng(0)
    body = []
    for a, b, r in zip(start, end, radius, strict=True):
        t = rng.uniform(0, 1, (30, 1))
        offset = rng.normal(size=(30, 3))
        offset *= (0.9 * r * rng.uniform(0, 1, (30, 1))) / np.linalg.norm(offset, axis=1, keepdims=True)
        body.append(a + t * (b - a) + offset)
    body = np.concatenate(body)
    wall = np.c_[np.full(50, 0.9), rng.uniform(-0.5, 0.5, 50), rng.uniform(0.8, 1.5, 50)]
    points = np.concatenate([table, block, body, wall])
    kind = np.repeat([0, 1, 2, 3], [len(table), len(block), len(body), len(wall)])
    n = len(points)
    w = int(np.ceil(n / 10))
    pad = 10 * w - n  # fill the 10 x w image with more table
    points = np.r_[points, table[:pad]]
    kind = np.r_[kind, np.zeros(pad, int)]
    grid = torch.tensor(points.reshape(10, w, 3), dtype=torch.float32).permute(2, 0, 1)[None, None]
    return grid, kind.reshape(10, w)


def test_the_foreground_is_the_object_not_the_robot_the_table_or_the_walls(panda_pair):
    joints = panda_pair.start_joints
    points, kind = _scene(panda_pair, joints)
    mask = foreground_mask(points, torch.tensor(joints)[None], panda_pair)[0, 0].numpy()
    assert mask.shape == kind.shape
    np.testing.assert_array_equal(mask, kind == 1)
    # the table plane is estimated from the points, not assumed: raised by 10 cm, the block raised with it
    # is still the only foreground
    raised = points.clone()
    on_table = torch.tensor((kind == 0) | (kind == 1))
    raised[0, 0, 2][on_table] += 0.1
    mask = foreground_mask(raised, torch.tensor(joints)[None], panda_pair)[0, 0].numpy()
    np.testing.assert_array_equal(mask, kind == 1)
    # another posture moves the robot's capsules with it: the old posture's robot points are now scene
    other = joints + np.r_[0.6, 0.4, 0, 0, 0, 0, 0, -0.6, 0.4, 0, 0, 0, 0, 0]
    moved = foreground_mask(points, torch.tensor(other)[None], panda_pair)[0, 0].numpy()
    assert moved[kind == 1].all() and moved[kind == 2].mean() > 0.3


def test_a_rendered_scene_foreground_holds_the_block_and_little_else(panda_pair):
    """handover_item_easy at reset: the left wrist view's foreground is the block (every foreground pixel
    within 5 cm of it) and the front view keeps every block pixel; the simulator's block pose is used
    here only to check."""
    from kstar.sim.tasks import make_env

    env = make_env("handover_item_easy", seed=150001, image_size=96)
    try:
        frames = env.render(["front", "wrist_left"])
        joints = torch.tensor(env.joint_positions()[None])
        item = env.object_poses()["item"][:3]
    finally:
        env.close()
    pts = np.stack([frames[c].points.transpose(2, 0, 1) for c in ("front", "wrist_left")])
    mask = foreground_mask(torch.tensor(pts[None], dtype=torch.float32), joints, panda_pair)[0].numpy()
    dist = np.linalg.norm(pts.transpose(0, 2, 3, 1) - item, axis=-1)  # [2, H, W]
    front, wrist = 0, 1
    assert mask[wrist].sum() >= 40 and (dist[wrist][mask[wrist]] < 0.05).all()
    assert (dist[front] < 0.03).sum() >= 3 and mask[front][dist[front] < 0.03].all()
    assert mask[front].sum() <= 20  # of 9216 pixels: the block and a few pixels of the robot's edges


def test_foreground_keypoints_attend_only_to_the_foreground():
    torch.manual_seed(0)
    net = VisionBackbone(1, 32, 16, 16, 1, 2, 16, 1, 8, 16, keypoints=3, keypoint_pixels=True, foreground_keypoints=1)
    assert net.keypoint_map_size == 4
    tok, x = torch.randn(2, 16, 4, 4), torch.randn(2, 6, 32, 32)
    fg = torch.zeros(2, 4, 4, dtype=torch.bool)
    free = net.read_keypoints(tok, x)
    fg[0, 1, 2] = True  # one cell of sample 0 is foreground, none of sample 1
    kp = net.read_keypoints(tok, x, fg)
    cell = x[0, 3:, 8:16, 16:24].mean(dim=(1, 2))  # that cell's mean XYZ (the map is 1/8 of the image)
    torch.testing.assert_close(kp[0, 2, :3], cell)
    torch.testing.assert_close(kp[0, 2, 3:], torch.tensor([-1 + 2 * 2 / 3, -1 + 2 * 1 / 3]))
    torch.testing.assert_close(kp[:, :2], free[:, :2])  # the other keypoints are unrestricted
    torch.testing.assert_close(kp[1], free[1])  # a view without foreground attends as if unrestricted
