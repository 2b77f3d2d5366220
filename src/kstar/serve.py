"""A policy server that speaks openpi's websocket protocol, and the simulator as its client.

``kstar serve --checkpoint RUN`` serves a keyframe-pose policy (KStar, ST-only, DP-EE) to any client of
openpi's ``openpi_client.websocket_client_policy.WebsocketClientPolicy``:

- **Transport** (as openpi's server): a websocket on ``ws://HOST:PORT`` (127.0.0.1 unless told), no
  compression, no message-size limit; every frame is msgpack with numpy arrays as openpi encodes them
  (``{b"__ndarray__": True, b"data": bytes, b"dtype": dtype.str, b"shape": shape}``). ``GET /healthz``
  answers ``200 OK``.
- **On connect** the server sends its metadata (:meth:`PolicyServer.metadata`): the policy, robot, joint
  names, cameras, and ``observation_spec`` / ``action_spec``, every key with its shape and dtype.
- **Each request** is one observation dict (:data:`OBSERVATION_KEYS`); the reply is
  ``{"actions": [m, 16] float32, "joints": [m, J] float32 (KStar), "server_timing": {"infer_ms"}}``:
  the next ``m`` keyframes, per arm ``x y z`` (m, world frame), quaternion ``w x y z`` and the gripper
  (1 open, 0 closed), left arm first. Element 0 is the next decision.
- **Episodes**: the temporal graph reads the joints of the previous decisions, so each connection keeps
  its own history; a request with ``"reset": True`` starts a new episode on it (with ``"seed": s`` the
  diffusion noise is drawn as ``kstar eval`` draws it for seed ``s``, so the same scene gives the same
  actions in process and over the wire). A new connection starts with an empty history.
- **Errors**: a bad request (unknown or missing key, wrong shape or dtype, NaN, a camera the policy does
  not read) gets a text frame ``error: ...`` (openpi's client raises it as ``RuntimeError``) and the
  connection stays open, its history untouched; other connections are not affected. Inference runs in
  a worker thread, one request at a time, so the event loop keeps answering pings and health checks.

:class:`RemoteAgent` is the other side: a policy of the episode loop (:func:`kstar.rollout.rollout`) whose
``select_action`` sends the robot's observation to a server through openpi's client and turns the reply
back into the pose executor's action (``kstar eval --remote ws://...``).
"""

from __future__ import annotations

import asyncio
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from kstar import __version__
from kstar.data.frames import stack_views
from kstar.data.observation import proprio_dim
from kstar.exceptions import KStarError
from kstar.wire import answer, listen

ACTION_PER_ARM = ("x", "y", "z", "qw", "qx", "qy", "qz", "gripper_open")
#: the observation's keys: the robot's own state, each camera's RGB-D with calibration, the instruction
OBSERVATION_KEYS = ("observation/joint_positions", "observation/gripper_open", "observation/tool_poses")
IMAGE_FIELDS = ("rgb", "depth", "intrinsics", "extrinsics")


class RequestError(KStarError):
    """A request the server refuses (answered with an error frame; the connection stays open)."""


# ---------------------------------------------------------------------------------------------- server
@dataclass
class Session:
    """One connection's episode: the joints (and frames) of its previous decisions, its noise generator."""

    history: list = field(default_factory=list)
    frames: list = field(default_factory=list)
    generator: torch.Generator = field(default_factory=lambda: torch.Generator().manual_seed(0))
    text_cache: dict = field(default_factory=dict)

    def reset(self, seed: int) -> None:
        self.history, self.frames = [], []
        self.generator = torch.Generator().manual_seed(int(seed))


class PolicyServer:
    """A loaded policy answering observation dicts (:meth:`infer`), served over websockets (:meth:`serve`)."""

    def __init__(self, policy, checkpoint: str | Path = ""):
        if policy.config.action_space != "keyframe_pose":
            raise KStarError(
                f"kstar serve serves the keyframe-pose policies (kstar, st-only, dp-ee); {policy.config.policy} "
                "decides joint trajectories at the control rate"
            )
        self.policy = policy
        self.checkpoint = str(checkpoint)
        self.config = policy.config
        self.robot = policy.robot
        self._lock = threading.Lock()  # one inference at a time: the model keeps per-pass buffers
        self._spec = self.observation_spec()  # what parse() checks every request against

    # ------------------------------------------------------------------ the interface, written down
    def observation_spec(self) -> dict:
        cfg, j = self.config, self.robot.n_joints
        spec = {
            "observation/joint_positions": {"shape": [j], "dtype": "float64", "unit": "rad"},
            "observation/gripper_open": {"shape": [2], "dtype": "float64", "unit": "1 open, 0 closed"},
            "observation/tool_poses": {"shape": [2, 7], "dtype": "float64", "unit": "m, quaternion wxyz"},
            "prompt": {"shape": [], "dtype": "str"},
            "reset": {"shape": [], "dtype": "bool", "optional": True},
            "seed": {"shape": [], "dtype": "int", "optional": True},
        }
        if cfg.object_state:
            spec["observation/object_state"] = {"shape": [int(self.policy.info["state_dim"]) - proprio_dim(j)],
                                                "dtype": "float64"}  # fmt: skip
        if cfg.obs_mode == "rgbd":
            s = cfg.image_size
            for cam in cfg.cameras:
                spec[f"observation/images/{cam}/rgb"] = {"shape": [s, s, 3], "dtype": "uint8"}
                spec[f"observation/images/{cam}/depth"] = {"shape": [s, s], "dtype": "float32", "unit": "m"}
                spec[f"observation/images/{cam}/intrinsics"] = {"shape": [3, 3], "dtype": "float64"}
                spec[f"observation/images/{cam}/extrinsics"] = {
                    "shape": [4, 4], "dtype": "float64", "unit": "camera-to-world, OpenCV axes",
                }  # fmt: skip
        return spec

    def action_spec(self) -> dict:
        m = self.config.chunk
        names = [f"{arm}/{f}" for arm in ("left", "right") for f in ACTION_PER_ARM]
        spec = {"actions": {"shape": [m, len(names)], "dtype": "float32", "names": names}}
        if self.config.use_regularizer:
            names = list(self.robot.joint_names)
            spec["joints"] = {"shape": [m, self.robot.n_joints], "dtype": "float32", "names": names}
        return spec

    def metadata(self) -> dict:
        cfg = self.config
        return {
            "server": "kstar",
            "kstar_version": __version__,
            "checkpoint": self.checkpoint,
            "policy": cfg.policy,
            "tasks": list(self.policy.tasks),
            "robot": cfg.robot,
            "joint_names": list(self.robot.joint_names),
            "cameras": list(cfg.cameras) if cfg.obs_mode == "rgbd" else [],
            "image_size": cfg.image_size if cfg.obs_mode == "rgbd" else 0,
            "history": cfg.history,
            "chunk": cfg.chunk,
            "observation_spec": self.observation_spec(),
            "action_spec": self.action_spec(),
        }

    # ------------------------------------------------------------------ one request
    def _array(self, obs: dict, key: str, spec: dict) -> np.ndarray:
        if key not in obs:
            raise RequestError(f"missing {key!r} (shape {spec['shape']}); see the metadata's observation_spec")
        value = np.asarray(obs[key])
        if list(value.shape) != spec["shape"]:
            raise RequestError(f"{key!r} has shape {list(value.shape)}, the policy reads {spec['shape']}")
        if spec["dtype"] == "uint8":
            if value.dtype != np.uint8:
                raise RequestError(f"{key!r} is {value.dtype}; send uint8 RGB")
            return value
        if value.dtype.kind not in "fiub":
            raise RequestError(f"{key!r} is {value.dtype}, not a number")
        value = value.astype(np.float64 if spec["dtype"] == "float64" else np.float32)
        if not np.all(np.isfinite(value)):
            raise RequestError(f"{key!r} holds NaN or infinity")
        return value

    def parse(self, obs) -> tuple[dict, tuple | None, str]:
        """A request's robot snapshot, this decision's views and its instruction (:class:`RequestError`)."""
        if not isinstance(obs, dict):
            raise RequestError(f"a request is a dict of observations, got {type(obs).__name__}")
        spec = self._spec
        unknown = sorted(str(k) for k in obs if k not in spec)
        if unknown:
            raise RequestError(f"unknown keys {', '.join(unknown)}; the metadata's observation_spec lists every key")
        prompt = obs.get("prompt")
        if not isinstance(prompt, str) or not prompt:
            raise RequestError("missing 'prompt': the task's instruction, a non-empty string")
        seed = obs.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
            raise RequestError(f"'seed' must be an integer, got {seed!r}")
        snap = {
            "joint_positions": self._array(obs, "observation/joint_positions", spec["observation/joint_positions"]),
            "gripper_open": self._array(obs, "observation/gripper_open", spec["observation/gripper_open"]),
            "tool_poses": self._array(obs, "observation/tool_poses", spec["observation/tool_poses"]),
        }
        if self.config.object_state:
            snap["object_state"] = self._array(obs, "observation/object_state", spec["observation/object_state"])
        now = None
        if self.config.obs_mode == "rgbd":
            views = []
            for cam in self.config.cameras:
                k = f"observation/images/{cam}/"
                views.append(tuple(self._array(obs, k + f, spec[k + f]) for f in IMAGE_FIELDS))
            now = stack_views(views)
        return snap, now, prompt

    def infer(self, obs, session: Session) -> dict:
        """The reply to one request (raises :class:`RequestError` for a bad one, leaving ``session`` as it was)."""
        from kstar.policy.agent import snapshot_observation

        snap, now, prompt = self.parse(obs)
        if obs.get("reset"):
            session.reset(int(obs.get("seed", 0)))
        t0 = time.perf_counter()
        history, frames = list(session.history), list(session.frames)
        batch = snapshot_observation(self.config, snap, now, history, frames)
        with self._lock:
            if prompt not in session.text_cache:
                session.text_cache[prompt] = self.policy.text.encode([prompt])
            pred = self.policy.model.predict_action(batch, session.text_cache[prompt], generator=session.generator)
        session.history = history + [snap["joint_positions"].astype(np.float32)]
        session.frames = frames
        pos, quat = pred["pos"][0].float().numpy(), pred["quat"][0].float().numpy()  # [m, 2, 3], [m, 2, 4]
        grip = pred["gripper_open"][0].float().numpy()[..., None]  # [m, 2, 1]
        reply = {"actions": np.concatenate([pos, quat, grip], axis=-1).reshape(len(pos), -1).astype(np.float32)}
        if pred["joints"] is not None:
            reply["joints"] = pred["joints"][0].float().numpy()
        reply["server_timing"] = {"infer_ms": 1000 * (time.perf_counter() - t0)}
        return reply

    # ------------------------------------------------------------------ the websocket
    async def _handler(self, websocket) -> None:
        session = Session()  # each connection its own episode history
        await answer(websocket, self.metadata(), lambda obs: self.infer(obs, session), RequestError)

    async def serve(self, host: str = "127.0.0.1", port: int = 8000, ready=None) -> None:
        """Serve until cancelled; ``ready(port)`` is called once listening (port 0 picks a free one)."""
        await listen(self._handler, host, port, ready)


class BackgroundServer:
    """A :class:`PolicyServer` on its own thread and event loop (tests, ``kstar eval --remote`` demos)."""

    def __init__(self, server: PolicyServer, host: str = "127.0.0.1", port: int = 0):
        self.server, self.host = server, host
        self._ready = threading.Event()
        self.port = port
        self._loop = asyncio.new_event_loop()
        self._task = None
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        self._task = self._loop.create_task(self.server.serve(self.host, self.port, ready=self._bound))
        try:
            self._loop.run_until_complete(self._task)
        except asyncio.CancelledError:
            pass

    def _bound(self, port: int) -> None:
        self.port = port
        self._ready.set()

    def __enter__(self) -> BackgroundServer:
        self._thread.start()
        if not self._ready.wait(30):
            raise KStarError("the policy server did not start within 30 s")
        return self

    def __exit__(self, *exc) -> None:
        self._loop.call_soon_threadsafe(self._task.cancel)
        self._thread.join(10)

    @property
    def uri(self) -> str:
        return f"ws://{self.host}:{self.port}"


# ---------------------------------------------------------------------------------------------- client
def wait_for_server(uri: str, timeout: float = 30.0) -> None:
    """Poll ``/healthz`` until the server answers (openpi_client 0.1.2 does not retry a refused connect)."""
    import urllib.request

    url = uri.replace("ws://", "http://").replace("wss://", "https://").rstrip("/") + "/healthz"
    deadline = time.monotonic() + timeout
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        if time.monotonic() > deadline:
            raise KStarError(f"no policy server answers at {uri} (GET /healthz) after {timeout:.0f} s")
        time.sleep(0.2)


def connect(uri: str):
    """openpi's own client connected to ``uri`` (``ws://host:port``)."""
    try:
        from openpi_client.websocket_client_policy import WebsocketClientPolicy
    except ImportError as exc:
        raise KStarError("kstar eval --remote uses openpi's client: pip install openpi-client") from exc
    wait_for_server(uri)
    host, _, port = uri.removeprefix("ws://").rstrip("/").rpartition(":")
    return WebsocketClientPolicy(host=host, port=int(port))


def snapshot_request(obs, metadata: dict, reset: bool = False, seed: int | None = None) -> dict:
    """The observation dict of a :class:`~kstar.data.observation.RobotObservation` (the simulator's:
    ``env.observation()``), as the server's metadata asks for it: only the keys its ``observation_spec``
    lists (a LeRobot server, :mod:`kstar.baselines.lerobot_server`, asks for ``observation/state`` in
    LeRobot's layout and RGB only)."""
    from kstar.interop import features as F

    s, spec = obs.state, metadata["observation_spec"]
    req = {"prompt": obs.instruction}
    for name in ("joint_positions", "gripper_open", "tool_poses", "object_state"):
        if f"observation/{name}" in spec:
            req[f"observation/{name}"] = np.asarray(s[name], dtype=np.float64)
    if "observation/state" in spec:  # LeRobot's observation.state, as kstar export writes it
        joints = np.asarray(s["joint_positions"], dtype=np.float32)[None]
        opening = np.asarray(s["gripper_opening"], dtype=np.float32)[None] / np.float32(metadata["gripper_range"])
        req["observation/state"] = F.pack(joints, opening, metadata["dof"])[0]
    if metadata["cameras"]:
        frames = obs.frames(metadata["cameras"], metadata["image_size"])
        for cam in metadata["cameras"]:
            f = frames[cam]
            for name, value in zip(IMAGE_FIELDS, (f.rgb, f.depth, f.intrinsics, f.extrinsics), strict=True):
                if f"observation/images/{cam}/{name}" in spec:
                    req[f"observation/images/{cam}/{name}"] = np.ascontiguousarray(value)
    if reset:
        req["reset"] = True
        if seed is not None:
            req["seed"] = int(seed)
    return req


class RemoteAgent:
    """A policy server as a policy of the episode loop: the first request of an episode resets the
    connection's history with the episode's seed (so the server samples as ``kstar eval`` would in
    process); ``replies`` keeps the episode's raw replies. Its action space is the server's: keyframe
    poses (``kstar serve``) or, where the metadata says ``joint_trajectory`` (a LeRobot policy,
    :mod:`kstar.baselines.lerobot_server`), the next control steps' joint targets in LeRobot's layout, run
    for ``max_episode_steps`` control steps."""

    def __init__(self, client):
        self.client = client
        self.metadata = client.get_server_metadata()
        self.action_space = self.metadata.get("action_space", "keyframe_pose")
        self.seed, self.first = 0, True
        self.replies: list[dict] = []

    def reset(self, instruction: str, seed: int) -> None:
        self.seed, self.first, self.replies = int(seed), True, []

    def decision_budget(self, max_decisions: int) -> int:
        if self.action_space == "joint_trajectory":
            steps = self.metadata["action_spec"]["actions"]["shape"][0]
            return -(-int(self.metadata["max_episode_steps"]) // steps)
        return max_decisions

    def _ask(self, obs) -> dict:
        reply = self.client.infer(snapshot_request(obs, self.metadata, reset=self.first, seed=self.seed))
        self.first = False
        self.replies.append(reply)
        return reply

    def predict(self, obs) -> dict:
        """The server's whole chunk as ``KStarPolicy.predict_action``'s dict (B = 1, torch)."""
        reply = self._ask(obs)
        a = torch.as_tensor(np.array(reply["actions"], dtype=np.float32)).reshape(1, -1, 2, len(ACTION_PER_ARM))
        joints = reply.get("joints")
        return {
            "pos": a[..., :3],
            "quat": a[..., 3:7],
            "gripper_open": a[..., 7] > 0.5,
            "joints": torch.as_tensor(np.array(joints, dtype=np.float32))[None] if joints is not None else None,
        }

    def select_action(self, obs) -> dict:
        if self.action_space == "joint_trajectory":
            from kstar.interop import features as F

            actions = np.asarray(self._ask(obs)["actions"], dtype=np.float64)
            joints, grip = F.unpack(actions, self.metadata["dof"])
            return {"joints": joints, "gripper_open": grip > 0.5}
        from kstar.policy.agent import first_keyframe

        return first_keyframe(self.predict(obs))
