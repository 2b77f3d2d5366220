"""The image path: frame cache, train/eval input parity, augmentation, the visual policy learning."""

from __future__ import annotations

import json
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from kstar.data.collect import collect
from kstar.data.dataset import DataSpec, KeyframeDataset, proprio_dim
from kstar.data.frames import CACHE_DIR, points_from_depth
from kstar.exceptions import KStarError
from kstar.policy import PolicyConfig, preset
from kstar.policy.agent import observation
from kstar.policy.augment import random_shift
from kstar.sim.cameras import depth_to_points
from kstar.sim.tasks import make_env
from kstar.train import build_policy, train
from tiny import TINY, TINY_VIT, plain_spec

CAMS = ("front", "wrist_left")
SIZE = 32
#: the cpu preset's readout options off (keypoints, their supervision, the object-state head), so that each
#: test below switches on only what it is about; test_the_cpu_preset_builds_and_learns_with_every_part has them
PLAIN_READOUT = dict(
    vit_keypoints=0, vit_keypoint_pixels=False, vit_keypoint_norm=False, vit_keypoint_temperature=1.0,
    aux_keypoints=0.0, aux_object_state=0.0,
)  # fmt: skip
VISION_TINY = dict(TINY, **TINY_VIT, **PLAIN_READOUT, cameras=CAMS, image_size=SIZE)


def _cpu(policy: str, **fields):
    """The cpu preset at the tiny sizes with the readout options off, ``fields`` switched on."""
    return preset("cpu", policy, **{**VISION_TINY, **fields})


@pytest.fixture(scope="module")
def image_store(tmp_path_factory):
    out = tmp_path_factory.mktemp("vision") / "lift"
    collect("lift_ball", 2, out, seed=0, image_size=SIZE, cameras=CAMS, frame_stride=10)
    return out


def _spec(history: int = 0, object_state: bool = False) -> DataSpec:
    return plain_spec(
        history=2, chunk=2, obs_mode="rgbd", cameras=CAMS, image_size=SIZE, image_history=history,
        object_state=object_state,
    )  # fmt: skip


def test_points_are_the_stored_depth_unprojected_in_float16(image_store):
    from kstar.data.store import EpisodeStore

    store = EpisodeStore.open(image_store)
    f = store.read_frames(store.episode_names()[0], ["wrist_left"])["wrist_left"]
    pts = points_from_depth(f["depth"], f["intrinsics"], f["extrinsics"])
    assert pts.dtype == np.float16 and pts.shape == (len(f["depth"]), SIZE, SIZE, 3)
    ref = depth_to_points(f["depth"][3].astype(np.float32), f["intrinsics"], f["extrinsics"][3].astype(np.float64))
    np.testing.assert_allclose(pts[3].astype(np.float32), ref, atol=2e-3)  # float16 steps of about 1 mm


@pytest.mark.parametrize("history", [0, 2])
def test_cached_samples_equal_uncached_ones_exactly(image_store, panda_pair, history):
    cached = KeyframeDataset(image_store, _spec(history), panda_pair)
    plain = KeyframeDataset(image_store, _spec(history), panda_pair, cache=False)
    assert cached.caches[0].location == "memory" and len(cached) == len(plain) > 10
    views = len(CAMS) * (history + 1)
    for i in (0, len(cached) // 2, len(cached) - 1):
        a, b = cached[i], plain[i]
        assert a["rgb"].shape == (views, 3, SIZE, SIZE) and a["points"].shape == (views, 3, SIZE, SIZE)
        assert torch.equal(a["rgb"], b["rgb"]) and torch.equal(a["points"], b["points"])
    batch = cached.images([1, 5, 2])
    assert torch.equal(batch["rgb"][1], plain[5]["rgb"]) and torch.equal(batch["points"][2], plain[2]["points"])
    if history:  # the first sample's history is padded with the episode's first frame
        first = cached[0]
        assert torch.equal(first["rgb"][: len(CAMS)], first["rgb"][len(CAMS) : 2 * len(CAMS)])


def test_frame_cache_on_disk_is_written_once_and_rebuilt_when_half_written(image_store, panda_pair):
    memory = KeyframeDataset(image_store, _spec(), panda_pair)
    disk = KeyframeDataset(image_store, _spec(), panda_pair, memory_limit=0)
    assert disk.caches[0].location.startswith(str(image_store / CACHE_DIR))
    assert isinstance(disk.caches[0].rgb, np.memmap)
    folder = image_store / CACHE_DIR
    (key,) = [p for p in folder.iterdir()]
    for i in (0, len(disk) - 1):
        assert torch.equal(disk[i]["points"], memory[i]["points"]) and torch.equal(disk[i]["rgb"], memory[i]["rgb"])
    # a killed build leaves no `complete` marker: the next run rebuilds instead of reading garbage
    (key / "complete").unlink()
    np.lib.format.open_memmap(key / "rgb.npy", "r+")[:] = 0
    again = KeyframeDataset(image_store, _spec(), panda_pair, memory_limit=0)
    assert (key / "complete").exists() and torch.equal(again[3]["rgb"], memory[3]["rgb"])
    # the store still reads as before with a cache inside it
    assert len(KeyframeDataset(image_store, plain_spec(), panda_pair)) > 0


def test_evaluation_builds_the_training_input_for_the_same_state(image_store, panda_pair):
    """Restoring a stored state in closed loop gives exactly the images (and the state) the dataset serves."""
    ds = KeyframeDataset(image_store, _spec(), panda_pair)
    cfg = _cpu("kstar")
    policy = SimpleNamespace(config=cfg, normalizer=ds.normalizer)
    env = make_env("lift_ball", image_size=SIZE)
    try:
        ep = ds.episodes[1]
        i = next(k for k, (e, s) in enumerate(ds.index) if e == 1 and s == int(ep.keyframes[1]))
        step = ds.index[i][1]
        env.reset(ep.seed)
        env.set_sim_state(ep.steps["sim_state"][step])
        batch = observation(policy, env, [])
        with_objects = observation(SimpleNamespace(config=_cpu("kstar", object_state=True)), env, [])
    finally:
        env.close()
    sample = ds[i]
    assert torch.equal(batch["rgb"][0], sample["rgb"])
    assert torch.equal(batch["points"][0], sample["points"])
    # the low-dim state too (stored as float32, hence the tolerance): the robot's own state only
    assert sample["state"].shape == (proprio_dim(panda_pair.n_joints),)
    torch.testing.assert_close(batch["state"][0], sample["state"], atol=1e-4, rtol=0)
    lowdim = KeyframeDataset(image_store, plain_spec(history=2, chunk=2), panda_pair)
    j = lowdim.index.index((1, step))
    torch.testing.assert_close(lowdim[j]["state"][: len(sample["state"])], sample["state"])
    torch.testing.assert_close(with_objects["state"][0], lowdim[j]["state"], atol=1e-4, rtol=0)


def test_random_shift_moves_rgb_and_points_together():
    torch.manual_seed(0)
    h = w = 16
    ys, xs = torch.meshgrid(torch.arange(h).float(), torch.arange(w).float(), indexing="ij")
    coords = torch.stack([ys, xs, ys + xs]).expand(4, 3, 3, h, w).contiguous()  # [B, V, 3, H, W]
    rgb, pts = random_shift(coords.clone(), coords.clone(), 3)
    assert rgb.shape == coords.shape and torch.equal(rgb, pts)
    centre = rgb[..., 8, 8]  # pixel (8, 8) now shows pixel (8 + dy - 3, 8 + dx - 3)
    offsets = torch.stack([centre[..., 0] - 8, centre[..., 1] - 8], dim=-1)
    assert offsets.abs().max() <= 3 and len({tuple(o.tolist()) for o in offsets.reshape(-1, 2)}) > 1
    same = random_shift(coords, coords, 0)[0]
    assert torch.equal(same, coords)


def _four_samples(image_store, panda_pair, object_state: bool = False):
    """The text encoder, the image dataset, a batch of its first four samples and their text features."""
    from kstar.policy.text import TextEncoder

    torch.manual_seed(0)
    text = TextEncoder()
    ds = KeyframeDataset(image_store, _spec(object_state=object_state), panda_pair)
    batch = torch.utils.data.default_collate([ds[i] for i in range(4)])
    return text, ds, batch, text.encode(list(batch["instruction"]))


def test_spatial_keypoints_return_the_world_xyz_and_pixel_of_their_attention_peak():
    from kstar.policy.backbone import spatial_keypoints

    n, k, h, w = 2, 3, 4, 6
    points = torch.randn(n, 3, 2 * h, 2 * w)  # the point map at twice the feature resolution
    logits = torch.full((n, k, h, w), -1e4)
    peaks = [(0, 0), (3, 5), (1, 2)]
    for c, (i, j) in enumerate(peaks):
        logits[:, c, i, j] = 0.0
    kp = spatial_keypoints(logits, points, torch.tensor(1.0))
    assert kp.shape == (n, k, 5)
    for c, (i, j) in enumerate(peaks):
        cell = points[:, :, 2 * i : 2 * i + 2, 2 * j : 2 * j + 2].mean(dim=(2, 3))  # that cell's mean XYZ
        torch.testing.assert_close(kp[:, c, :3], cell)
        torch.testing.assert_close(
            kp[:, c, 3:], torch.tensor([-1 + 2 * j / (w - 1), -1 + 2 * i / (h - 1)]).expand(n, 2)
        )
    flat = spatial_keypoints(torch.zeros(n, 1, h, w), points, torch.tensor(1.0))  # no peak: the map's mean
    torch.testing.assert_close(flat[:, 0, :3], points.mean(dim=(2, 3)))


def test_keypoint_readout_widens_the_views_features_and_trains(image_store, panda_pair):
    text, ds, batch, feats = _four_samples(image_store, panda_pair)
    model = build_policy(_cpu("kstar", vit_keypoints=4), ds, text.dim)
    assert model.backbone.kp.out_channels == 4
    loss = model.loss(batch, feats)["loss"]
    loss.backward()
    assert model.backbone.kp.weight.grad.abs().sum() > 0 and model.backbone.kp_log_temperature.grad.abs() > 0
    width = model.backbone.out.in_features  # 2 views x (hidden + 4 keypoints x 5) + proprioception
    assert width == 2 * (TINY_VIT["vit_hidden"] + 4 * 5) + model.config.backbone_dim
    pixels = build_policy(_cpu("kstar", vit_keypoints=4, vit_keypoint_pixels=True), ds, text.dim)
    pixels.loss(batch, feats)["loss"].backward()  # the pixel branch of the attention is trained too
    assert pixels.backbone.kp_pixels[0].weight.grad.abs().sum() > 0


def test_keypoint_norm_standardises_the_keypoints_and_the_exported_ema_keeps_its_statistics(
    image_store, panda_pair, tmp_path
):
    from safetensors.torch import load_file

    text, ds, batch, feats = _four_samples(image_store, panda_pair)
    cfg = _cpu("kstar", vit_keypoints=4, vit_keypoint_norm=True, vit_keypoint_temperature=0.5)
    model = build_policy(cfg, ds, text.dim)
    assert model.backbone.kp_log_temperature.exp().item() == pytest.approx(0.5)
    seen = {}
    model.backbone.kp_norm.register_forward_hook(lambda m, i, o: seen.update(x=i[0].detach(), y=o.detach()))
    model.loss(batch, feats)["loss"].backward()
    n = 2 * 4 * 5  # two views x four keypoints x (XYZ, u, v)
    assert seen["y"].shape == (4, n)
    moving = seen["x"].std(0) > 0.03  # well above the normalisation's epsilon (1e-5 of variance)
    assert moving.any()
    torch.testing.assert_close(seen["y"].mean(0), torch.zeros(n), atol=1e-4, rtol=0)
    spread = seen["y"].std(0, unbiased=False)[moving]
    torch.testing.assert_close(spread, torch.ones_like(spread), atol=0.02, rtol=0)
    assert not torch.equal(model.backbone.kp_norm.running_mean, torch.zeros(n))
    # the exported policy is the EMA: its running statistics are the trained model's, not the initial ones
    train(cfg, image_store, tmp_path / "run", steps=3, progress=False)
    ema, trained = (
        load_file(tmp_path / "run" / "model.safetensors"),
        load_file(tmp_path / "run" / "train_state" / "model.safetensors"),
    )
    key = "backbone.kp_norm.running_var"
    torch.testing.assert_close(ema[key], trained[key])
    assert not torch.equal(ema[key], torch.ones(n))


def test_keypoints_at_stride_one_read_the_xyz_of_the_very_pixel_they_attend():
    from kstar.policy.backbone import VisionBackbone

    torch.manual_seed(0)
    bb = VisionBackbone(1, 32, 16, 16, 1, 2, 16, 1, 8, 8, keypoints=2, keypoint_pixels=True, keypoint_stride=1)
    assert bb.kp_size == 32
    with torch.no_grad():  # FiLM logits 0; pixel logits 50 x the red channel
        for p in (*bb.kp.parameters(), *bb.kp_pixels.parameters()):
            p.zero_()
        bb.kp_pixels[0].weight[0, 0, 1, 1] = 1.0
        bb.kp_pixels[2].weight[:, 0] = 50.0
    x = torch.cat([torch.zeros(1, 3, 32, 32), torch.randn(1, 3, 32, 32)], dim=1)
    x[0, 0, 21, 6] = 1.0  # one red pixel
    kp = bb.read_keypoints(torch.zeros(1, 16, 4, 4), x)
    torch.testing.assert_close(kp[0, :, :3], x[0, 3:, 21, 6].expand(2, 3), atol=1e-4, rtol=0)
    torch.testing.assert_close(kp[0, :, 3:], torch.tensor([-1 + 12 / 31, -1 + 42 / 31]).expand(2, 2))
    with pytest.raises(ValueError, match="keypoint stride"):
        VisionBackbone(1, 32, 16, 16, 1, 2, 16, 1, 8, 8, keypoints=2, keypoint_pixels=True, keypoint_stride=3)


def test_keypoint_supervision_pulls_keypoints_onto_the_objects(image_store, panda_pair):
    text, ds, batch, feats = _four_samples(image_store, panda_pair, object_state=True)
    cfg = _cpu("kstar", vit_keypoints=3, vit_keypoint_pixels=True, aux_keypoints=1.0, object_state=True)
    model = build_policy(cfg, ds, text.dim)
    assert model.aux_keypoints == 1  # lift_ball has one object (the ball): keypoint 0 of each view is tied to it
    ball = model.normalizer.positions(batch["state"][:, -model.object_dim :][:, :3].float())
    opt = torch.optim.Adam(model.backbone.parameters(), lr=3e-3)
    first = None
    for _ in range(60):
        losses = model.loss(batch, feats)
        kp = model.backbone.last_keypoints[:, :, 0, :3]  # [B, views, 3]
        torch.testing.assert_close(losses["loss_keypoints"], ((kp - ball[:, None]) ** 2).mean())
        first = first if first is not None else losses["loss_keypoints"].item()
        opt.zero_grad()
        losses["loss_keypoints"].backward()
        opt.step()
    assert losses["loss_keypoints"].item() < first / 2, (first, losses["loss_keypoints"].item())
    with pytest.raises(KStarError, match="add --set vit_keypoints"):
        build_policy(_cpu("kstar", aux_keypoints=1.0, object_state=True), ds, text.dim)


def test_target_keypoints_are_pulled_onto_the_recorded_targets_of_both_arms(image_store, panda_pair):
    """``aux_target_keypoints`` (label-free): keypoints 0..3 of every view regressed onto the chunk's two
    target tool positions of each arm, taken from the recorded actions, not from any object."""
    text, ds, batch, feats = _four_samples(image_store, panda_pair)
    cfg = _cpu("kstar", vit_keypoints=5, vit_keypoint_pixels=True, aux_target_keypoints=1.0)
    model = build_policy(cfg, ds, text.dim)
    targets = batch["target_pos"].flatten(1, 2)  # [B, m * 2, 3]: keyframe 1 left, right, keyframe 2 left, right
    assert targets.shape == (4, 4, 3)
    opt = torch.optim.Adam(model.backbone.parameters(), lr=3e-3)
    first = None
    for _ in range(40):
        losses = model.loss(batch, feats)
        kp = model.backbone.last_keypoints[:, :, :4, :3]  # [B, views, 4, 3]
        torch.testing.assert_close(losses["loss_target_keypoints"], ((kp - targets[:, None]) ** 2).mean())
        first = first if first is not None else losses["loss_target_keypoints"].item()
        opt.zero_grad()
        losses["loss_target_keypoints"].backward()
        opt.step()
    assert losses["loss_target_keypoints"].item() < first / 2, (first, losses["loss_target_keypoints"].item())
    expected = losses["loss_ee"] * cfg.lam + (1 - cfg.lam) * losses["loss_joint"] + losses["loss_target_keypoints"]
    torch.testing.assert_close(losses["loss"], expected)
    with pytest.raises(KStarError, match="ties 4 keypoints"):
        build_policy(_cpu("kstar", vit_keypoints=3, aux_target_keypoints=1.0), ds, text.dim)


def test_the_cpu_presets_learn_only_from_what_a_robot_records_unless_named_privileged():
    """``cpu`` and ``paper`` hold no object state and no loss on it; ``cpu-privileged`` (tables v1's recipe)
    is the same network with the simulator's object labels."""
    for name in ("cpu", "paper"):
        cfg = preset(name, "kstar")
        assert not cfg.object_state and cfg.aux_keypoints == cfg.aux_object_state == 0.0
        assert not cfg.data_spec().object_state
    cpu, privileged = preset("cpu", "kstar"), preset("cpu-privileged", "kstar")
    assert (privileged.object_state, privileged.aux_keypoints, privileged.aux_object_state) == (True, 1.0, 0.5)
    assert privileged.replace(object_state=False, aux_keypoints=0.0, aux_object_state=0.0) == cpu
    assert preset("lowdim", "kstar").data_spec().object_state  # lowdim's input is the object state
    # a config saved before object_state existed held the object state in its state vector
    old = {k: v for k, v in cpu.to_dict().items() if k != "object_state"}
    assert PolicyConfig.from_dict(old).object_state


def test_the_privileged_cpu_preset_builds_and_learns_with_every_part(image_store, panda_pair):
    """The ``cpu-privileged`` recipe (keypoints that see the pixels, batch-normalised and supervised, the
    object-state head, 10 DDIM steps), at the tests' sizes: every part is built and receives gradient."""
    text, ds, batch, feats = _four_samples(image_store, panda_pair, object_state=True)
    shipped = preset("cpu-privileged", "kstar")
    assert (shipped.vit_keypoints, shipped.denoising_steps, shipped.train_steps, shipped.lr) == (32, 10, 2000, 5e-4)
    cfg = preset("cpu-privileged", "kstar", **TINY, **TINY_VIT, cameras=CAMS, image_size=SIZE)
    model = build_policy(cfg, ds, text.dim)
    assert model.aux_head is not None and model.aux_keypoints == 1 and model.backbone.kp_norm is not None
    losses = model.loss(batch, feats)
    assert {"loss_aux", "loss_keypoints"} <= set(losses)
    losses["loss"].backward()
    for part in (model.aux_head, model.backbone.kp, model.backbone.kp_pixels):
        assert sum(p.grad.abs().sum() for p in part.parameters() if p.grad is not None) > 0


def test_dp_j_takes_the_image_preset_without_the_auxiliary_labels_it_has_no_heads_for(panda_pair):
    from kstar.policy.dp_joint import JointTrajectoryPolicy

    cfg = preset("cpu", "dp-j")
    assert cfg.vit_keypoints == 32 and cfg.aux_object_state == cfg.aux_keypoints == 0  # the recorded config is true
    with pytest.raises(KStarError, match="dp-j has no auxiliary"):
        JointTrajectoryPolicy(preset("cpu", "dp-j", aux_object_state=0.5), panda_pair, None, 30, 384)


def test_auxiliary_object_state_is_a_training_label_never_an_input(image_store, panda_pair):
    text, ds, batch, feats = _four_samples(image_store, panda_pair, object_state=True)
    model = build_policy(_cpu("kstar", aux_object_state=1.0, object_state=True), ds, text.dim)
    p = proprio_dim(panda_pair.n_joints)
    assert model.object_dim == batch["state"].shape[1] - p > 0
    losses = model.loss(batch, feats)
    losses["loss_aux"].backward()  # the label supervises the vision backbone
    assert model.backbone.embed.weight.grad.abs().sum() > 0
    model.eval()
    objects = dict(batch, state=batch["state"].clone())
    objects["state"][:, p:] += 3.0
    with torch.no_grad():
        assert torch.equal(model.condition(objects, feats)[0], model.condition(batch, feats)[0])
        assert model.loss(objects, feats)["loss_aux"] != model.loss(batch, feats)["loss_aux"]
    assert build_policy(_cpu("kstar", object_state=True), ds, text.dim).aux_head is None  # off at weight 0
    with pytest.raises(KStarError, match="cpu-privileged"):
        build_policy(_cpu("kstar", aux_object_state=1.0), KeyframeDataset(image_store, _spec(), panda_pair), 384)


def test_rgbd_policies_read_proprioception_but_never_object_state(image_store, panda_pair):
    text, ds, batch, feats = _four_samples(image_store, panda_pair, object_state=True)
    p = proprio_dim(panda_pair.n_joints)
    assert batch["state"].shape[1] > p  # lift_ball has object state after the proprioception
    for policy in ("kstar", "dp-ee"):
        model = build_policy(_cpu(policy, object_state=True), ds, text.dim).eval()
        cond = model.condition(batch, feats)[0]
        objects = dict(batch, state=batch["state"].clone())
        objects["state"][:, p:] += 3.0
        assert torch.equal(model.condition(objects, feats)[0], cond)
        joints = dict(batch, state=batch["state"].clone())
        joints["state"][:, 0] += 1.0
        assert not torch.allclose(model.condition(joints, feats)[0], cond)


def test_tiny_visual_kstar_overfits_a_tiny_image_store(image_store, tmp_path):
    losses = []
    cfg = _cpu("kstar", augment_shift=0, vit_dropout=0.0)
    report = train(
        cfg, image_store, tmp_path / "run", steps=300, on_step=lambda s, m: losses.append(m["loss"]), progress=False
    )
    first, last = np.mean(losses[:10]), np.mean(losses[-20:])
    assert last < first / 10, f"loss {first:.4f} -> {last:.4f}"
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert all(0 <= r["data_wait_fraction"] < 1 and r["samples_per_second"] > 0 for r in records)
    assert 0 <= report.data_wait_fraction < 0.5 and report.samples_per_second > 0


@pytest.mark.slow
def test_rgbd_train_and_eval_through_the_cli(image_store, tmp_path):
    run = tmp_path / "run"
    sets = [f"--set={k}={','.join(v) if isinstance(v, tuple) else v}" for k, v in VISION_TINY.items()]
    cmd = [sys.executable, "-m", "kstar.cli"]
    train_cmd = [*cmd, "train", "--task", "lift_ball", "--data", str(image_store), "--config", "cpu",
                 "--policy", "dp-ee", "--out", str(run), "--steps", "5", "--threads", "1", "--json", "--quiet",
                 *sets]  # fmt: skip
    out = subprocess.run(train_cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert report["steps"] == 5 and "data_wait_fraction" in report
    saved = json.loads((run / "config.json").read_text())
    assert saved["obs_mode"] == "rgbd" and saved["image_size"] == SIZE and saved["cameras"] == list(CAMS)
    ev = subprocess.run(
        [*cmd, "eval", "--checkpoint", str(run), "--task", "lift_ball", "--episodes", "1", "--json", "--quiet"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert ev.returncode == 0, ev.stderr
    summary = json.loads(ev.stdout.strip().splitlines()[-1])
    assert summary["episodes"] == 1 and summary["decisions_per_episode"] >= 1 and summary["policy"] == "dp-ee"
    bad = subprocess.run([*train_cmd[: -len(sets)], "--set", "image_size=big"], capture_output=True, text=True)
    assert bad.returncode == 2 and "image_size" in bad.stderr and "Traceback" not in bad.stderr


@pytest.fixture(scope="module")
def robot_only_store(tmp_path_factory):
    """Two lift_ball demos as a real robot records them: no object state, no simulator state."""
    out = tmp_path_factory.mktemp("robot") / "lift"
    collect("lift_ball", 2, out, seed=0, image_size=SIZE, cameras=CAMS, frame_stride=10, robot_only=True)
    return out


def test_a_store_without_object_state_trains_and_evaluates_with_the_image_presets(robot_only_store, tmp_path, capsys):
    from kstar.cli import main
    from kstar.data.store import SIM_ARRAYS, EpisodeStore
    from kstar.evaluate import evaluate
    from kstar.exceptions import DatasetError

    store = EpisodeStore.open(robot_only_store)
    first = store.episode_names()[0]
    assert not any((robot_only_store / "episodes" / first / k).exists() for k in SIM_ARRAYS)
    store.verify(first, full=True)
    assert set(store.read(first, cameras=False).steps).isdisjoint(SIM_ARRAYS)
    assert main(["dataset", "info", str(robot_only_store), "--verify", "--json"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (info["demos"], info["episodes_with_object_state"], info["verified"]) == (2, 0, "full")
    for name in ("cpu", "paper"):
        cfg = preset(name, "kstar", **TINY, **TINY_VIT, cameras=CAMS, image_size=SIZE)
        run = tmp_path / name
        assert train(cfg, robot_only_store, run, steps=3, progress=False).steps == 3
        summary = evaluate(run, "lift_ball", episodes=1, max_decisions=2)
        assert summary["band"] == "development" and summary["seed"] == 150_000
        assert [(e["seed"], e["decisions"]) for e in summary["per_episode"]] == [(150_000, 2)]
    with pytest.raises(DatasetError, match="has no object state"):
        train(preset("lowdim", "kstar", **TINY), robot_only_store, tmp_path / "lowdim", steps=1, progress=False)
    with pytest.raises(DatasetError, match="has no object state"):
        train(preset("cpu-privileged", "kstar", **TINY, **TINY_VIT, cameras=CAMS, image_size=SIZE),
              robot_only_store, tmp_path / "privileged", steps=1, progress=False)  # fmt: skip


def test_cpu_training_never_reads_the_object_state_a_store_holds(image_store, tmp_path):
    """The same demonstrations with the object state replaced by noise train ``cpu`` to the very same
    weights, and ``cpu-privileged`` (which does read it) to other ones."""
    import dataclasses

    from safetensors.torch import load_file

    from kstar.data.store import EpisodeStore

    source = EpisodeStore.open(image_store)
    meta = source.meta
    noisy = EpisodeStore.create(
        tmp_path / "noisy", meta["task"], meta["robot"], meta["cameras"], meta["image_size"], meta["frame_stride"]
    )
    rng = np.random.default_rng(0)
    for name in source.episode_names():
        ep = source.read(name)
        objects = (5 * rng.standard_normal(ep.steps["object_state"].shape)).astype(np.float32)
        noisy.write(dataclasses.replace(ep, steps=dict(ep.steps, object_state=objects)), name)
    weights = {}
    for config in ("cpu", "cpu-privileged"):
        cfg = preset(config, "kstar", **TINY, **TINY_VIT, cameras=CAMS, image_size=SIZE)
        for label, store in (("clean", image_store), ("noisy", tmp_path / "noisy")):
            run = tmp_path / f"{config}_{label}"
            train(cfg, store, run, steps=4, seed=0, progress=False)
            weights[config, label] = load_file(str(run / "model.safetensors"))
    clean, scrambled = weights["cpu", "clean"], weights["cpu", "noisy"]
    assert clean.keys() == scrambled.keys() and all(torch.equal(clean[k], scrambled[k]) for k in clean)
    clean, scrambled = weights["cpu-privileged", "clean"], weights["cpu-privileged", "noisy"]
    assert not all(torch.equal(clean[k], scrambled[k]) for k in clean)


def test_foreground_keypoints_find_the_ball_without_a_label(image_store, panda_pair):
    """``vit_keypoint_foreground``: the last two keypoints of the front view, restricted to what is neither
    robot nor table (FK + depth), land on the ball's surface before any training; the ball's simulator
    position, which the store holds, is read here only to check. Refused where it cannot apply."""
    from kstar.sim.tasks.lift_ball import RADIUS

    text, ds, batch, feats = _four_samples(image_store, panda_pair)
    cfg = _cpu("kstar", vit_keypoints=4, vit_keypoint_pixels=True, vit_keypoint_foreground=2)
    model = build_policy(cfg, ds, text.dim)
    model.eval()
    losses = model.loss(batch, feats)
    losses["loss"].backward()
    assert model.backbone.kp.weight.grad.abs().sum() > 0
    lowdim = KeyframeDataset(image_store, plain_spec(history=2, chunk=2), panda_pair)
    ball = torch.stack([lowdim[lowdim.index.index(ds.index[i])]["state"][-7:-4] for i in range(4)])  # world m
    front = model.normalizer.unpositions(model.backbone.last_keypoints[:, 0, -2:, :3])  # [4, 2, 3]
    # the attention-weighted mean of points on the ball's visible surface: within the ball (a few mm of
    # margin for the depth's float16 and the map cells' averaging)
    error = (front - ball[:, None]).norm(dim=-1)
    assert (error < RADIUS + 0.005).all(), error
    free = model.normalizer.unpositions(model.backbone.last_keypoints[:, 0, 0, :3])  # an unrestricted keypoint
    assert ((free - ball).norm(dim=-1) > RADIUS).all(), (free - ball).norm(dim=-1)
    with pytest.raises(KStarError, match="image_history <= history"):
        build_policy(_cpu("kstar", vit_keypoints=4, vit_keypoint_foreground=2, image_history=3), ds, text.dim)
    with pytest.raises(KStarError, match="vit_keypoint_foreground"):
        build_policy(_cpu("dp-j", vit_keypoints=4, vit_keypoint_foreground=2), ds, text.dim)
