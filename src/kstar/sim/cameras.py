"""The six RLBench2 cameras: RGB, depth in metres, intrinsics, extrinsics and world point clouds.

Names as in RLBench2: ``front``, ``overhead``, ``over_shoulder_left``, ``over_shoulder_right`` (fixed
in the scene) and ``wrist_left``, ``wrist_right`` (robosuite's ``eye_in_hand`` camera of each Panda).

Conventions (one place for every consumer):
- ``rgb``: ``[H, W, 3]`` uint8; ``depth``: ``[H, W]`` float32 metres along the optical axis.
- ``intrinsics``: 3x3 pinhole ``K`` (pixels; square pixels, principal point at the centre).
- ``extrinsics``: 4x4 camera-to-world in the OpenCV convention (x right, y down, z forward), so a
  pixel ``(u, v)`` at depth ``d`` is ``extrinsics @ [d * K^-1 [u, v, 1], 1]`` in the world.
- ``points``: ``[H, W, 3]`` float32 world coordinates of every pixel (from the three above).

Rendering is offscreen (``MUJOCO_GL=egl``), one OpenGL context per image size, created only when a
frame is asked for.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from kstar import scene
from kstar.data.frames import depth_to_points

CAMERA_NAMES = scene.CAMERA_NAMES

#: kstar camera -> MuJoCo camera of the Panda scene (the wrist cameras are robosuite's ``eye_in_hand``).
PANDA_CAMERAS = {
    "front": "front",
    "overhead": "overhead",
    "over_shoulder_left": "over_shoulder_left",
    "over_shoulder_right": "over_shoulder_right",
    "wrist_left": "robot0_eye_in_hand",
    "wrist_right": "robot1_eye_in_hand",
}

_T = scene.TABLE_TOP_Z
#: Fixed cameras: (position, look-at point, vertical field of view in degrees).
FIXED_CAMERAS = {
    "front": ((0.0, -1.5, _T + 0.8), (0.0, 0.0, _T + 0.1), 60.0),
    "overhead": ((0.0, -0.3, _T + 1.6), (0.0, 0.0, _T), 60.0),
    "over_shoulder_left": ((-0.9, -0.5, _T + 0.75), (0.05, 0.05, _T), 60.0),
    "over_shoulder_right": ((0.9, -0.5, _T + 0.75), (-0.05, 0.05, _T), 60.0),
}


def look_at_quat(pos, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``wxyz`` quaternion of a MuJoCo camera at ``pos`` looking at ``target`` (camera -z forward, +y up)."""
    forward = np.asarray(target, float) - np.asarray(pos, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    cam_up = np.cross(right, forward)
    mat = np.stack([right, cam_up, -forward], axis=1)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.flatten())
    return quat


@dataclass(frozen=True)
class CameraFrame:
    rgb: np.ndarray  # [H, W, 3] uint8
    depth: np.ndarray  # [H, W] float32, metres
    intrinsics: np.ndarray  # [3, 3]
    extrinsics: np.ndarray  # [4, 4] camera-to-world, OpenCV axes

    @property
    def points(self) -> np.ndarray:
        return depth_to_points(self.depth, self.intrinsics, self.extrinsics)


def intrinsics_from_fovy(fovy_deg: float, height: int, width: int) -> np.ndarray:
    f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def camera_extrinsics(model: mujoco.MjModel, data: mujoco.MjData, cam_id: int) -> np.ndarray:
    """Camera-to-world 4x4 in OpenCV axes (MuJoCo cameras look along their -z with +y up)."""
    out = np.eye(4)
    out[:3, :3] = data.cam_xmat[cam_id].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
    out[:3, 3] = data.cam_xpos[cam_id]
    return out


class CameraRig:
    """Renders named cameras of a MuJoCo model at a square resolution, RGB and depth in one pass.

    ``camera_map`` names the MuJoCo camera of each kstar camera (default: the Panda scene's),
    ``hidden_groups`` the geom groups not drawn.

    Uses MuJoCo's low-level renderer (one OpenGL context per rig, ``mjr_readPixels`` for colour and
    depth together); shadows, reflections and multisampling are off, which more than halves the cost
    of software rendering (and :mod:`kstar.sim.light_meshes` draws simplified visual meshes).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        size: int = scene.IMAGE_SIZE,
        camera_map: dict[str, str] | None = None,
        hidden_groups: tuple[int, ...] = (0,),
    ):
        self.model = model
        self.size = size
        self.hidden_groups = tuple(hidden_groups)
        self._ctx = None
        self._ids = {}
        for name in CAMERA_NAMES:
            mj_name = (camera_map or PANDA_CAMERAS)[name]
            cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, mj_name)
            if cam_id < 0:
                raise KeyError(f"camera {mj_name!r} is not in the model")
            self._ids[name] = cam_id

    def _ensure(self) -> None:
        if self._ctx is not None:
            return
        m = self.model
        m.vis.global_.offwidth = max(m.vis.global_.offwidth, self.size)
        m.vis.global_.offheight = max(m.vis.global_.offheight, self.size)
        m.vis.quality.offsamples = 0  # no multisampling: 27% faster in software, and depth edges stay exact
        self._gl = mujoco.GLContext(self.size, self.size)
        self._gl.make_current()
        self._scene = mujoco.MjvScene(m, maxgeom=10000)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self._ctx = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        self._option = mujoco.MjvOption()
        for group in self.hidden_groups:  # e.g. robosuite's collision geoms (group 0)
            self._option.geomgroup[group] = 0
        self._perturb = mujoco.MjvPerturb()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._viewport = mujoco.MjrRect(0, 0, self.size, self.size)
        extent = m.stat.extent
        self._near, self._far = m.vis.map.znear * extent, m.vis.map.zfar * extent

    def render(self, data: mujoco.MjData, names=CAMERA_NAMES) -> dict[str, CameraFrame]:
        self._ensure()
        self._gl.make_current()
        frames = {}
        rgb = np.empty((self.size, self.size, 3), dtype=np.uint8)
        zbuf = np.empty((self.size, self.size), dtype=np.float32)
        for name in names:
            cam_id = self._ids[name]
            self._camera.fixedcamid = cam_id
            mujoco.mjv_updateScene(
                self.model, data, self._option, self._perturb, self._camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene
            )
            mujoco.mjr_render(self._viewport, self._scene, self._ctx)
            mujoco.mjr_readPixels(rgb, zbuf, self._viewport, self._ctx)
            near, far = self._near, self._far
            depth = near / (1.0 - zbuf * (1.0 - near / far))  # OpenGL z-buffer -> metres
            frames[name] = CameraFrame(
                rgb=np.flipud(rgb).copy(),
                depth=np.flipud(depth).astype(np.float32),
                intrinsics=intrinsics_from_fovy(float(self.model.cam_fovy[cam_id]), self.size, self.size),
                extrinsics=camera_extrinsics(self.model, data, cam_id),
            )
        return frames

    def close(self) -> None:
        if self._ctx is not None:
            self._ctx.free()
            self._gl.free()
            self._ctx = None
