"""Episode videos: the left camera at 25 fps with the instruction and the current step written on them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from clapmpc.sim.env import TaskEnv
from clapmpc.sim.render import FrameRenderer, write_video

VIDEO_FPS = 25
VIDEO_CAMERA = "cam/left"


class VideoRecorder:
    """Frames of one camera with the instruction and the current step written on them."""

    def __init__(self, env: TaskEnv, path: str | Path):
        self.path = path
        self.renderer = FrameRenderer(env.model, 360, 480)
        self.every = max(1, round(1.0 / (VIDEO_FPS * env.dt)))
        self.frames: list[np.ndarray] = []
        self.count = 0

    def tick(self, env: TaskEnv, step_text: str) -> None:
        if self.count % self.every == 0:
            frame = self.renderer.render(env.sim.data, VIDEO_CAMERA)
            self.frames.append(_caption(frame, env.task.instruction, step_text))
        self.count += 1

    def close(self) -> None:
        self.renderer.close()
        write_video(self.frames, self.path, VIDEO_FPS)


def _caption(frame: np.ndarray, instruction: str, step: str) -> np.ndarray:
    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    draw.rectangle((0, 0, img.width, 34), fill=(0, 0, 0))
    draw.text((6, 3), instruction, fill=(255, 255, 255))
    draw.text((6, 18), f"step: {step}" if step else "", fill=(255, 220, 120))
    return np.asarray(img)
