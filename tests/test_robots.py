"""Bimanual robots: FK against MuJoCo's own kinematics, gradients, descriptions, bad input."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import mujoco
import numpy as np
import pytest
import torch

from kstar import scene
from kstar.exceptions import JointMismatchError, RobotDescriptionError, ShapeError, UnknownRobotError
from kstar.robots import BimanualRobot, load_robot, register_robot
from kstar.robots.builtin import PANDA_TOOL, aloha_mjcf, panda_pair_arms, panda_urdf
from kstar.robots.limits import joint_limit_margins, min_joint_limit_margin
from kstar.robots.transforms import pose_matrix, rotation_angle

N_CONFIGS = 1000


def _pose(pos, mat):
    out = np.eye(4)
    out[:3, :3] = np.asarray(mat).reshape(3, 3)
    out[:3, 3] = pos
    return out


def _mujoco_reference(model, joint_names, tool_fn, qs):
    """World joint anchors [N, n, 3] and tool poses [N, 2, 4, 4] from MuJoCo's own FK."""
    data = mujoco.MjData(model)
    qadr = [model.joint(j).qposadr[0] for j in joint_names]
    jids = [model.joint(j).id for j in joint_names]
    anchors, tools = [], []
    for q in qs:
        data.qpos[:] = model.qpos0
        data.qpos[qadr] = q
        mujoco.mj_kinematics(model, data)
        anchors.append(data.xanchor[jids].copy())
        tools.append(np.stack([tool_fn(data, arm) for arm in (0, 1)]))
    return np.stack(anchors), np.stack(tools)


def _check_fk(robot, qs, anchors, tools, dtype):
    fk = robot.forward_kinematics(torch.as_tensor(qs, dtype=dtype))
    assert fk.joint_positions.dtype == dtype and fk.joint_positions.shape == (len(qs), robot.n_joints, 3)
    assert fk.tool_poses.shape == (len(qs), 2, 4, 4)
    joint_err = (fk.joint_positions.double() - torch.as_tensor(anchors)).norm(dim=-1).max().item()
    ref = torch.as_tensor(tools)
    pos_err = (fk.tool_poses[..., :3, 3].double() - ref[..., :3, 3]).norm(dim=-1).max().item()
    rot_err = rotation_angle(fk.tool_poses[..., :3, :3].double(), ref[..., :3, :3]).max().item()
    frame_err = (fk.joint_frames[..., :3, 3].double() - torch.as_tensor(anchors)).norm(dim=-1).max().item()
    assert frame_err < 1e-4, f"joint frame origin error {frame_err:.2e} m"
    assert joint_err < 1e-4, f"joint position error {joint_err:.2e} m"
    assert pos_err < 1e-4, f"tool-tip position error {pos_err:.2e} m"
    assert rot_err < 1e-3, f"tool-tip orientation error {rot_err:.2e} rad"


@pytest.fixture(scope="module")
def panda_mujoco():
    from kstar.sim.panda_model import panda_pair_mujoco_model

    return panda_pair_mujoco_model()


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_panda_pair_fk_matches_robosuite_mjcf(panda_mujoco, dtype):
    panda_pair = load_robot("panda_pair")  # built here, not by the shared fixture: `make mutation` sees it
    names = [f"robot{arm}_joint{i}" for arm in (0, 1) for i in range(1, 8)]
    site = [panda_mujoco.site(f"gripper{arm}_grip_site").id for arm in (0, 1)]

    def tool(data, arm):
        return _pose(data.site_xpos[site[arm]], data.site_xmat[site[arm]])

    qs = panda_pair.sample_joints(N_CONFIGS, np.random.default_rng(0))
    anchors, tools = _mujoco_reference(panda_mujoco, names, tool, qs)
    _check_fk(panda_pair, qs, anchors, tools, dtype)


def test_panda_limits_and_tool_offset_match_mjcf(panda_mujoco):
    panda_pair = load_robot("panda_pair")
    names = [f"robot{arm}_joint{i}" for arm in (0, 1) for i in range(1, 8)]
    ranges = np.stack([panda_mujoco.joint(n).range for n in names])
    np.testing.assert_allclose(panda_pair.lower, ranges[:, 0], atol=1e-6)
    np.testing.assert_allclose(panda_pair.upper, ranges[:, 1], atol=1e-6)
    data = mujoco.MjData(panda_mujoco)
    mujoco.mj_kinematics(panda_mujoco, data)
    b, s = panda_mujoco.body("robot0_link7").id, panda_mujoco.site("gripper0_grip_site").id
    measured = np.linalg.inv(_pose(data.xpos[b], data.xmat[b])) @ _pose(data.site_xpos[s], data.site_xmat[s])
    np.testing.assert_allclose(PANDA_TOOL, measured, atol=1e-8)


def test_aloha_fk_matches_gym_aloha_mjcf():
    aloha = load_robot("aloha")  # built here, not by the shared fixture: `make mutation` sees it
    model = mujoco.MjModel.from_xml_path(str(aloha_mjcf()))
    fingers = [
        [model.geom(f"vx300s_{side}/10_{f}_gripper_finger").id for f in ("left", "right")] for side in ("left", "right")
    ]
    grip = [model.body(f"vx300s_{side}/gripper_link").id for side in ("left", "right")]

    def tool(data, arm):  # centre of the finger pads; z = the link's x (approach), x = its y (finger slide)
        centres = [data.geom_xpos[g] + data.geom_xmat[g].reshape(3, 3) @ model.geom_aabb[g][:3] for g in fingers[arm]]
        link = data.xmat[grip[arm]].reshape(3, 3)
        return _pose(np.mean(centres, axis=0), np.stack([link[:, 1], link[:, 2], link[:, 0]], axis=1))

    qs = aloha.sample_joints(N_CONFIGS, np.random.default_rng(1))
    anchors, tools = _mujoco_reference(model, list(aloha.joint_names), tool, qs)
    _check_fk(aloha, qs, anchors, tools, torch.float64)
    ranges = np.stack([model.joint(n).range for n in aloha.joint_names])
    np.testing.assert_allclose(np.stack([aloha.lower, aloha.upper], 1), ranges, atol=1e-6)


@pytest.mark.parametrize("name", ["panda_pair", "aloha"])
def test_fk_gradients_match_finite_differences(name, panda_pair, aloha):
    robot = {"panda_pair": panda_pair, "aloha": aloha}[name]
    q = torch.as_tensor(robot.sample_joints(3, np.random.default_rng(2)), dtype=torch.float64).requires_grad_()
    weights = torch.randn(3, 2, 4, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    jweights = torch.randn(3, robot.n_joints, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1))

    def scalar(x):
        fk = robot.forward_kinematics(x)
        return (fk.tool_poses * weights).sum() + (fk.joint_positions * jweights).sum()

    (grad,) = torch.autograd.grad(scalar(q), q)
    assert torch.isfinite(grad).all()
    eps = 1e-6
    numeric = torch.zeros_like(q)
    with torch.no_grad():
        for i in range(q.shape[0]):
            for j in range(q.shape[1]):
                d = torch.zeros_like(q)
                d[i, j] = eps
                numeric[i, j] = (scalar(q + d) - scalar(q - d)) / (2 * eps)
    torch.testing.assert_close(grad, numeric, atol=1e-6, rtol=1e-5)


def test_fk_accepts_leading_dims_and_cuda_when_present(panda_pair):
    q = torch.as_tensor(panda_pair.sample_joints(6, np.random.default_rng(3)), dtype=torch.float32)
    flat = panda_pair.forward_kinematics(q)
    nested = panda_pair.forward_kinematics(q.reshape(2, 3, 14))
    torch.testing.assert_close(nested.tool_poses.reshape(6, 2, 4, 4), flat.tool_poses)
    if torch.cuda.is_available():
        on_gpu = panda_pair.forward_kinematics(q.cuda())
        torch.testing.assert_close(on_gpu.tool_poses.cpu(), flat.tool_poses, atol=1e-5, rtol=1e-5)


def test_start_pose_is_within_limits(panda_pair, aloha):
    for robot in (panda_pair, aloha):
        assert np.all(robot.start_joints >= robot.lower) and np.all(robot.start_joints <= robot.upper)


def test_joint_limit_margin_is_distance_to_the_nearer_limit_and_negative_past_it(panda_pair):
    lo, hi = panda_pair.lower, panda_pair.upper
    q = panda_pair.clamp(torch.as_tensor(panda_pair.start_joints)).numpy().copy()
    inside = min_joint_limit_margin(q, lo, hi)
    assert inside == pytest.approx(np.min(np.minimum(q - lo, hi - q))) and inside > 0
    q[3] = lo[3] - 0.05  # one joint pressed past its lower limit
    margins = joint_limit_margins(np.stack([panda_pair.start_joints, q]), lo, hi)
    assert margins.shape == (2, panda_pair.n_joints)
    assert margins[1, 3] == pytest.approx(-0.05) and min_joint_limit_margin(q, lo, hi) == pytest.approx(-0.05)
    assert joint_limit_margins(hi, lo, hi).max() == pytest.approx(0.0)  # at the upper limit: zero everywhere


def test_bad_q_shape_is_refused(panda_pair):
    with pytest.raises(ShapeError, match=r"\[\.\.\., 14\]"):
        panda_pair.forward_kinematics(torch.zeros(4, 12))


def _write_description(tmp_path, **overrides):
    arm = {
        "file": str(panda_urdf()),
        "root": "panda_link0",
        "end": "panda_link7",
        "tool": {"pos": [0, 0, 0.2035], "quat": [-0.382455858, 0, 0, 0.9239737641]},
        "dof": 7,
    }
    arm.update(overrides)
    desc = {
        "name": "my_pandas",
        "arms": [
            {**arm, "name": "left", "base": {"pos": [-0.65, 0, 0.912], "quat": [1, 0, 0, 0]}},
            {**arm, "name": "right", "base": {"pos": [0.65, 0, 0.912], "quat": [0, 0, 0, 1]}},
        ],
    }
    path = tmp_path / "robot.json"
    path.write_text(json.dumps(desc))
    return path


def test_user_description_reproduces_builtin(tmp_path, panda_pair):
    robot = load_robot(_write_description(tmp_path))
    assert robot.name == "my_pandas" and robot.joint_names == panda_pair.joint_names
    q = torch.as_tensor(panda_pair.sample_joints(16, np.random.default_rng(4)))
    torch.testing.assert_close(robot.forward_kinematics(q).tool_poses, panda_pair.forward_kinematics(q).tool_poses)


def test_user_mjcf_description(tmp_path):
    desc = {
        "arms": [
            {"file": str(aloha_mjcf()), "root": f"vx300s_{s}", "end": f"vx300s_{s}/gripper_link", "dof": 6}
            for s in ("left", "right")
        ],
        "workspace_bounds": [[-1, -1, -1], [1, 1, 1]],
    }
    path = tmp_path / "viperx.toml"
    path.write_text(
        "\n".join(
            ["workspace_bounds = [[-1, -1, -1], [1, 1, 1]]"]
            + [
                f'[[arms]]\nfile = "{a["file"]}"\nroot = "{a["root"]}"\nend = "{a["end"]}"\ndof = 6'
                for a in desc["arms"]
            ]
        )
    )
    robot = load_robot(path)
    assert robot.n_joints == 12 and len(robot.spatial_edges) == 10


def test_missing_end_link_is_named(tmp_path):
    with pytest.raises(RobotDescriptionError, match="end link 'panda_link9' is not in panda_arm_hand.urdf"):
        load_robot(_write_description(tmp_path, end="panda_link9"))


def test_joint_count_mismatch_is_named(tmp_path):
    with pytest.raises(JointMismatchError, match="has 7 joints, expected 6"):
        load_robot(_write_description(tmp_path, dof=6))
    with pytest.raises(JointMismatchError, match="do not match the expected"):
        load_robot(_write_description(tmp_path, dof=None, joints=["a", "b"]))


def test_unknown_robot_lists_known_names():
    with pytest.raises(UnknownRobotError, match="known robots: panda_pair, aloha"):
        load_robot("ur5_pair")


def test_cli_unknown_robot_one_line_exit_2():
    proc = subprocess.run(
        [sys.executable, "-m", "kstar.cli", "robot", "info", "ur5_pair"], capture_output=True, text=True
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "panda_pair, aloha" in lines[0] and "Traceback" not in proc.stderr


def test_cli_robot_info_json():
    proc = subprocess.run(
        [sys.executable, "-m", "kstar.cli", "robot", "info", "panda_pair", "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    info = json.loads(proc.stdout.strip().splitlines()[-1])
    assert len(info["joints"]) == 14 and len(info["lower"]) == len(info["upper"]) == 14
    assert (info["nodes_per_step"], info["spatial_edges"], info["history"], info["nodes"]) == (14, 12, 3, 42)
    assert (info["temporal_edges"], info["node_dim"]) == (42, 19)


def test_describe_and_clamp_report_the_robot_as_built(panda_pair, aloha):
    d = panda_pair.describe()
    assert d["robot"] == "panda_pair" and d["joints"] == list(panda_pair.joint_names) and len(d["joints"]) == 14
    assert [a["name"] for a in d["arms"]] == [a.name for a in panda_pair.arms]
    assert [len(a["joints"]) for a in d["arms"]] == [7, 7] and d["arms"][0]["joints"] == d["joints"][:7]
    assert d["arms"][1]["end"] == panda_pair.arms[1].end and d["arms"][0]["root"] == panda_pair.arms[0].root
    assert d["arms"][0]["file"] == str(panda_pair.arms[0].file)
    np.testing.assert_allclose(d["arms"][1]["base"], panda_pair.arms[1].base, atol=1e-6)
    np.testing.assert_allclose(d["lower"], panda_pair.lower, atol=1e-6)
    np.testing.assert_allclose(d["upper"], panda_pair.upper, atol=1e-6)
    np.testing.assert_allclose(d["start_joints"], panda_pair.start_joints, atol=1e-6)
    np.testing.assert_allclose(d["workspace_bounds"], panda_pair.workspace_bounds)
    assert json.loads(json.dumps(d)) == d  # plain data
    assert aloha.describe()["arms"][0]["joints"] == list(aloha.joint_names[:6])
    assert (aloha.name, [a.name for a in aloha.arms]) == ("aloha", ["left", "right"])
    np.testing.assert_allclose(aloha.start_joints, np.tile([0.0, -0.96, 1.16, 0.0, -0.3, 0.0], 2))
    assert (panda_pair.name, [a.name for a in panda_pair.arms]) == ("panda_pair", ["left", "right"])
    np.testing.assert_allclose(panda_pair.start_joints, np.tile(scene.PANDA_START_JOINTS, 2))
    lo, hi = torch.as_tensor(panda_pair.lower), torch.as_tensor(panda_pair.upper)
    q = torch.stack([lo - 1.0, hi + 1.0, (lo + hi) / 2])
    torch.testing.assert_close(panda_pair.clamp(q), torch.stack([lo, hi, (lo + hi) / 2]))
    assert panda_pair.clamp(q.float()).dtype == torch.float32


def test_a_registered_robot_loads_by_name():
    def shifted() -> BimanualRobot:  # the Panda pair with both bases 10 cm higher
        arms = [dataclasses.replace(a, base=a.base @ pose_matrix((0.0, 0.0, 0.1))) for a in panda_pair_arms()]
        return BimanualRobot("panda_pair_high", arms, scene.PANDA_PAIR_BOUNDS, start_joints=np.zeros(14))

    register_robot("panda_pair_high", shifted)
    robot, ref = load_robot("panda_pair_high"), load_robot("panda_pair")
    assert robot.name == "panda_pair_high" and robot.joint_names == ref.joint_names
    q = torch.as_tensor(ref.sample_joints(8, np.random.default_rng(0)))
    lift = robot.forward_kinematics(q).tool_poses[..., :3, 3] - ref.forward_kinematics(q).tool_poses[..., :3, 3]
    torch.testing.assert_close(lift, torch.tensor([0.0, 0.0, 0.1], dtype=lift.dtype).expand_as(lift))
    with pytest.raises(UnknownRobotError, match="panda_pair_high"):
        load_robot("panda_pair_hihg")


def test_read_description_fields_defaults_and_refusals(tmp_path):
    from kstar.exceptions import RobotDescriptionError
    from kstar.robots.description import read_description

    urdf = str(panda_urdf())
    base = {"file": urdf, "end": "panda_link7"}
    (tmp_path / "min.json").write_text(json.dumps({"arms": [base, base]}))
    got = read_description(tmp_path / "min.json")
    assert got["name"] == "min" and got["start_joints"] is None
    np.testing.assert_allclose(got["workspace_bounds"], scene.PANDA_PAIR_BOUNDS)
    assert [a.name for a in got["arms"]] == ["left", "right"] and got["arms"][0].root == ""
    np.testing.assert_allclose(got["arms"][0].base, np.eye(4))
    np.testing.assert_allclose(got["arms"][1].tool, np.eye(4))
    assert got["arms"][0].expected_dof is None and got["arms"][0].expected_joints is None
    full = {
        "name": "pair",
        "workspace_bounds": [[-1, -1, 0], [1, 1, 2]],
        "start_joints": [0.1] * 14,
        "arms": [
            {**base, "name": "a", "root": "panda_link0", "dof": 7,
             "base": {"pos": [1, 2, 3]}, "tool": {"quat": [0, 0, 0, 1]}},
            {**base, "name": "b", "joints": [f"panda_joint{i}" for i in range(1, 8)], "base": {"quat": [0, 1, 0, 0]}},
        ],
    }  # fmt: skip
    (tmp_path / "full.toml").write_text(
        'name = "pair"\nworkspace_bounds = [[-1, -1, 0], [1, 1, 2]]\nstart_joints = [' + ", ".join(["0.1"] * 14) + "]\n"
        + "".join(
            f'[[arms]]\nfile = "{urdf}"\nend = "panda_link7"\nname = "{n}"\n' for n in ("a", "b")
        )
    )  # fmt: skip
    assert read_description(tmp_path / "full.toml")["name"] == "pair"
    (tmp_path / "full.json").write_text(json.dumps(full))
    got = read_description(tmp_path / "full.json")
    assert got["name"] == "pair" and [a.name for a in got["arms"]] == ["a", "b"]
    np.testing.assert_allclose(got["workspace_bounds"], [[-1, -1, 0], [1, 1, 2]])
    np.testing.assert_allclose(got["start_joints"], [0.1] * 14)
    assert got["arms"][0].root == "panda_link0" and got["arms"][0].expected_dof == 7
    assert got["arms"][1].expected_joints == tuple(f"panda_joint{i}" for i in range(1, 8))
    np.testing.assert_allclose(got["arms"][0].base[:3, 3], [1, 2, 3])
    np.testing.assert_allclose(got["arms"][0].base[:3, :3], np.eye(3))
    np.testing.assert_allclose(got["arms"][0].tool[:3, :3], np.diag([-1.0, -1.0, 1.0]), atol=1e-12)
    np.testing.assert_allclose(got["arms"][1].base[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-12)
    np.testing.assert_allclose(got["arms"][1].base[:3, 3], [0, 0, 0])

    def refused(desc, match, suffix=".json"):
        path = tmp_path / f"bad{suffix}"
        path.write_text(desc if isinstance(desc, str) else json.dumps(desc))
        with pytest.raises(RobotDescriptionError, match=match):
            read_description(path)

    refused("{", r"bad.json is not valid json")
    refused("arms = [", r"bad.toml is not valid toml", suffix=".toml")
    refused({"arms": [base]}, "needs 'arms', a list of exactly 2 arms")
    refused({"arm": [base, base]}, "needs 'arms'")
    refused([base, base], "needs 'arms'")
    refused({"arms": [base, 3]}, "arm 1: expected a table/object")
    refused({"arms": [base, {"file": urdf}]}, "arm 1: missing 'end'")
    refused({"arms": [{**base, "joints": "panda_joint1"}, base]}, "arm 0: 'joints' must be a list of joint names")
    refused({"arms": [{**base, "joints": [1, 2]}, base]}, "'joints' must be a list")
    refused({"arms": [{**base, "dof": 0}, base]}, "'dof' must be a positive whole number, got 0")
    refused({"arms": [{**base, "dof": "7"}, base]}, "'dof' must be a positive whole number")
    (tmp_path / "one.json").write_text(json.dumps({"arms": [{**base, "dof": 1}, base]}))
    assert read_description(tmp_path / "one.json")["arms"][0].expected_dof == 1  # 1 is a positive dof
    for pose, why in (
        ({"pos": [0, 0]}, "pos needs 3 finite numbers"),
        ({"quat": [1, 0, 0]}, "quat 4"),
        ({"pos": [0, 0, float("nan")]}, "finite"),
        ({"quat": [0, 0, 0, 0]}, "non-zero"),
        ({"pos": "here"}, r"arm 0 base: expected \{'pos'"),
        ([1, 2], "expected"),
    ):
        refused({"arms": [{**base, "base": pose}, base]}, why)
    refused({"arms": [base, base], "workspace_bounds": [[0, 0, 0], [1, 1, 0]]}, "workspace_bounds must be")
    refused({"arms": [base, base], "workspace_bounds": [[0, 0, 0]]}, "workspace_bounds must be")
    with pytest.raises(RobotDescriptionError, match="does not exist"):
        read_description(tmp_path / "nowhere.json")


def test_mjcf_assets_are_found_below_the_file_with_meshdir_texturedir_and_includes(tmp_path):
    from kstar.exceptions import RobotDescriptionError
    from kstar.robots.arm import _check_mjcf_joint_anchors, _mjcf_assets

    (tmp_path / "meshes" / "deep").mkdir(parents=True)
    (tmp_path / "tex").mkdir()
    (tmp_path / "parts").mkdir()
    (tmp_path / "meshes" / "deep" / "link.stl").write_bytes(b"mesh-bytes")
    (tmp_path / "tex" / "wood.png").write_bytes(b"png-bytes")
    (tmp_path / "hand.stl").write_bytes(b"hand-bytes")  # beside the file, no meshdir prefix in its key
    (tmp_path / "parts" / "arm.xml").write_text(
        '<mujocoinclude><asset><mesh file="deep/link.stl"/></asset></mujocoinclude>'
    )
    robot = tmp_path / "robot.xml"
    robot.write_text(
        '<mujoco><compiler meshdir="meshes" texturedir="tex"/><include file="parts/arm.xml"/>'
        '<asset><texture name="w" type="2d" file="wood.png"/><mesh name="n" file="../hand.stl"/>'
        '<material name="m" texture="w"/></asset><worldbody/></mujoco>'
    )
    assets = _mjcf_assets(robot, "left")
    assert assets["parts/arm.xml"].startswith(b"<mujocoinclude>")
    assert assets["deep/link.stl"] == assets["meshes/deep/link.stl"] == b"mesh-bytes"
    assert assets["wood.png"] == assets["tex/wood.png"] == b"png-bytes"
    assert assets["../hand.stl"] == assets["meshes/../hand.stl"] == b"hand-bytes"
    assert set(assets) == {
        "parts/arm.xml", "deep/link.stl", "meshes/deep/link.stl", "wood.png", "tex/wood.png",
        "../hand.stl", "meshes/../hand.stl",
    }  # fmt: skip
    (tmp_path / "plain.xml").write_text('<mujoco><asset><mesh file="hand.stl"/></asset><worldbody/></mujoco>')
    assert _mjcf_assets(tmp_path / "plain.xml", "left") == {"hand.stl": b"hand-bytes"}
    (tmp_path / "meshes" / "deep" / "link.stl").unlink()
    with pytest.raises(RobotDescriptionError, match=r"arm 'left': arm.xml references mesh file 'meshes/deep/link.stl'"):
        _mjcf_assets(robot, "left")
    (tmp_path / "notinc.xml").write_text('<mujoco><include file="plain.xml"/><worldbody/></mujoco>')
    with pytest.raises(RobotDescriptionError, match="plain.xml is not a MJCF robot description"):
        _mjcf_assets(tmp_path / "notinc.xml", "right")  # an include must be a <mujocoinclude>
    anchored = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint type="free"/><geom size="0.1"/></body><body pos="1 0 0">'
        '<joint name="bent" axis="0 0 1" pos="0 0 0.1"/><geom size="0.1"/></body></worldbody></mujoco>'
    )
    with pytest.raises(RobotDescriptionError, match="arm 'left': joint 'bent' has a non-zero pos"):
        _check_mjcf_joint_anchors(anchored, "left")
    _check_mjcf_joint_anchors(mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint type="free"/><geom size="0.1"/></body><body><joint axis="0 0 1"/>'
        '<geom size="0.1"/></body></worldbody></mujoco>'), "left")  # fmt: skip


def test_joints_fk_cannot_use_are_refused_by_name(tmp_path):
    from kstar.exceptions import RobotDescriptionError

    text = panda_urdf().read_text()

    def load(urdf_text: str):
        urdf = tmp_path / "arm.urdf"
        urdf.write_text(urdf_text)
        arm = {"file": str(urdf), "root": "panda_link0", "end": "panda_link7", "dof": 7}
        (tmp_path / "two.json").write_text(json.dumps({"arms": [{**arm, "name": "a"}, {**arm, "name": "b"}]}))
        return load_robot(tmp_path / "two.json")

    assert load(text).n_joints == 14
    one = 'lower="-2.8973" upper="2.8973"'
    cases = (
        (text.replace('<axis xyz="0 0 1"/>', '<axis xyz="0 0 0"/>', 1), r"arm 'a': joint 'panda_joint1' in arm.urdf "
         r"has axis \[nan, nan, nan\]; give it a non-zero, finite axis"),
        (text.replace('<axis xyz="0 0 1"/>', '<axis xyz="0 0 nan"/>', 1), "has axis .*non-zero, finite axis"),
        (text.replace(one, 'lower="-inf" upper="2.8973"', 1), r"joint 'panda_joint1' in arm.urdf has limits "
         r"\[-inf, 2.8973\]; give it finite limits"),
        (text.replace(one, 'lower="2.8973" upper="-2.8973"', 1), "has its lower limit 2.8973 above its upper "
         "limit -2.8973; swap them"),
    )  # fmt: skip
    for bad, why in cases:
        with pytest.raises(RobotDescriptionError, match=why):
            load(bad)
    with pytest.raises(RobotDescriptionError, match=r"joint 'panda_joint1' in arm.urdf has the zero-width range "
                       r"\[0.5, 0.5\]; give it limits, make it a fixed joint, or declare it continuous"):  # fmt: skip
        load(text.replace(one, 'lower="0.5" upper="0.5"', 1))  # normalising it would divide by zero


def test_continuous_joints_get_a_wrapped_range_that_trains(tmp_path, capsys):
    """A joint without limits (URDF ``continuous``) is [-pi, pi] with its angle wrapped, shown by ``robot
    info``; the kinematics regularizer trains on it with a finite loss and its predicted angle moves."""
    from kstar.cli import main
    from kstar.data.normalize import Normalizer
    from kstar.policy.kinematics import KinematicsRegularizer

    text = panda_urdf().read_text()
    head, tail = text.split('<joint name="panda_joint7" type="revolute">')
    tail = tail.replace('lower="-2.8973" upper="2.8973" ', "", 1)  # joint 7's own <limit>: effort, velocity only
    text = head + '<joint name="panda_joint7" type="continuous">' + tail
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(text)
    arm = {"file": str(urdf), "root": "panda_link0", "end": "panda_link7", "dof": 7}
    (tmp_path / "wrist.json").write_text(json.dumps({"arms": [{**arm, "name": "a"}, {**arm, "name": "b"}]}))
    robot = load_robot(tmp_path / "wrist.json")
    assert robot.continuous.tolist() == [False] * 6 + [True] + [False] * 6 + [True]
    assert robot.lower[6] == -np.pi and robot.upper[6] == np.pi and robot.lower[5] == pytest.approx(-0.0175)
    q = torch.zeros(1, 14, dtype=torch.float64)
    q[0, 6], q[0, 5] = 1.5 * np.pi, 9.0
    clamped = robot.clamp(q)
    assert clamped[0, 6].item() == pytest.approx(-0.5 * np.pi) and clamped[0, 5].item() == pytest.approx(3.7525)
    # the same posture: FK of the wrapped angle equals FK of the original
    wrist = torch.as_tensor(robot.start_joints, dtype=torch.float64).clone()[None]  # within every other limit
    wrist[0, 6] = 1.5 * np.pi
    fk = robot.forward_kinematics
    torch.testing.assert_close(fk(robot.clamp(wrist)).tool_poses, fk(wrist).tool_poses)
    assert main(["robot", "info", str(tmp_path / "wrist.json")]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if "continuous (angle" in line]
    assert [line.split()[0] for line in lines] == ["a/panda_joint7", "b/panda_joint7"]
    assert "-3.1416    3.1416  continuous (angle wrapped into [-pi, pi))" in lines[0]
    norm = Normalizer([-1.0] * 3, [1.0] * 3, robot.lower.tolist(), robot.upper.tolist(), [0.0], [1.0],
                      joint_continuous=robot.continuous.tolist())  # fmt: skip
    angles = torch.zeros(2, 14)
    angles[0, 6], angles[1, 6] = 1.5 * np.pi, -0.5 * np.pi
    normalised = norm.joints(angles)
    assert normalised[0, 6].item() == pytest.approx(-0.5, abs=1e-6)
    torch.testing.assert_close(normalised[0], normalised[1])  # the same posture, the same input
    torch.manual_seed(0)
    reg = KinematicsRegularizer(robot, in_dim=16, chunk=1, hidden=32)
    cond, target = torch.randn(8, 16), norm.joints(torch.full((8, 1, 14), 3.0))  # 3 rad on the wrist: near pi
    opt = torch.optim.Adam(reg.parameters(), lr=1e-2)
    first = None
    for _ in range(30):
        joints_norm, joints, _ = reg(cond, norm)
        loss = torch.nn.functional.mse_loss(joints_norm, target)
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert np.isfinite(loss.item()) and loss.item() < first / 2
    assert joints[:, 0, 6].mean().item() > 1.0  # the continuous wrist moved toward 3 rad
