"""LeRobotDataset export/import and ACT HDF5 import (kstar.interop), within kstar's own environment.

LeRobot's own reader and writer on the same datasets: tests/test_lerobot_client.py.
"""

from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import pytest

from kstar.cli import main
from kstar.data.audit import audit
from kstar.data.collect import collect
from kstar.data.keyframes import keyframe_discovery
from kstar.data.store import EpisodeStore
from kstar.exceptions import DatasetError, OutputError
from kstar.interop import features as F
from kstar.interop.export import export_store
from kstar.interop.importer import import_dataset
from kstar.interop.parquet import read_table
from tiny import read_episodes

CAMS = ("front", "wrist_left")
SIZE = 32
#: SVT-AV1 at crf 20 on 32 px frames of these scenes: measured mean absolute error 1.1 to 1.5 levels
RGB_MEAN_ERROR = 3.0


@pytest.fixture
def store(robot_only_store):
    return robot_only_store


def assert_same_store(a, b):
    """Every step array, keyframe, frame step, seed, instruction, depth and calibration equal bit for bit;
    the RGB frames within the codec's error."""
    for ea, eb in zip(read_episodes(a), read_episodes(b), strict=True):
        assert (ea.seed, ea.instruction, ea.task) == (eb.seed, eb.instruction, eb.task)
        assert ea.steps.keys() == eb.steps.keys()
        for k in ea.steps:
            assert ea.steps[k].dtype == eb.steps[k].dtype and np.array_equal(ea.steps[k], eb.steps[k]), k
        assert np.array_equal(ea.keyframes, eb.keyframes) and np.array_equal(ea.frame_steps, eb.frame_steps)
        for cam in CAMS:
            for k in ("depth", "extrinsics", "intrinsics"):
                assert np.array_equal(ea.cameras[cam][k], eb.cameras[cam][k]), (cam, k)
            err = np.abs(ea.cameras[cam]["rgb"].astype(int) - eb.cameras[cam]["rgb"].astype(int))
            assert err.mean() < RGB_MEAN_ERROR, (cam, err.mean())


@pytest.mark.parametrize("fmt", ["lerobot-v3", "lerobot-v2.1"])
def test_export_then_import_gives_the_store_back(store, tmp_path, fmt):
    report = export_store(store, tmp_path / "ds", fmt)
    eps = read_episodes(store)
    assert report.episodes == 2 and report.frames == sum(e.length for e in eps) and report.fps == 20
    info = json.loads((tmp_path / "ds/meta/info.json").read_text())
    assert info["codebase_version"] == {"lerobot-v3": "v3.0", "lerobot-v2.1": "v2.1"}[fmt]
    assert info["total_frames"] == report.frames and info["robot_type"] == "panda_pair"
    assert info["features"]["observation.state"]["names"][:8] == [f"left_panda_joint{i}" for i in range(1, 8)] + [
        "left_gripper"
    ]
    back = import_dataset(tmp_path / "ds", tmp_path / "back", "panda_pair")
    assert (back.task, back.episodes, back.frames, back.cameras) == ("lift_ball", 2, report.frames, list(CAMS))
    assert_same_store(store, tmp_path / "back")
    assert audit(EpisodeStore.open(tmp_path / "back")) == []
    assert not (tmp_path / "ds.partial").exists() and not (tmp_path / "back.partial").exists()


def test_exported_frames_hold_the_last_rendered_frame_and_stats_are_the_data_s(store, tmp_path):
    export_store(store, tmp_path / "ds")
    info = json.loads((tmp_path / "ds/meta/info.json").read_text())
    table = read_table(tmp_path / "ds/data/chunk-000/file-000.parquet", info["features"])
    ep = read_episodes(store)[0]
    rows = table["episode_index"] == 0
    recorded = table[F.FRAME_RECORDED][rows]
    assert np.array_equal(np.flatnonzero(recorded), ep.frame_steps)
    step = int(ep.frame_steps[1]) + 1  # the step after a rendered frame shows that frame
    assert not recorded[step]
    assert np.array_equal(table["observation.depth.front"][rows][step], ep.cameras["front"]["depth"][1])
    state = table["observation.state"][rows]
    assert np.array_equal(state[:, :7], ep.steps["joint_positions"][:, :7])
    assert np.allclose(state[:, 7], ep.steps["gripper_opening"][:, 0] / 0.08)
    assert np.array_equal(table["action"][rows][:, 15], ep.steps["gripper_command"][:, 1].astype(np.float32))
    stats = json.loads((tmp_path / "ds/meta/stats.json").read_text())
    assert np.allclose(stats["observation.state"]["mean"], table["observation.state"].astype(np.float64).mean(0))
    assert stats["observation.state"]["count"] == [len(table["index"])]
    assert np.array_equal(table["index"], np.arange(len(table["index"])))


def _write_act(path, episodes, gripper_range, state_dim=None, nan_at=None, velocity=True):
    """Episodes in ACT's HDF5 layout (record_sim_episodes.py): qpos, qvel, images, action."""
    path.mkdir(parents=True, exist_ok=True)
    for i, ep in enumerate(episodes):
        s = ep.steps
        qpos = F.pack(s["joint_positions"], s["gripper_opening"] / np.float32(gripper_range), (7, 7))
        action = F.pack(s["commanded_joints"], s["gripper_command"].astype(np.float32), (7, 7))
        if state_dim is not None:
            qpos, action = qpos[:, :state_dim], action[:, :state_dim]
        if nan_at is not None:
            qpos[nan_at, 3] = np.nan
        with h5py.File(path / f"episode_{i}.hdf5", "w") as h:
            h.attrs["sim"] = True
            h.create_dataset("observations/qpos", data=qpos)
            if velocity:
                h.create_dataset(
                    "observations/qvel", data=F.pack(s["joint_velocities"], np.zeros((ep.length, 2)), (7, 7))
                )
            held = F.held_frames(ep.frame_steps, ep.length)
            h.create_dataset("observations/images/front", data=ep.cameras["front"]["rgb"][held])
            h.create_dataset("action", data=action)


def test_act_hdf5_import_derives_what_the_recording_lacks(store, tmp_path):
    eps = read_episodes(store)
    _write_act(tmp_path / "act", eps, 0.08)
    report = import_dataset(tmp_path / "act", tmp_path / "back", "panda_pair", task="lift_ball", cameras="none", fps=20)
    assert (report.format, report.episodes, report.cameras) == ("act-hdf5", 2, [])
    back = read_episodes(tmp_path / "back")
    assert [b.seed for b in back] == [0, 1]  # HDF5 files carry no seed: the episode's index is its seed
    for a, b in zip(eps, back, strict=True):
        assert np.array_equal(a.steps["joint_positions"], b.steps["joint_positions"])
        assert np.array_equal(a.steps["commanded_joints"], b.steps["commanded_joints"])
        assert np.array_equal(a.steps["joint_velocities"], b.steps["joint_velocities"])
        assert np.array_equal(a.steps["gripper_command"], b.steps["gripper_command"])
        assert np.array_equal(a.steps["gripper_open"], b.steps["gripper_open"])
        assert np.allclose(a.steps["gripper_opening"], b.steps["gripper_opening"], atol=1e-7)
        # tool poses by FK of the recorded joints: the simulator measured the same tool sites
        assert np.abs(a.steps["tool_poses"][..., :3] - b.steps["tool_poses"][..., :3]).max() < 2e-3
        assert (
            np.abs(np.abs((a.steps["tool_poses"][..., 3:] * b.steps["tool_poses"][..., 3:]).sum(-1)) - 1).max() < 1e-3
        )
        assert np.array_equal(b.keyframes, keyframe_discovery(a.steps["joint_velocities"], a.steps["gripper_open"]))
        assert np.array_equal(b.keyframes, a.keyframes)
        assert b.instruction == "lift ball"
    # without recorded velocities: the central difference of the joints at 20 Hz
    _write_act(tmp_path / "act2", eps[:1], 0.08, velocity=False)
    import_dataset(tmp_path / "act2", tmp_path / "back2", "panda_pair", cameras="none", fps=20)
    b = read_episodes(tmp_path / "back2")[0]
    expected = np.gradient(eps[0].steps["joint_positions"].astype(np.float64), 0.05, axis=0)
    assert np.allclose(b.steps["joint_velocities"], expected, atol=1e-5)
    assert EpisodeStore.open(tmp_path / "back2").meta["task"] == "imported"


def test_bad_input_is_one_line_and_leaves_nothing(store, tmp_path):
    eps = read_episodes(store)
    cases = []
    _write_act(tmp_path / "short", eps[:1], 0.08, state_dim=14)
    cases.append((tmp_path / "short", {"cameras": "none"}, "has 14 values per frame; robot 'panda_pair' has 14 joints"))
    _write_act(tmp_path / "nan", eps[:1], 0.08, nan_at=5)
    cases.append((tmp_path / "nan", {"cameras": "none"}, "observation.state is not finite at frame 5"))
    _write_act(tmp_path / "nodepth", eps[:1], 0.08)
    cases.append((tmp_path / "nodepth", {}, "camera 'front' has no observation.depth.front"))
    cases.append((tmp_path / "nodepth", {"cameras": "top"}, "the dataset has no camera 'top'; it has front"))
    export_store(store, tmp_path / "ds")
    cases.append((tmp_path / "ds", {"robot": "aloha"}, "was exported from robot 'panda_pair', not 'aloha'"))
    broken = tmp_path / "broken"
    shutil.copytree(tmp_path / "ds", broken)
    data = broken / "data/chunk-000/file-000.parquet"
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    cases.append((broken, {}, "the data file is unreadable"))
    cases.append((tmp_path / "missing", {}, "does not exist"))
    cases.append(
        (
            tmp_path / "nodepth/episode_0.hdf5",
            {"robot": "aloha", "cameras": "none"},
            "16 values per frame; robot 'aloha'",
        )
    )
    for source, kw, message in cases:
        out = tmp_path / "out"
        with pytest.raises(DatasetError) as err:
            import_dataset(source, out, kw.pop("robot", "panda_pair"), fps=20, **kw)
        assert message in str(err.value) and "\n" not in str(err.value), (source, str(err.value))
        assert not out.exists() and not (tmp_path / "out.partial").exists()
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("keep me")
    with pytest.raises(OutputError, match="exists and is not empty"):
        export_store(store, tmp_path / "full")
    with pytest.raises(OutputError, match="exists and is not empty"):
        import_dataset(tmp_path / "ds", tmp_path / "full", "panda_pair")
    assert (tmp_path / "full" / "x").read_text() == "keep me"
    with pytest.raises(DatasetError, match="unknown export format 'hdf5'"):
        export_store(store, tmp_path / "h", "hdf5")


def test_cli_export_and_import_with_json(store, tmp_path, capsys):
    assert (
        main(["export", str(store), "--out", str(tmp_path / "ds"), "--format", "lerobot-v2.1", "--json", "--quiet"])
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert (out["format"], out["episodes"], out["cameras"]) == ("lerobot-v2.1", 2, list(CAMS))
    assert len(list((tmp_path / "ds/videos/chunk-000").glob("*/episode_*.mp4"))) == 4
    code = main(["import", str(tmp_path / "ds"), "--out", str(tmp_path / "st"), "--robot", "panda_pair",
                 "--cameras", "front=wrist_right", "--json", "--quiet"])  # fmt: skip
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["cameras"] == ["wrist_right"] and out["format"] == "lerobot-v2.1"
    assert EpisodeStore.open(tmp_path / "st").meta["cameras"] == ["wrist_right"]
    assert main(["import", str(tmp_path / "ds"), "--out", str(tmp_path / "st2"), "--robot", "aloha"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: " + err[0][7:]] and "pass --robot panda_pair" in err[0]


#: lerobot's ALOHA datasets (e.g. lerobot/aloha_sim_transfer_cube_human, meta/info.json): the state's names
LEROBOT_ALOHA_NAMES = [
    f"{side}_{j}"
    for side in ("left", "right")
    for j in ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper")
]


def test_aloha_exports_with_lerobots_aloha_names_at_50_hz_and_comes_back(tmp_path):
    collect("aloha_transfer_cube", 1, tmp_path / "aloha", seed=0, cameras=(), robot_only=True)
    report = export_store(tmp_path / "aloha", tmp_path / "ds")
    info = json.loads((tmp_path / "ds/meta/info.json").read_text())
    assert (report.fps, info["fps"], info["robot_type"], info["video_path"]) == (50, 50, "aloha", None)
    assert info["features"]["observation.state"]["names"] == LEROBOT_ALOHA_NAMES
    assert info["features"]["action"]["names"] == LEROBOT_ALOHA_NAMES
    import_dataset(tmp_path / "ds", tmp_path / "back", "aloha")
    a, b = read_episodes(tmp_path / "aloha")[0], read_episodes(tmp_path / "back")[0]
    for k in a.steps:
        assert np.array_equal(a.steps[k], b.steps[k]), k
    assert np.array_equal(a.keyframes, b.keyframes) and np.array_equal(a.frame_steps, b.frame_steps)
    meta = EpisodeStore.open(tmp_path / "back").meta
    assert (meta["task"], meta["robot"], meta["cameras"], meta["fps"]) == ("aloha_transfer_cube", "aloha", [], 50)


def test_rates_and_gripper_ranges_are_the_simulators():
    import inspect

    from kstar.sim.aloha import PHYSICS_STEPS, AlohaTaskEnv
    from kstar.sim.env import BimanualTaskEnv

    assert F.GRIPPER_RANGE == {"panda_pair": BimanualTaskEnv.gripper_range, "aloha": AlohaTaskEnv.gripper_range}
    panda_hz = inspect.signature(BimanualTaskEnv.__init__).parameters["control_freq"].default
    assert F.FPS == {"panda_pair": panda_hz, "aloha": round(1 / (PHYSICS_STEPS * 0.002))}
