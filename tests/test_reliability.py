"""Nothing lost, nothing silently wrong: damaged stores, bad robot descriptions, one-line errors.

Each case of ``docs/reliability.md`` has a test here (or names the test elsewhere).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from kstar.data.collect import collect
from kstar.data.dataset import KeyframeDataset
from kstar.data.store import STAGING, EpisodeStore
from kstar.exceptions import DatasetError, RobotDescriptionError
from kstar.robots import load_robot
from tiny import plain_spec

CLI = [sys.executable, "-m", "kstar.cli"]
ROBOSUITE = Path(__import__("robosuite").__file__).parent / "models" / "assets"
CAMS = ("wrist_left",)


def _cli(*args: str, timeout: int = 300) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout)


def _one_line_error(proc: subprocess.CompletedProcess, *needles: str) -> str:
    lines = proc.stderr.strip().splitlines()
    errors = [line for line in lines if line.startswith("error:")]
    assert proc.returncode == 2, proc.stderr
    assert len(errors) == 1 and "Traceback" not in proc.stderr and "usage:" not in proc.stderr, proc.stderr
    for needle in needles:
        assert needle in errors[0], errors[0]
    return errors[0]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    out = tmp_path_factory.mktemp("rel") / "lift"
    collect("lift_ball", 2, out, seed=0, image_size=16, cameras=CAMS, frame_stride=20)
    return out


@pytest.fixture
def copy(store, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(store, dst)
    return dst


def _chunks(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.name != "zarr.json")


# ---------------------------------------------------------------------------------------- stores
def test_new_episodes_carry_digests_and_verify(store):
    s = EpisodeStore.open(store)
    assert s.meta["schema_version"] == 2
    for n in s.episode_names():
        attrs = s.episode_attrs(n)
        assert len(attrs["digests"]) == len(attrs["chunks"]) == len(s._expected_arrays())
        s.verify(n, full=True)
    assert not (store / STAGING).exists() or not any((store / STAGING).iterdir())


def test_a_missing_chunk_is_refused_not_read_as_zeros(copy, panda_pair):
    (chunk,) = _chunks(copy / "episodes" / "000001" / "tool_poses")
    chunk.unlink()
    _one_line_error(_cli("dataset", "info", str(copy)), "episode 000001", "'tool_poses'", "kstar collect --resume")
    with pytest.raises(DatasetError, match="episode 000001: array 'tool_poses' has 0 of its 1 chunk files"):
        KeyframeDataset(copy, plain_spec(), panda_pair)
    proc = _cli("train", "--task", "lift_ball", "--data", str(copy), "--out", str(copy.parent / "run"), "--steps", "1")
    _one_line_error(proc, "'tool_poses'")
    assert not (copy.parent / "run" / "model.safetensors").exists()


def test_a_truncated_chunk_is_refused_in_one_line(copy, store, panda_pair):
    step_chunk = _chunks(copy / "episodes" / "000000" / "joint_positions")[0]
    step_chunk.write_bytes(step_chunk.read_bytes()[:20])
    _one_line_error(_cli("dataset", "info", str(copy)), "episode 000000", "'joint_positions'")
    # a camera chunk: present, so the cheap check passes; --verify and the frame cache read it
    shutil.rmtree(copy / "episodes" / "000000")
    shutil.copytree(store / "episodes" / "000000", copy / "episodes" / "000000")
    rgb = _chunks(copy / "episodes" / "000001" / "cameras" / "wrist_left" / "rgb")[-1]
    data = bytearray(rgb.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte
    rgb.write_bytes(bytes(data))
    assert _cli("dataset", "info", str(copy)).returncode == 0
    _one_line_error(_cli("dataset", "info", str(copy), "--verify"), "episode 000001", "'cameras/wrist_left/rgb'")
    spec = plain_spec(obs_mode="rgbd", cameras=CAMS, image_size=16)
    with pytest.raises(DatasetError, match="episode 000001 array 'cameras/wrist_left/rgb'"):
        KeyframeDataset(copy, spec, panda_pair)


def test_resume_recollects_a_partly_deleted_last_episode(copy, store):
    before = EpisodeStore.open(store).episode_attrs("000001")["digests"]
    for name in ("tool_poses", "object_state"):
        shutil.rmtree(copy / "episodes" / "000001" / name)
    _one_line_error(_cli("dataset", "info", str(copy)), "missing array")
    proc = _cli("collect", "--task", "lift_ball", "--demos", "2", "--out", str(copy), "--image-size", "16",
                "--cameras", ",".join(CAMS), "--frame-stride", "20", "--resume", "--json", "--quiet")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert [d["episode"] for d in report["dropped_damaged"]] == ["000001"] and report["recollected"] == ["000001"]
    s = EpisodeStore.open(copy)
    assert s.episode_names() == ["000000", "000001"] and s.seeds() == [0, 1]
    s.verify("000001", full=True)
    assert s.episode_attrs("000001")["digests"] == before  # the expert is deterministic: the same episode


def test_resume_removes_a_half_written_episode(copy):
    s = EpisodeStore.open(copy)
    episode = s.read("000001")
    # a killed write: the staged copy exists, nothing was renamed into episodes/
    s.write(episode, "000002")
    shutil.move(copy / "episodes" / "000002", copy / STAGING / "000002")
    (copy / "episodes" / "000003").mkdir()  # and a folder without metadata
    assert EpisodeStore.open(copy).episode_names() == ["000000", "000001"]
    report = collect("lift_ball", 2, copy, image_size=16, cameras=CAMS, frame_stride=20, resume=True)
    assert report.new_demos == 0 and report.dropped_incomplete == ["000003"]
    folders = sorted(p.name for p in (copy / "episodes").iterdir() if p.is_dir())
    assert not (copy / STAGING).exists() and folders == ["000000", "000001"]


def test_recorded_tool_poses_are_the_fk_of_the_recorded_joints(tmp_path):
    """Tool poses are read after the kinematics are updated: FK of each recorded joint vector matches."""
    for task in ("lift_ball", "aloha_transfer_cube"):
        collect(task, 1, tmp_path / task, cameras=())
        s = EpisodeStore.open(tmp_path / task)
        ep = s.read(s.episode_names()[0], cameras=False)
        robot = load_robot(ep.robot)
        fk = robot.forward_kinematics(torch.as_tensor(ep.steps["joint_positions"], dtype=torch.float64)).tool_poses
        err = np.abs(fk[..., :3, 3].numpy() - ep.steps["tool_poses"][..., :3]).max()
        assert err < 1e-6, (task, err)


# ---------------------------------------------------------------------------------------- outputs and arguments
def test_unwritable_output_and_argument_errors_are_one_line(tmp_path):
    _one_line_error(
        _cli("collect", "--task", "lift_ball", "--demos", "1", "--out", "/proc/kstar/x", "--quiet"),
        "/proc/kstar",
        "cannot be written",
    )
    _one_line_error(_cli("train", "--task", "lift_ball"), "--data", "--out", "kstar train --help")
    _one_line_error(_cli("eval", "--checkpoint", "x", "--task", "lift_ball", "--episodes", "many"), "--episodes")
    _one_line_error(_cli("nonsense"), "invalid choice")
    assert _cli("train", "--help").returncode == 0


# ------------------------------------------------------------------------------- one writer per directory
def test_a_directory_another_live_process_holds_is_refused_and_a_dead_ones_lock_taken_over(tmp_path, other_process):
    from kstar.exceptions import BusyError
    from kstar.locks import DirectoryLock
    from kstar.policy import preset
    from kstar.train import train

    run = tmp_path / "run"
    with DirectoryLock(run, "run directory") as outer:
        assert outer.file.exists() and DirectoryLock(run).acquire()  # the holder may take it again
        inner = DirectoryLock(run)
        inner.acquire()
        inner.release()
        assert outer.file.exists()  # only the outermost holder removes it
    assert not outer.file.exists()
    proc, record = other_process
    outer.file.write_text(json.dumps(record))
    assert not DirectoryLock(run).acquire()
    with pytest.raises(BusyError, match=f"in use by process {proc.pid} .*wait for it to finish"):
        train(preset("lowdim"), tmp_path / "no_store", run, steps=1)  # refused before it reads anything
    assert not run.exists()
    proc.kill()
    proc.wait()
    with DirectoryLock(run):  # its process is gone: the stale lock is taken over
        assert json.loads(outer.file.read_text())["pid"] != proc.pid


def test_a_store_being_collected_by_another_process_is_refused_in_one_line(tmp_path, other_process):
    out = tmp_path / "store"
    (tmp_path / ".store.lock").write_text(json.dumps(other_process[1]))
    _one_line_error(
        _cli("collect", "--task", "lift_ball", "--demos", "1", "--out", str(out), "--quiet"), "in use by process"
    )
    assert not out.exists()


# ---------------------------------------------------------------------------------------- robot descriptions
def _description(tmp_path: Path, file: Path, end: str, root: str = "", name: str = "d.json") -> Path:
    arm = {"file": str(file), "end": end, "root": root}
    path = tmp_path / name
    path.write_text(json.dumps({"name": "two", "arms": [arm, {**arm, "base": {"pos": [1.2, 0, 0]}}]}))
    return path


def test_mjcf_with_meshes_in_subfolders_loads(tmp_path):
    ur5e = ROBOSUITE / "robots" / "ur5e" / "robot.xml"
    robot = load_robot(_description(tmp_path, ur5e, "wrist_3_link", "base"))
    assert robot.n_joints == 12 and np.all(robot.upper > robot.lower)
    fk = robot.forward_kinematics(torch.zeros(1, 12, dtype=torch.float64))
    assert torch.isfinite(fk.tool_poses).all()


def test_bad_descriptions_are_refused_naming_the_problem(tmp_path):
    panda = ROBOSUITE / "bullet_data" / "panda_description" / "urdf" / "panda_arm_hand.urdf"
    text = panda.read_text()
    not_robot = tmp_path / "scene.urdf"
    not_robot.write_text("<scene><thing/></scene>")
    with pytest.raises(RobotDescriptionError, match="not a URDF robot description .*<scene>"):
        load_robot(_description(tmp_path, not_robot, "panda_link7"))
    zero = tmp_path / "zero.urdf"
    zero.write_text(text.replace('<axis xyz="0 0 1"/>', '<axis xyz="0 0 0"/>', 1))
    with pytest.raises(RobotDescriptionError, match="joint 'panda_joint1' .* axis"):
        load_robot(_description(tmp_path, zero, "panda_link7"))
    inverted = tmp_path / "inverted.urdf"
    inverted.write_text(text.replace('lower="-2.8973" upper="2.8973"', 'lower="2.8973" upper="-2.8973"', 1))
    with pytest.raises(RobotDescriptionError, match="lower limit 2.8973 above its upper limit -2.8973"):
        load_robot(_description(tmp_path, inverted, "panda_link7"))
    ur5e = tmp_path / "ur5e"
    shutil.copytree(ROBOSUITE / "robots" / "ur5e", ur5e)
    (ur5e / "obj_meshes" / "base_vis" / "base_vis_0.obj").unlink()
    with pytest.raises(RobotDescriptionError, match="references mesh file 'obj_meshes/base_vis/base_vis_0.obj'"):
        load_robot(_description(tmp_path, ur5e / "robot.xml", "wrist_3_link", "base"))
    proc = _cli("robot", "info", str(_description(tmp_path, not_robot, "panda_link7")))
    _one_line_error(proc, "not a URDF robot description")


def test_parser_noise_stays_off_the_terminal_unless_verbose(tmp_path):
    baxter = ROBOSUITE / "bullet_data" / "baxter_description" / "urdf" / "baxter_arm.urdf"
    desc = _description(tmp_path, baxter, "right_hand", "right_arm_mount")
    quiet = _cli("robot", "info", str(desc), "--json")
    assert quiet.returncode == 0 and quiet.stderr.strip() == "", quiet.stderr[:300]
    assert len(json.loads(quiet.stdout.strip().splitlines()[-1])["joints"]) == 14
    loud = _cli("--verbose", "robot", "info", str(desc))
    assert loud.returncode == 0 and "Unknown tag" in loud.stderr


def _set_seed(episode: Path, seed: int) -> None:
    meta = json.loads((episode / "zarr.json").read_text())
    meta["attributes"]["seed"] = seed
    (episode / "zarr.json").write_text(json.dumps(meta))


def test_one_verdict_on_foreign_duplicate_and_copied_episodes_and_resume_quarantines_them(copy, store, tmp_path):
    from kstar.data.audit import audit

    other = tmp_path / "push"
    collect("push_box", 1, other, seed=0, image_size=16, cameras=CAMS, frame_stride=20)
    shutil.copytree(other / "episodes" / "000000", copy / "episodes" / "000002")  # another task's episode
    shutil.copytree(copy / "episodes" / "000001", copy / "episodes" / "000003")  # a duplicate (same seed)
    shutil.copytree(copy / "episodes" / "000001", copy / "episodes" / "000004")  # a copy claiming another seed
    _set_seed(copy / "episodes" / "000004", 7)
    faults = audit(EpisodeStore.open(copy))
    assert [(f.episode, f.kind) for f in faults] == [
        ("000002", "foreign_task"), ("000003", "duplicate_seed"), ("000004", "identical")
    ]  # fmt: skip
    proc = _cli("dataset", "info", str(copy), "--verify")
    _one_line_error(proc, "episode 000002 holds task 'push_box'", "2 more fault(s)")
    assert [line for line in proc.stdout.splitlines() if line.startswith("fault:")] == [
        f"fault: {f.message}" for f in faults
    ]
    with pytest.raises(DatasetError, match="episode 000002 repeats seed 0 of episode 000000"):
        KeyframeDataset(copy, plain_spec(history=2, chunk=2), load_robot("panda_pair"))
    report = collect("lift_ball", 2, copy, image_size=16, cameras=CAMS, frame_stride=20, resume=True)
    assert report.new_demos == 0 and [q["kind"] for q in report.quarantined] == [f.kind for f in faults]
    s = EpisodeStore.open(copy)
    assert s.episode_names() == ["000000", "000001"] and audit(s) == []
    kept = sorted(p.name for p in (copy / "quarantine").iterdir())
    assert kept == [f"{n}{ext}" for n in ("000002", "000003", "000004") for ext in ("", ".note.json")]
    note = json.loads((copy / "quarantine" / "000002.note.json").read_text())
    assert note["kind"] == "foreign_task" and note["seed"] == 0
    moved = json.loads((copy / "quarantine" / "000002" / "zarr.json").read_text())["attributes"]
    original = json.loads((other / "episodes" / "000000" / "zarr.json").read_text())["attributes"]
    assert moved == original  # moved aside intact, never deleted


def test_lost_store_metadata_is_rebuilt_from_the_episodes_or_refused_in_one_line(copy, store):
    before = EpisodeStore.open(store)
    (copy / "zarr.json").unlink()
    args = ["collect", "--task", "lift_ball", "--demos", "2", "--out", str(copy), "--cameras", ",".join(CAMS),
            "--frame-stride", "20", "--resume", "--quiet"]  # fmt: skip
    error = _one_line_error(_cli(*args, "--image-size", "32"), "episode 000000 holds 16 px images", "--image-size 16")
    assert "pass --resume" not in error and not (copy / "zarr.json").exists()  # refused: nothing written
    proc = _cli(*args, "--image-size", "16", "--json")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["rebuilt_metadata"] and report["new_demos"] == 0 and report["demos"] == 2
    after = EpisodeStore.open(copy)
    for key in ("task", "robot", "cameras", "image_size", "frame_stride", "schema_version"):
        assert after.meta[key] == before.meta[key], key
    assert after.seeds() == [0, 1] and after.read("000001").seed == 1
