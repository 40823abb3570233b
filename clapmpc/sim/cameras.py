"""RGB-D and segmentation from the scene's fixed cameras (offscreen, ``MUJOCO_GL=egl``)."""

from __future__ import annotations

import mujoco
import numpy as np

from clapmpc.observation import Camera
from clapmpc.sim.render import load_llvm_users_first

RESOLUTION = (128, 128)  # (height, width)
_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])  # MuJoCo cameras look along −z with +y up


def intrinsics(fovy_deg: float, height: int, width: int) -> np.ndarray:
    f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


_renderers: dict[tuple[int, int], tuple[mujoco.MjModel, mujoco.Renderer]] = {}


def _renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """One renderer per image size, for the latest model (each episode compiles a new model)."""
    key = (height, width)
    held = _renderers.get(key)
    if held is not None and held[0] is model:
        return held[1]
    if held is not None:
        held[1].close()  # a renderer holds a GL context and buffers: free them, do not pile them up
    load_llvm_users_first()
    renderer = mujoco.Renderer(model, height, width)
    _renderers[key] = (model, renderer)
    return renderer


def render_cameras(
    model: mujoco.MjModel, data: mujoco.MjData, names: tuple[str, ...], resolution: tuple[int, int] = RESOLUTION
) -> dict[str, Camera]:
    """Every named camera's RGB, depth [m], geom segmentation, intrinsics and OpenCV extrinsics."""
    h, w = resolution
    r = _renderer(model, h, w)
    out = {}
    for name in names:
        cam = model.camera(name).id
        r.update_scene(data, name)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        rgb = r.render().copy()
        r.enable_depth_rendering()
        depth = r.render().copy()
        r.disable_depth_rendering()
        r.enable_segmentation_rendering()
        seg = r.render()
        r.disable_segmentation_rendering()
        ids = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1).astype(np.int32)
        T = np.eye(4)
        T[:3, :3] = data.cam_xmat[cam].reshape(3, 3) @ _MJ_TO_CV
        T[:3, 3] = data.cam_xpos[cam]
        out[name.removeprefix("cam/")] = Camera(rgb, depth, ids, intrinsics(float(model.cam_fovy[cam]), h, w), T)
    return out
