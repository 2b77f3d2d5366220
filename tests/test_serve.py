"""The policy server (kstar.serve) through openpi's own client: the same episodes as in process, bad
requests answered with one error frame while serving goes on, concurrent connections kept apart."""

from __future__ import annotations

import json
import threading
import urllib.request

import numpy as np
import pytest

from kstar.policy import load_policy, preset
from kstar.policy.agent import KeyframeAgent
from kstar.rollout import rollout
from kstar.serve import BackgroundServer, PolicyServer, RemoteAgent, connect, snapshot_request
from kstar.sim.tasks import make_env
from kstar.train import train
from tiny import TINY, TINY_VIT

openpi_client = pytest.importorskip(
    "openpi_client", reason="openpi-client is a test dependency (pip install -e .[test])"
)

CAMS = ("front", "wrist_left")
SIZE = 32
TIMING = ("policy_ms", "wall_seconds")


@pytest.fixture(scope="module")
def served(tmp_path_factory, robot_only_store):
    """A tiny label-free image KStar trained for a few steps on two robot-only lift_ball demos, loaded."""
    root = tmp_path_factory.mktemp("serve")
    store = robot_only_store
    cfg = preset("cpu", "kstar", **TINY, **TINY_VIT, cameras=CAMS, image_size=SIZE, vit_keypoints=4)
    train(cfg, store, root / "run", steps=3, progress=False, threads=1)
    return load_policy(root / "run"), root / "run"


class RecordingAgent(KeyframeAgent):
    def predict(self, obs):
        pred = super().predict(obs)
        self.preds = [*getattr(self, "preds", []), pred]
        return pred


def _request(env, meta, seed=None):
    return snapshot_request(env.observation(), meta, reset=seed is not None, seed=seed)


def test_an_episode_over_openpi_client_is_the_in_process_episode(served):
    policy, run = served
    env = make_env("lift_ball", image_size=SIZE)
    try:
        seeds = (150000, 150001)
        local = []
        for s in seeds:
            agent = RecordingAgent(policy)
            local.append((rollout(agent, env, s, max_decisions=4), agent.preds))
        with BackgroundServer(PolicyServer(policy, run)) as server:
            client = connect(server.uri)
            for s, (ev_local, preds) in zip(seeds, local, strict=True):
                remote = RemoteAgent(client)
                ev = rollout(remote, env, s, max_decisions=4)
                assert len(remote.replies) == len(preds) == ev.decisions == 4
                for reply, pred in zip(remote.replies, preds, strict=True):
                    a = np.asarray(reply["actions"]).reshape(2, 2, 8)  # [m, arm, xyz quat gripper]
                    np.testing.assert_array_equal(a[..., :3], pred["pos"][0].numpy())
                    np.testing.assert_array_equal(a[..., 3:7], pred["quat"][0].numpy())
                    np.testing.assert_array_equal(a[..., 7] > 0.5, pred["gripper_open"][0].numpy())
                    np.testing.assert_array_equal(reply["joints"], pred["joints"][0].numpy())
                same = {k: v for k, v in vars(ev).items() if k not in TIMING}
                assert same == {k: v for k, v in vars(ev_local).items() if k not in TIMING}
    finally:
        env.close()


def test_the_metadata_declares_every_key_and_health_answers(served):
    policy, run = served
    server = PolicyServer(policy, run)
    meta = server.metadata()
    spec = meta["observation_spec"]
    assert spec["observation/joint_positions"] == {"shape": [14], "dtype": "float64", "unit": "rad"}
    assert spec["observation/images/front/rgb"] == {"shape": [SIZE, SIZE, 3], "dtype": "uint8"}
    assert spec["observation/images/wrist_left/depth"]["shape"] == [SIZE, SIZE]
    assert "observation/object_state" not in spec  # the label-free preset reads none
    assert meta["action_spec"]["actions"]["shape"] == [2, 16]
    assert meta["action_spec"]["actions"]["names"][:8] == [
        "left/x", "left/y", "left/z", "left/qw", "left/qx", "left/qy", "left/qz", "left/gripper_open"
    ]  # fmt: skip
    assert meta["action_spec"]["joints"]["shape"] == [2, 14]
    with BackgroundServer(server) as bg:
        assert bg.host == "127.0.0.1"
        with urllib.request.urlopen(f"http://127.0.0.1:{bg.port}/healthz", timeout=5) as r:
            assert r.status == 200 and r.read() == b"OK\n"
        client = connect(bg.uri)
        got = client.get_server_metadata()
        assert got["observation_spec"] == spec and got["policy"] == "kstar" and got["chunk"] == 2


def test_a_bad_request_gets_one_error_frame_and_serving_goes_on(served):
    policy, run = served
    env = make_env("lift_ball", seed=150002, image_size=SIZE)
    try:
        with BackgroundServer(PolicyServer(policy, run)) as server:
            client, other = connect(server.uri), connect(server.uri)
            meta = client.get_server_metadata()
            good = _request(env, meta, seed=7)
            first = client.infer(good)["actions"]
            follow = {k: v for k, v in good.items() if k not in ("reset", "seed")}
            bad = {
                "missing 'observation/joint_positions'": {
                    k: v for k, v in follow.items() if k != "observation/joint_positions"
                },
                "has shape \\[3\\], the policy reads \\[14\\]": {**follow, "observation/joint_positions": np.zeros(3)},
                "NaN": {**follow, "observation/gripper_open": np.array([np.nan, 1.0])},
                "send uint8 RGB": {
                    **follow,
                    "observation/images/front/rgb": follow["observation/images/front/rgb"].astype(np.float32),
                },
                "unknown keys observation/images/top/rgb": {**follow, "observation/images/top/rgb": np.zeros(3)},
                "missing 'prompt'": {k: v for k, v in follow.items() if k != "prompt"},
                "'seed' must be an integer": {**follow, "reset": True, "seed": "seven"},
            }
            for message, request in bad.items():
                with pytest.raises(RuntimeError, match=message):
                    client.infer(request)
            # the same connection goes on where it was: its history holds only the good request, so its next
            # reply equals that of a fresh connection given the same two requests
            second = client.infer(follow)["actions"]
            np.testing.assert_array_equal(other.infer(good)["actions"], first)
            np.testing.assert_array_equal(other.infer(follow)["actions"], second)
    finally:
        env.close()


def test_concurrent_connections_keep_their_own_episodes(served):
    """4 clients x 25 requests at once: every reply is the one its own connection's sequence gives alone."""
    policy, run = served
    env = make_env("lift_ball", seed=150003, image_size=SIZE)
    try:
        with BackgroundServer(PolicyServer(policy, run)) as server:
            meta = connect(server.uri).get_server_metadata()
            base = _request(env, meta)
            joints = base["observation/joint_positions"]

            def requests(c: int) -> list[dict]:
                out = []
                for k in range(25):
                    r = {**base, "observation/joint_positions": joints + 0.01 * c + 0.001 * k}
                    if k % 5 == 0:
                        r.update(reset=True, seed=100 * c + k)
                    out.append(r)
                return out

            expected = {}
            for c in range(4):
                solo = connect(server.uri)
                expected[c] = [solo.infer(r)["actions"] for r in requests(c)]
            got: dict[int, list] = {}
            errors: list[BaseException] = []

            def run_client(c: int) -> None:
                try:
                    client = connect(server.uri)
                    got[c] = [client.infer(r)["actions"] for r in requests(c)]
                except BaseException as exc:  # noqa: BLE001 - reported below
                    errors.append(exc)

            threads = [threading.Thread(target=run_client, args=(c,)) for c in range(4)]
            for t in threads:
                t.start()
            for t in threads:
                t.join(120)
            assert not errors and all(not t.is_alive() for t in threads)
            for c in range(4):
                assert len(got[c]) == 25
                for a, b in zip(got[c], expected[c], strict=True):
                    np.testing.assert_array_equal(a, b)
    finally:
        env.close()


def test_serve_refuses_a_joint_trajectory_policy_and_binds_to_localhost_by_default(tmp_path):
    from kstar.cli import build_parser
    from kstar.exceptions import KStarError

    args = build_parser().parse_args(["serve", "--checkpoint", str(tmp_path)])
    assert args.host == "127.0.0.1" and args.port == 8000

    class DPJ:
        config = preset("cpu", "dp-j")

    with pytest.raises(KStarError, match="keyframe-pose policies"):
        PolicyServer(DPJ())


def test_kstar_eval_remote_runs_the_simulator_as_the_client(served, tmp_path, capsys):
    from kstar.cli import main

    policy, run = served
    out = tmp_path / "remote.json"
    with BackgroundServer(PolicyServer(policy, run)) as server:
        code = main(["eval", "--remote", server.uri, "--task", "lift_ball", "--episodes", "2", "--max-decisions", "3",
                     "--out", str(out), "--json", "--quiet"])  # fmt: skip
        assert code == 0
        wrong = main(["eval", "--remote", server.uri, "--task", "push_box", "--episodes", "1", "--quiet"])
    captured = capsys.readouterr()
    summary = json.loads(captured.out.strip().splitlines()[0])
    saved = json.loads(out.read_text())
    assert summary["episodes"] == 2 and summary["band"] == "development" and summary["policy"] == "kstar"
    assert [e["seed"] for e in saved["per_episode"]] == [150000, 150001]
    assert all(e["decisions"] == 3 for e in saved["per_episode"]) and saved["server"] == server.uri
    assert wrong == 2 and "trained on lift_ball, not push_box" in captured.err
    assert main(["eval", "--task", "lift_ball"]) == 2  # neither a checkpoint nor a server
    assert "give --checkpoint RUN (or --remote" in capsys.readouterr().err
