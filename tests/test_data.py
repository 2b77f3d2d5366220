"""Demonstrations: keyframes, the episode store, collection (resume, parallel), the training dataset."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from kstar import scene
from kstar.data.collect import collect
from kstar.data.dataset import KeyframeDataset, history_indices, next_keyframes
from kstar.data.keyframes import keyframe_discovery
from kstar.data.normalize import Normalizer
from kstar.data.store import EpisodeStore
from kstar.exceptions import DatasetError
from kstar.sim.cameras import depth_to_points
from tiny import plain_spec

CAMS = ("overhead", "wrist_left")


@pytest.fixture(scope="module")
def store_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "lift"
    collect("lift_ball", 3, out, seed=0, image_size=32, cameras=CAMS, frame_stride=10)
    return out


def _hand_built(change_at=25, steps=30):
    vel = np.zeros((steps, 14))
    vel[1:10] = 0.5
    vel[15:22] = 0.5
    grip = np.ones((steps, 2), dtype=bool)
    grip[change_at:, 0] = False
    return vel, grip


def test_keyframes_of_a_hand_built_trajectory():
    vel, grip = _hand_built()
    assert keyframe_discovery(vel, grip) == [10, 22, 25, 27, 29]


def test_keyframes_need_both_arms_stopped_and_drop_adjacent_last():
    vel, grip = _hand_built()
    vel[8:24, 9] = 0.5  # the right arm still moves while the left stops at 10 and 22
    assert keyframe_discovery(vel, grip) == [25, 27, 29]  # 24 is not a stop: the gripper changes at 25
    vel, grip = _hand_built(change_at=28)
    assert keyframe_discovery(vel, grip) == [10, 22, 29]  # 28 (gripper) and 29 (last) adjacent: 28 dropped


def test_keyframes_on_real_demos(store_dir):
    store = EpisodeStore.open(store_dir)
    for name in store.episode_names():
        ep = store.read(name, cameras=False)
        assert 3 <= len(ep.keyframes) <= 8
        assert ep.keyframes[-1] == ep.length - 1
        # at each keyframe but the last, both arms are (nearly) still or a gripper changed
        for k in ep.keyframes[:-1]:
            still = np.abs(ep.steps["joint_velocities"][k]).max() <= 0.1
            changed = np.any(ep.steps["gripper_open"][k] != ep.steps["gripper_open"][k - 1])
            assert still or changed


def test_point_cloud_puts_the_table_at_its_height(store_dir):
    store = EpisodeStore.open(store_dir)
    ep = store.read("000000")
    cam = ep.cameras["overhead"]
    pts = depth_to_points(cam["depth"][0].astype(np.float32), cam["intrinsics"], cam["extrinsics"][0].astype(float))
    pts = pts.reshape(-1, 3)
    table = pts[(np.abs(pts[:, 0]) < 0.3) & (pts[:, 1] > -0.7) & (pts[:, 1] < -0.3)]
    assert len(table) > 10
    assert np.max(np.abs(table[:, 2] - scene.TABLE_TOP_Z)) < 0.01


def test_parallel_collection_equals_serial(tmp_path):
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    collect("lift_ball", 2, serial, seed=5, image_size=16, cameras=("front",))
    collect("lift_ball", 2, parallel, seed=5, image_size=16, cameras=("front",), workers=2)
    a, b = EpisodeStore.open(serial), EpisodeStore.open(parallel)
    assert a.seeds() == b.seeds() == [5, 6]
    for name in a.episode_names():
        ea, eb = a.read(name), b.read(name)
        for key in ea.steps:
            np.testing.assert_array_equal(ea.steps[key], eb.steps[key])
        np.testing.assert_array_equal(ea.cameras["front"]["rgb"], eb.cameras["front"]["rgb"])
        np.testing.assert_array_equal(ea.keyframes, eb.keyframes)


def test_killed_collection_resumes_without_duplicates_or_gaps(tmp_path):
    out = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "kstar.cli",
        "collect",
        "--task",
        "lift_ball",
        "--demos",
        "4",
        "--out",
        str(out),
        "--cameras",
        "",
        "--quiet",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline:
        time.sleep(0.2)
        try:
            if len(EpisodeStore.open(out)) >= 1:
                break
        except DatasetError:
            continue
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = len(EpisodeStore.open(out))
    assert 1 <= killed_at < 4
    subprocess.run([*cmd, "--resume"], check=True, capture_output=True)
    store = EpisodeStore.open(out)
    assert store.seeds() == [0, 1, 2, 3]
    assert len(store.episode_names(complete_only=False)) == 4
    fresh = tmp_path / "fresh"
    collect("lift_ball", 4, fresh, cameras=())
    ref = EpisodeStore.open(fresh)
    for name in ref.episode_names():
        np.testing.assert_array_equal(
            ref.read(name).steps["joint_positions"], store.read(name).steps["joint_positions"]
        )


def test_bad_stores_are_refused_naming_the_part(store_dir, tmp_path):
    with pytest.raises(DatasetError, match="not a kstar episode store"):
        EpisodeStore.open(tmp_path)
    with pytest.raises(DatasetError, match="does not exist"):
        EpisodeStore.open(tmp_path / "nothing")
    with pytest.raises(DatasetError, match="robot 'panda_pair', not 'aloha'"):
        EpisodeStore.open(store_dir, robot="aloha")
    with pytest.raises(DatasetError, match="'lift_ball' demos, not 'push_box'"):
        EpisodeStore.open(store_dir, task="push_box")
    broken = tmp_path / "broken"
    shutil.copytree(store_dir, broken)
    shutil.rmtree(broken / "episodes" / "000001" / "joint_velocities")
    with pytest.raises(DatasetError, match="episode 000001 is missing array 'joint_velocities'"):
        EpisodeStore.open(broken).read("000001")
    meta = json.loads((broken / "zarr.json").read_text())
    meta["attributes"]["kstar_store"]["schema_version"] = 99
    (broken / "zarr.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="schema version 99, newer"):
        EpisodeStore.open(broken)
    (broken / "zarr.json").write_text('{"zarr_format": 3, "node_ty')  # truncated by a crash
    with pytest.raises(DatasetError, match="unreadable"):
        EpisodeStore.open(broken)


def test_cli_dataset_info(store_dir):
    proc = subprocess.run(
        [sys.executable, "-m", "kstar.cli", "dataset", "info", str(store_dir), "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    info = json.loads(proc.stdout.strip().splitlines()[-1])
    assert info["task"] == "lift_ball" and info["demos"] == 3 and info["schema_version"] == 2
    assert set(info["keyframes_per_demo"]) == {"min", "mean", "max"}
    assert info["cameras"] == list(CAMS) and info["image_size"] == 32 and info["bytes"] > 0 and info["frames"] > 0
    assert info["episodes_with_digests"] == 3 and info["verified"] == "cheap"
    proc = subprocess.run(
        [sys.executable, "-m", "kstar.cli", "dataset", "info", "/nonexistent"], capture_output=True, text=True
    )
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1


def test_history_and_next_keyframes():
    kf = np.array([10, 22, 25, 29])
    assert history_indices(kf, 5, 2) == [0, 0, 5]
    assert history_indices(kf, 24, 2) == [10, 22, 24]
    assert next_keyframes(kf, 22, 2) == [25, 29]
    assert next_keyframes(kf, 26, 3) == [29, 29, 29]


def test_nearly_constant_state_features_are_not_blown_up(store_dir, panda_pair):
    from kstar.data.dataset import STATE_STD_FLOOR

    ds = KeyframeDataset(store_dir, plain_spec(history=2, chunk=2), panda_pair)
    std = np.asarray(ds.normalizer.state_std)
    raw = np.concatenate(ds._states).std(axis=0)
    assert np.all(std >= STATE_STD_FLOOR) and np.any(raw < STATE_STD_FLOOR)  # the experts keep orientations
    # a state 5 mm / 0.005 off the demonstrations in every feature stays within a few std of them
    state = torch.as_tensor(ds._states[0][0] + 0.005)
    assert ds.normalizer.state(state).abs().max() < 5


def test_dataset_serves_what_the_spec_asks(store_dir, panda_pair, tmp_path):
    spec = plain_spec(history=2, chunk=3, obs_mode="rgbd", cameras=CAMS, image_size=32)
    ds = KeyframeDataset(store_dir, spec, panda_pair, task="lift_ball")
    sample = ds[len(ds) // 2]
    assert sample["joint_history"].shape == (3, 14)
    assert sample["target_pos"].shape == (3, 2, 3) and sample["target_rot6d"].shape == (3, 2, 6)
    assert sample["target_gripper"].shape == (3, 2) and sample["target_joints"].shape == (3, 14)
    assert sample["rgb"].shape == (2, 3, 32, 32) and sample["points"].shape == (2, 3, 32, 32)
    assert sample["instruction"] == "lift the ball"
    assert torch.all(sample["target_joints"].abs() <= 1.0 + 1e-6)
    # the next keyframe's position is the stored tool pose there
    ep = ds.episodes[sample["episode"]]
    k = next_keyframes(ep.keyframes, sample["step"], 1)[0]
    pos = ds.normalizer.unpositions(sample["target_pos"][0])
    np.testing.assert_allclose(pos.numpy(), ep.steps["commanded_tool_poses"][k][:, :3], atol=1e-5)
    # away from contact, commanded and measured tool poses agree
    assert np.abs(ep.steps["commanded_tool_poses"][0] - ep.steps["tool_poses"][0]).max() < 1e-4
    loader = DataLoader(ds, batch_size=8, shuffle=True, num_workers=2)
    batch = next(iter(loader))
    assert batch["state"].shape[0] == 8 and torch.isfinite(batch["state"]).all()
    lowdim = KeyframeDataset(store_dir, plain_spec(history=2, chunk=2), panda_pair)
    assert len(lowdim) > len(ds) and "rgb" not in lowdim[0]
    ds.normalizer.save(tmp_path / "stats.json")
    assert Normalizer.load(tmp_path / "stats.json") == ds.normalizer
    with pytest.raises(DatasetError, match="missing"):
        Normalizer.load(tmp_path / "none.json")


def test_the_dataset_serves_raw_observations_that_the_processor_normalises(store_dir, panda_pair):
    """One observation path: raw values out of the dataset, the checkpoint's statistics applied by the
    policy's ObservationProcessor (kstar.data.observation)."""
    from kstar.data.dataset import state_vector
    from kstar.data.observation import ObservationProcessor

    spec = plain_spec(history=2, chunk=2, obs_mode="rgbd", cameras=CAMS, image_size=32)
    ds = KeyframeDataset(store_dir, spec, panda_pair, task="lift_ball")
    sample = ds[3]
    ep, step = ds.episodes[sample["episode"]], sample["step"]
    s = ep.steps
    raw = state_vector(
        s["joint_positions"][step], s["gripper_open"][step], s["tool_poses"][step], s["object_state"][step]
    )
    np.testing.assert_array_equal(sample["state"].numpy(), raw)
    assert sample["rgb"].dtype == torch.uint8 and sample["points"].dtype == torch.float16
    batch = {k: (v.unsqueeze(0) if torch.is_tensor(v) else [v]) for k, v in sample.items()}
    out = ObservationProcessor(ds.normalizer)(batch)
    norm = ds.normalizer
    mean, std = torch.tensor(norm.state_mean), torch.tensor(norm.state_std)
    torch.testing.assert_close(out["state"][0], (sample["state"] - mean) / std)
    torch.testing.assert_close(out["rgb"][0], sample["rgb"].float() / 255)
    lo, hi = torch.tensor(norm.position_low)[:, None, None], torch.tensor(norm.position_high)[:, None, None]
    torch.testing.assert_close(out["points"][0], 2 * (sample["points"].float() - lo) / (hi - lo) - 1)
    for key in ("joint_history", "target_pos", "target_joints"):  # the processor touches only the inputs
        assert torch.equal(out[key], batch[key])
    assert torch.equal(batch["state"][0], sample["state"])  # and leaves the batch it was given alone


def test_point_clip_clamps_only_the_points_far_outside_the_workspace(panda_pair):
    from kstar.data.normalize import Normalizer
    from kstar.data.observation import ObservationProcessor
    from kstar.policy import preset

    lo, hi = panda_pair.workspace_bounds
    norm = Normalizer(lo.tolist(), hi.tolist(), [0.0], [1.0], [0.0], [1.0])
    points = torch.tensor(np.stack([(lo + hi) / 2, hi, hi + 83.0 * (hi - lo)]).T[:, :, None]).half()  # [3, 3, 1]
    batch = {"rgb": torch.zeros(1, 1, 3, 3, 1, dtype=torch.uint8), "points": points[None, None]}
    plain = ObservationProcessor(norm)(batch)["points"][0, 0, :, :, 0]
    clipped = ObservationProcessor(norm, point_clip=2.0)(batch)["points"][0, 0, :, :, 0]
    torch.testing.assert_close(clipped[:, :2], plain[:, :2])  # the box's centre and corner: untouched
    assert plain[:, 2].min() > 100 and torch.equal(clipped[:, 2], torch.full((3,), 2.0))  # the far plane: clamped
    assert preset("cpu").point_clip == preset("paper").point_clip == 2.0 and preset("lowdim").point_clip == 0


def test_keyframe_merge_serves_a_subset_of_the_heuristic_keyframes(store_dir, panda_pair):
    exact = KeyframeDataset(store_dir, plain_spec(), panda_pair, task="lift_ball")
    merged = KeyframeDataset(store_dir, plain_spec(keyframe_merge=0.05), panda_pair, task="lift_ball")
    for a, b in zip(exact.episodes, merged.episodes, strict=True):
        assert set(b.keyframes) <= set(a.keyframes) and b.keyframes[-1] == a.keyframes[-1]
        moves = np.linalg.norm(np.diff(b.steps["tool_poses"][b.keyframes, :, :3], axis=0), axis=-1).max(-1)
        grip_changed = np.any(np.diff(b.steps["gripper_open"][b.keyframes].astype(int), axis=0) != 0, axis=-1)
        assert np.all((moves >= 0.05) | grip_changed)  # no two kept keyframes are near-duplicates
    assert sum(len(e.keyframes) for e in merged.episodes) < sum(len(e.keyframes) for e in exact.episodes)
    assert len(merged) == len(exact)  # the same samples (every step before the last keyframe), other targets


def test_keyframe_samples_are_the_states_where_the_closed_loop_decides(store_dir, panda_pair):
    every = KeyframeDataset(store_dir, plain_spec(), panda_pair, task="lift_ball")
    at_keys = KeyframeDataset(store_dir, plain_spec(keyframe_samples=True), panda_pair, task="lift_ball")
    for e, ep in enumerate(at_keys.episodes):
        steps = [s for i, s in at_keys.index if i == e]
        assert steps == [0, *[int(k) for k in ep.keyframes[:-1]]]
    assert set(at_keys.index) < set(every.index)
    i = at_keys.index.index((0, int(at_keys.episodes[0].keyframes[0])))
    j = every.index.index((0, int(every.episodes[0].keyframes[0])))
    for key in ("state", "joint_history", "target_pos", "target_joints"):  # the same sample, fewer of them
        assert torch.equal(at_keys[i][key], every[j][key])
