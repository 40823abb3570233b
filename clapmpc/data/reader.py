"""Read demonstration files: episodes, and a PyTorch ``Dataset`` of key frames."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from clapmpc.errors import DatasetError
from clapmpc.schema import demo as S


def open_demos(path: str | Path) -> h5py.File:
    """Open a demonstration file read-only, checking its format.

    Raises:
        DatasetError: missing, not HDF5, or not of this schema.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise DatasetError(f"{path}: not a readable HDF5 file ({exc})") from None
    version = f[S.DATA].attrs.get("format_version") if S.DATA in f else None
    if version != S.FORMAT_VERSION:
        f.close()
        if isinstance(version, (int, np.integer)) and version < S.FORMAT_VERSION:
            raise DatasetError(
                f"{path}: demonstration format {int(version)} has no dense tracks or wrist frames "
                f"(format {S.FORMAT_VERSION} expected); collect it again with `clapmpc collect`"
            )
        raise DatasetError(f"{path}: not a clapmpc demonstration file (format {S.FORMAT_VERSION} expected)")
    return f


def demo_names(f: h5py.File) -> list[str]:
    names = [k for k in f[S.DATA] if k.startswith(S.DEMO_PREFIX)]
    return sorted(names, key=lambda k: int(k.removeprefix(S.DEMO_PREFIX)))


def _action_of(intents: list[Any]) -> list[int]:
    """Per key frame of one demonstration, the key frame (index into ``intents``) that does its step.

    A step may take several key frames: a move to a posture before a handle is pulled, a carry
    before a place. Such a REACH leads into a later key frame of the same step (same text and
    memory) with another primitive; that one is what the step does. Every other key frame does
    its own step.
    """

    def step(a: Any) -> tuple[str, str]:
        return str(a["step_text"]), str(a["memory"])

    out = []
    for i, a in enumerate(intents):
        later = [j for j in range(i + 1, len(intents)) if step(intents[j]) == step(a)]
        action = next((j for j in later if str(intents[j]["primitive"]) != "reach"), i)
        out.append(action if str(a["primitive"]) == "reach" else i)
    return out


class KeyframeDataset(Dataset[dict[str, Any]]):
    """Every key frame of every successful demonstration, as tensors.

    An item: ``rgb`` (V, 3, H, W) float in [0, 1], ``depth`` (V, H, W), ``segmentation``,
    ``K`` (V, 3, 3), ``T_world_cam`` (V, 4, 4), ``q``, ``gripper``, the intent's ``T_world_tcp``,
    ``gripper_width``, ``primitive``, the texts ``instruction``, ``step_text``, ``memory``, the
    ``referred`` entity and the episode's ``segments`` (entity → segmentation ids).
    ``action_of[i]`` is the key frame that does key frame ``i``'s step (see :func:`_action_of`).
    """

    def __init__(self, path: str | Path, cameras: tuple[str, ...] | None = None, successes_only: bool = True):
        self.path = Path(path)
        self.index: list[tuple[str, str]] = []
        self.action_of: list[int] = []
        with open_demos(self.path) as f:
            for name in demo_names(f):
                demo = f[S.DATA][name]
                if successes_only and not bool(demo.attrs.get("success", False)):
                    continue
                keys = sorted(demo[S.KEYFRAMES], key=int)
                first = len(self.index)
                self.index += [(name, k) for k in keys]
                self.action_of += [first + j for j in _action_of([demo[S.KEYFRAMES][k][S.INTENT].attrs for k in keys])]
            if self.index and cameras is None:
                name, k = self.index[0]
                cameras = tuple(sorted(f[S.DATA][name][S.KEYFRAMES][k][S.OBS][S.CAMERAS]))
        self.cameras = cameras or ()
        self._file: h5py.File | None = None

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, Any]:
        if self._file is None:  # opened lazily, once per worker process
            self._file = open_demos(self.path)
        name, k = self.index[i]
        demo = self._file[S.DATA][name]
        kf = demo[S.KEYFRAMES][k]
        try:
            cams = [kf[S.OBS][S.CAMERAS][c] for c in self.cameras]
            out: dict[str, Any] = {
                "rgb": torch.from_numpy(np.stack([c["rgb"][()] for c in cams])).permute(0, 3, 1, 2).float() / 255.0,
                "depth": torch.from_numpy(np.stack([c["depth"][()] for c in cams])),
                "segmentation": torch.from_numpy(np.stack([c["segmentation"][()] for c in cams])),
                "K": torch.from_numpy(np.stack([c["K"][()] for c in cams])),
                "T_world_cam": torch.from_numpy(np.stack([c["T_world_cam"][()] for c in cams])),
                "q": torch.from_numpy(kf[S.OBS]["q"][()]),
                "gripper": float(kf[S.OBS]["gripper"][()]),
                "T_world_tcp": torch.from_numpy(kf[S.INTENT]["T_world_tcp"][()]),
                "gripper_width": float(kf[S.INTENT]["gripper_width"][()]),
                "approach": torch.from_numpy(np.asarray(kf[S.INTENT]["approach"][()], dtype=float)),
                "direction": torch.from_numpy(np.asarray(kf[S.INTENT]["direction"][()], dtype=float)),
                "distance": float(kf[S.INTENT]["distance"][()]),
                "primitive": str(kf[S.INTENT].attrs["primitive"]),
                "step_text": str(kf[S.INTENT].attrs["step_text"]),
                "memory": json.loads(kf[S.INTENT].attrs["memory"]),
                "referred": str(kf[S.INTENT].attrs["referred"]),
                "segments": json.loads(demo.attrs["segments"]),
                "instruction": str(demo.attrs["instruction"]),
                "task": str(demo.attrs["task"]),
            }
        except (KeyError, ValueError) as exc:
            raise DatasetError(f"{self.path}: {name}/keyframes/{k} does not follow the schema ({exc})") from None
        return out
