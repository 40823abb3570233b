"""Read demonstration files: episodes, and a PyTorch ``Dataset`` of key frames."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from clapmpc.data.checksum import READ_ERRORS, listed_episodes, verify_episode
from clapmpc.errors import DatasetError
from clapmpc.schema import demo as S


def open_demos(path: str | Path) -> h5py.File:
    """Open a demonstration file read-only, checking its format and its header's checksum.

    Raises:
        DatasetError: missing, not HDF5, not of this schema, or a damaged header.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise DatasetError(f"{path}: not a readable HDF5 file ({exc})") from None
    try:
        version = f[S.DATA].attrs.get("format_version") if S.DATA in f else None
    except READ_ERRORS as exc:
        f.close()
        raise DatasetError(f"{path}: the /{S.DATA} header cannot be read ({exc}); the file is damaged") from None
    if version != S.FORMAT_VERSION:
        f.close()
        if isinstance(version, (int, np.integer)) and version < S.FORMAT_VERSION:
            raise DatasetError(
                f"{path}: demonstration format {int(version)} has no dense tracks or wrist frames "
                f"(format {S.FORMAT_VERSION} expected); collect it again with `clapmpc collect`"
            )
        raise DatasetError(f"{path}: not a clapmpc demonstration file (format {S.FORMAT_VERSION} expected)")
    try:
        listed_episodes(f)
    except DatasetError:
        f.close()
        raise
    return f


def demo_names(f: h5py.File, verify: bool = True) -> list[str]:
    """The episodes of an open demonstration file, by index; each checked against its checksum.

    Args:
        f: a file from :func:`open_demos`.
        verify: check every episode (once per process and file version, see
            :mod:`clapmpc.data.checksum`) and that the episodes are those the header lists.

    Raises:
        DatasetError: an entry that is no episode name, an episode the header lists but the file
            lacks, or an episode that cannot be read or differs from its checksum.
    """
    try:
        keys = list(f[S.DATA])
    except READ_ERRORS as exc:
        raise DatasetError(f"{f.filename}: /{S.DATA} cannot be listed ({exc}); the file is damaged") from None
    found: dict[int, str] = {}
    for key in keys:
        if key.startswith(S.DEMO_PREFIX):
            index = key.removeprefix(S.DEMO_PREFIX)
            if not index.isdigit():
                raise DatasetError(f"{f.filename}: entry {key!r} is not demo_<index>; the file is damaged")
            found[int(index)] = key
    names = [found[i] for i in sorted(found)]
    if verify:
        listed = listed_episodes(f)
        missing = sorted(listed - set(found)) if listed is not None else []
        if missing:
            raise DatasetError(f"{f.filename}: episodes {missing} are listed but missing; the file is damaged")
        for name in names:
            verify_episode(f, name, required=listed is not None)
    return names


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
                try:
                    self._add(f[S.DATA][name], name, successes_only)
                except READ_ERRORS as exc:
                    raise DatasetError(f"{self.path}: {name} does not follow the schema ({exc})") from None
            if self.index and cameras is None:
                name, k = self.index[0]
                try:
                    cameras = tuple(sorted(f[S.DATA][name][S.KEYFRAMES][k][S.OBS][S.CAMERAS]))
                except READ_ERRORS as exc:
                    raise DatasetError(f"{self.path}: {name}/keyframes/{k} has no cameras ({exc})") from None
        self.cameras = cameras or ()
        self._file: h5py.File | None = None

    def _add(self, demo: h5py.Group, name: str, successes_only: bool) -> None:
        if successes_only and not bool(demo.attrs.get("success", False)):
            return
        keys = sorted(demo[S.KEYFRAMES], key=int)
        first = len(self.index)
        self.index += [(name, k) for k in keys]
        self.action_of += [first + j for j in _action_of([demo[S.KEYFRAMES][k][S.INTENT].attrs for k in keys])]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, Any]:
        if self._file is None:  # opened lazily, once per worker process
            self._file = open_demos(self.path)
        name, k = self.index[i]
        try:
            demo = self._file[S.DATA][name]
            kf = demo[S.KEYFRAMES][k]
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
        except READ_ERRORS as exc:
            raise DatasetError(f"{self.path}: {name}/keyframes/{k} does not follow the schema ({exc})") from None
        return out
