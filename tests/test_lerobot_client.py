"""LeRobot's own code on kstar's datasets (issue: bring your own robot's data): its LeRobotDataset reads our
v3.0 export with the hub offline, its v2.1 -> v3.0 converter takes our v2.1 export, and a dataset its
writer made (``LeRobotDataset.create``, ``add_frame``, ``save_episode``) imports into a store.

LeRobot 0.4.4 pins a torch kstar cannot share, so it runs in its own environment (``make lerobot-env``,
``docs/interop.md``): these tests call ``tests/lerobot_client.py`` with that environment's Python
(``KSTAR_LEROBOT_PYTHON`` to use another) and skip, saying why, where it is not built.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from kstar.interop import features as F
from kstar.interop.export import export_store
from kstar.interop.importer import import_dataset
from kstar.robots import load_robot
from tiny import read_episodes

ROOT = Path(__file__).resolve().parents[1]
CLIENT = Path(__file__).with_name("lerobot_client.py")
PYTHON = Path(os.environ.get("KSTAR_LEROBOT_PYTHON", ROOT / ".venv-lerobot" / "bin" / "python"))
CAMS = ("front", "wrist_left")
SIZE = 32
#: what the tests import there: LeRobot's dataset class and video decoder, the wire of kstar.baselines.lerobot_server
PROBE = "from lerobot.datasets.lerobot_dataset import LeRobotDataset; import torchcodec, msgpack, websockets"
RGB_MEAN_ERROR = 3.0  # levels of 255: SVT-AV1 at crf 20 (our export) and LeRobot's crf 30 (its writer)


@cache
def _missing() -> str | None:
    if not PYTHON.exists():
        return f"the LeRobot environment is not built ({PYTHON} is missing): run `make lerobot-env`"
    probe = subprocess.run(
        [str(PYTHON), "-c", PROBE],
        capture_output=True,
        text=True,
    )
    if probe.returncode:
        return f"the LeRobot environment at {PYTHON} does not import lerobot: {probe.stderr.strip().splitlines()[-1]}"
    return None


@pytest.fixture(autouse=True)
def _needs_lerobot():
    if _missing():
        pytest.skip(_missing())


def client(*args) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV"))}
    run = subprocess.run([str(PYTHON), str(CLIENT), *map(str, args)], capture_output=True, text=True, env=env,
                         timeout=600)  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout.strip().splitlines()[-1])


@pytest.fixture
def store(robot_only_store):
    return robot_only_store


def _check_read(read: dict, frames_npz: Path, eps) -> None:
    got = np.load(frames_npz)
    assert read["frames"] == sum(e.length for e in eps) and read["episodes"] == len(eps) and read["fps"] == 20
    assert read["tasks"] == ["lift the ball"] and read["robot_type"] == "panda_pair"
    assert read["cameras"] == [F.IMAGE_KEY.format(camera=c) for c in CAMS]
    start = 0
    for i, ep in enumerate(eps):
        rows = slice(start, start + ep.length)
        s = ep.steps
        assert np.array_equal(got["episode_index"][rows], np.full(ep.length, i))
        assert np.array_equal(got["frame_index"][rows], np.arange(ep.length))
        state, action = got["state"][rows], got["action"][rows]
        joints, grip = F.unpack(state, (7, 7))
        assert np.array_equal(joints, s["joint_positions"])  # bit for bit, as LeRobot serves them
        assert np.array_equal(grip, s["gripper_opening"] / np.float32(0.08))
        targets, command = F.unpack(action, (7, 7))
        assert np.array_equal(targets, s["commanded_joints"]) and np.array_equal(command == 1.0, s["gripper_command"])
        for cam in CAMS:
            rgb = got[F.IMAGE_KEY.format(camera=cam)][rows][ep.frame_steps]
            err = np.abs(rgb.astype(int) - ep.cameras[cam]["rgb"].astype(int)).mean()
            assert err < RGB_MEAN_ERROR, (cam, err)
            depth = got[F.DEPTH_KEY.format(camera=cam)][rows][ep.frame_steps]
            assert np.array_equal(depth, ep.cameras[cam]["depth"].astype(np.float32))
        start += ep.length


def test_lerobot_reads_our_v3_export(store, tmp_path):
    export_store(store, tmp_path / "ds", "lerobot-v3")
    read = client("read", tmp_path / "ds", tmp_path / "frames.npz")
    assert read["version"] == "v3.0"
    assert read["state_names"][7::8] == ["left_gripper", "right_gripper"]
    _check_read(read, tmp_path / "frames.npz", read_episodes(store))


def test_lerobot_converts_our_v21_export_and_reads_it(store, tmp_path):
    root = tmp_path / "local" / "lift21"
    export_store(store, root, "lerobot-v2.1")
    client("convert", root)
    read = client("read", root, tmp_path / "frames.npz")
    assert read["version"] == "v3.0"
    _check_read(read, tmp_path / "frames.npz", read_episodes(store))


def test_a_dataset_lerobot_wrote_imports(store, tmp_path):
    eps = read_episodes(store)
    arrays = {}
    for e, ep in enumerate(eps):
        s, held = ep.steps, F.held_frames(ep.frame_steps, ep.length)
        arrays[f"ep{e}_state"] = F.pack(s["joint_positions"], s["gripper_opening"] / np.float32(0.08), (7, 7))
        arrays[f"ep{e}_action"] = F.pack(s["commanded_joints"], s["gripper_command"].astype(np.float32), (7, 7))
        arrays[f"ep{e}_velocity"] = s["joint_velocities"]
        for cam in CAMS:
            c = ep.cameras[cam]
            arrays[f"ep{e}_{cam}_rgb"] = c["rgb"][held]
            arrays[f"ep{e}_{cam}_depth"] = c["depth"][held]
            arrays[f"ep{e}_{cam}_extrinsics"] = c["extrinsics"][held]
            arrays[f"ep{e}_{cam}_intrinsics"] = c["intrinsics"]
    robot_names = F.state_names(load_robot("panda_pair"))
    meta = {"state_dim": 16, "joints": 14, "cameras": list(CAMS), "size": SIZE, "fps": 20, "robot": "panda_pair",
            "episodes": len(eps), "instruction": eps[0].instruction, "names": robot_names}  # fmt: skip
    np.savez(tmp_path / "in.npz", meta=json.dumps(meta), **arrays)
    written = client("write", tmp_path / "in.npz", tmp_path / "theirs")
    assert written == {"frames": sum(e.length for e in eps), "episodes": 2}

    report = import_dataset(tmp_path / "theirs", tmp_path / "back", "panda_pair", task="lift_ball")
    assert (report.format, report.episodes, report.cameras) == ("lerobot-v3.0", 2, list(CAMS))
    for a, b in zip(eps, read_episodes(tmp_path / "back"), strict=True):
        for key in ("joint_positions", "commanded_joints", "joint_velocities", "gripper_command", "gripper_open"):
            assert np.array_equal(a.steps[key], b.steps[key]), key
        assert np.abs(a.steps["tool_poses"][..., :3] - b.steps["tool_poses"][..., :3]).max() < 1e-6
        assert np.array_equal(a.keyframes, b.keyframes)  # PerAct2's discovery on the same velocities and grippers
        assert b.instruction == a.instruction
        # frames every 10th step and at keyframes, as collect keeps them: the same steps as the store's
        assert np.array_equal(a.frame_steps, b.frame_steps)
        for cam in CAMS:
            assert np.array_equal(a.cameras[cam]["depth"], b.cameras[cam]["depth"])
            assert np.array_equal(a.cameras[cam]["extrinsics"], b.cameras[cam]["extrinsics"])
            err = np.abs(a.cameras[cam]["rgb"].astype(int) - b.cameras[cam]["rgb"].astype(int)).mean()
            assert err < RGB_MEAN_ERROR, (cam, err)


@pytest.fixture(scope="module")
def act_run(robot_only_store, tmp_path_factory):
    """LeRobot's own trainer's tiny ACT on our v3.0 export of the two lift_ball demos: (client reply, run)."""
    if _missing():
        pytest.skip(_missing())
    tmp = tmp_path_factory.mktemp("act")
    export_store(robot_only_store, tmp / "ds", "lerobot-v3")
    return client("act", tmp / "ds", tmp / "act"), tmp / "act"


def test_lerobots_own_trainer_trains_act_on_our_export(act_run, store):
    """lerobot-train (its ACT) runs on our v3.0 export and its loader and processors then answer a frame: an
    action in our export's units (joint targets in radians near the demonstration's, a gripper command)."""
    got, _ = act_run
    assert len(got["losses"]) == 8 and got["losses"][-1] < got["losses"][0]
    assert {"observation.state", "observation.gripper_open", "observation.images.front"} <= set(got["inputs"])
    assert "model.safetensors" in got["files"] and "config.json" in got["files"]
    action = np.asarray(got["action"])
    first = read_episodes(store)[0].steps["commanded_joints"]
    assert action.shape == (16,) and np.all(np.isfinite(action))
    # unnormalised by our stats: within the demonstrations' joint range, not in standardised units
    joints, _ = F.unpack(action[None], (7, 7))
    assert np.abs(joints[0] - first.mean(0)).max() < 3 * first.std(0).max() + 0.5


def test_our_evaluator_runs_lerobots_act_through_the_lerobot_server(act_run, store):
    """kstar.baselines.lerobot_server (in LeRobot's environment) serves that ACT on our protocol; kstar's
    evaluator runs it in the simulator one control step per request for 1.5x the longest demonstration, the
    executed targets are the served ones, and a bad request gets an error while the server keeps serving."""
    import socket

    from kstar.evaluate import evaluate_remote
    from kstar.rollout import rollout
    from kstar.serve import RemoteAgent, connect, snapshot_request
    from kstar.sim.tasks import make_env

    _, run = act_run
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV"))}
    env["PYTHONPATH"] = str(ROOT / "src")
    model = run / "checkpoints" / "000008" / "pretrained_model"
    cmd = [str(PYTHON), "-m", "kstar.baselines.lerobot_server", "--checkpoint", str(model), "--port", str(port)]
    log = (run / "server.log").open("w")  # a file, not a pipe: a pipe nobody reads can fill and block the server
    server = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        uri = f"ws://127.0.0.1:{port}"
        longest = max(e.length for e in read_episodes(store))
        summary = evaluate_remote(uri, "lift_ball", episodes=1, seed=150_000)
        assert summary["policy"] == "act" and summary["episodes"] == 1
        assert summary["decisions_per_episode"] == -(-3 * longest // 2)
        c = connect(uri)
        meta = c.get_server_metadata()
        assert (meta["action_space"], meta["dof"], meta["gripper_range"]) == ("joint_trajectory", [7, 7], 0.08)
        agent = RemoteAgent(c)
        sim = make_env("lift_ball", image_size=meta["image_size"])
        sent = []
        sim_step = sim.step_joints
        sim.step_joints = lambda q, g: (sent.append(np.array(q)), sim_step(q, g))[1]
        rollout(agent, sim, 150_000, max_decisions=25)
        served, _ = F.unpack(np.concatenate([np.asarray(r["actions"]) for r in agent.replies]), (7, 7))
        assert len(sent) == len(agent.replies) and np.allclose(np.asarray(sent), served, atol=1e-6)
        bad = snapshot_request(sim.observation(), meta)
        bad["observation/state"] = np.zeros(3, np.float32)
        with pytest.raises(RuntimeError, match="observation/state has shape"):
            c.infer(bad)
        assert np.asarray(c.infer(snapshot_request(sim.observation(), meta))["actions"]).shape == (1, 16)
        sim.close()
    finally:
        server.kill()
        server.wait()
        log.close()


def test_the_client_is_lerobots_own():
    """The tests above run LeRobot's code, not a copy of ours: its package lives in the other environment."""
    out = subprocess.run([str(PYTHON), "-c", "import lerobot, sys; print(lerobot.__file__, sys.prefix)"],
                         capture_output=True, text=True, check=True)  # fmt: skip
    path, prefix = out.stdout.split()
    assert Path(path).is_relative_to(prefix) and Path(prefix).resolve() != Path(sys.prefix).resolve()
    assert not Path(path).is_relative_to(ROOT / "src")


def test_kstar_benchmark_runs_an_act_cell_and_resumes_it(tmp_path, monkeypatch):
    """``kstar benchmark --policies act``: its own store (ACT's camera at every step, robot-only), LeRobot's
    trainer, our evaluator; the report has the cell, and the same command again leaves it as it was."""
    from kstar.benchmark import BenchmarkPlan, cell_dir, run_benchmark
    from kstar.data.store import EpisodeStore
    from kstar.exceptions import KStarError

    monkeypatch.setenv("KSTAR_LEROBOT_PYTHON", str(PYTHON))
    plan = BenchmarkPlan(tasks=("lift_ball",), demos=(1,), policies=("act",), seeds=1, config="cpu", episodes=1,
                         workers=1, act_steps=2, overrides={"image_size": 32})  # fmt: skip
    summary = run_benchmark(plan, tmp_path, progress=False, log=lambda _: None)
    store = EpisodeStore.open(tmp_path / "data" / "lift_ball_act32")
    assert (store.meta["cameras"], store.meta["frame_stride"], store.meta["robot_only"]) == (["overhead"], 1, True)
    run = cell_dir(tmp_path, "lift_ball", 1, "act", 0)
    info = json.loads((run / "run.json").read_text())
    assert (info["policy"], info["step"], info["episodes"], info["tasks"]) == ("act", 2, 1, ["lift_ball"])
    (row,) = summary["cells"]
    longest = store.read(store.episode_names()[0], cameras=False).length
    assert row["policy"] == "act" and row["decisions_per_episode"] == -(-3 * longest // 2)
    stamps = {p: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()}
    run_benchmark(plan, tmp_path, progress=False, log=lambda _: None)
    assert {p: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()} == stamps
    with pytest.raises(KStarError, match="act"):
        run_benchmark(BenchmarkPlan(tasks=("lift_ball",), policies=("acts",)), tmp_path / "x")
