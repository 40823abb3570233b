"""Offscreen rendering helpers (``MUJOCO_GL=egl`` renders on a CPU through Mesa)."""

from __future__ import annotations

import contextlib
from pathlib import Path

import mujoco
import numpy as np

from clapmpc.errors import ClapmpcError

_llvm_ordered = False


def load_llvm_users_first() -> None:
    """Load triton (which torch imports lazily, e.g. when an optimizer is built) before Mesa's GL.

    Both carry LLVM; when Mesa's llvmpipe (``MUJOCO_GL=egl`` on a CPU) is loaded first, the
    later import of triton crashes the process. Loading triton first (about a second) is safe.
    """
    global _llvm_ordered
    if not _llvm_ordered:
        _llvm_ordered = True
        with contextlib.suppress(Exception):  # not installed, or unusable here: nothing to order
            import triton  # noqa: F401


class FrameRenderer:
    """RGB frames of a camera, with shadows and reflections off (30× faster on a CPU)."""

    def __init__(self, model: mujoco.MjModel, height: int = 240, width: int = 320):
        load_llvm_users_first()
        try:
            self._renderer = mujoco.Renderer(model, height, width)
        except Exception as exc:  # the GL backend is a system library: say which one failed
            raise ClapmpcError(
                f"offscreen rendering is unavailable (MUJOCO_GL=egl needs libEGL and Mesa): {exc}"
            ) from None

    def render(self, data: mujoco.MjData, camera: str | int | mujoco.MjvCamera = -1) -> np.ndarray:
        self._renderer.update_scene(data, camera)
        scene = self._renderer.scene
        scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        return self._renderer.render().copy()

    def close(self) -> None:
        self._renderer.close()


def write_video(frames: list[np.ndarray], path: str | Path, fps: int = 25) -> Path:
    """Write frames as an H.264 MP4 (imageio + its bundled ffmpeg)."""
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with imageio.get_writer(path, fps=fps, codec="libx264", quality=7, macro_block_size=8) as writer:
        for frame in frames:
            writer.append_data(frame)  # type: ignore[attr-defined]
    return path
