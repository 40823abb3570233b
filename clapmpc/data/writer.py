"""Write demonstrations to HDF5: episodes atomic and resumable (the layout: :mod:`clapmpc.schema.demo`)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np

from clapmpc.data.checksum import READ_ERRORS, episode_digest, listed_episodes, seal_header, verify_episode
from clapmpc.data.keyframe import KeyFrame
from clapmpc.errors import DatasetError
from clapmpc.schema import demo as S


def _create(path: Path, header: dict[str, str]) -> None:
    """A new, empty demonstration file with its sealed header, created under a temporary name and renamed."""
    tmp = path.with_name(f".{path.name}.creating")
    with h5py.File(tmp, "w") as f:
        data = f.create_group(S.DATA)
        data.attrs["format_version"] = S.FORMAT_VERSION
        for key, value in header.items():
            if value:
                data.attrs[key] = value
        seal_header(data, [])
    os.replace(tmp, path)


def _write_keyframe(group: h5py.Group, kf: KeyFrame) -> None:
    obs = group.create_group(S.OBS)
    obs["q"], obs["dq"], obs["gripper"] = kf.obs.q, kf.obs.dq, kf.obs.gripper
    cams = obs.create_group(S.CAMERAS)
    for name, cam in kf.obs.cameras.items():
        c = cams.create_group(name)
        c.create_dataset("rgb", data=cam.rgb, compression="gzip", compression_opts=1)
        c.create_dataset("depth", data=cam.depth.astype(np.float32), compression="gzip", compression_opts=1)
        c.create_dataset("segmentation", data=cam.segmentation, compression="gzip", compression_opts=1)
        c["K"], c["T_world_cam"] = cam.K, cam.T_world_cam
    it = group.create_group(S.INTENT)
    i = kf.intent
    it.attrs["primitive"] = i.primitive.value
    it.attrs["step_text"] = i.step_text
    it.attrs["memory"] = json.dumps(kf.memory)
    it.attrs["referred"] = str(i.metadata.get("referred", ""))
    it["T_world_tcp"] = np.asarray(i.T_world_tcp, dtype=float)
    it["gripper_width"] = np.nan if i.gripper_width is None else float(i.gripper_width)
    it["approach"], it["direction"], it["distance"] = np.asarray(i.approach), np.asarray(i.direction), i.distance
    it["roi"] = np.asarray(i.roi if i.roi is not None else np.full((2, 3), np.nan), dtype=float)


class DemoWriter:
    """Append episodes to a demonstration file; episodes are atomic and resumable.

    A new file is created complete (its header written under a temporary name, then renamed),
    so a collection killed at any moment leaves a file it can resume, or none. ``task`` and
    ``level`` (when given) are recorded in the header, and resuming a file of another robot,
    task, level or format, or a damaged one, is refused. Every episode is written with its
    checksum, and the header lists the episodes (see :mod:`clapmpc.data.checksum`).
    """

    def __init__(self, path: str | Path, robot: str, task: str = "", level: str = ""):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if not self.path.exists():
            _create(self.path, {"robot": robot, "task": task, "level": level})
        try:
            self.file = h5py.File(self.path, "a")
        except OSError as exc:
            raise DatasetError(f"{self.path}: cannot open as HDF5 ({exc}); write to a new file") from None
        try:
            data = self.file.get(S.DATA)
            if not isinstance(data, h5py.Group) or "format_version" not in data.attrs:
                raise DatasetError(f"{self.path}: not a clapmpc demonstration file; write to a new file")
            self.data = data
            self._check(data.attrs, {"format_version": S.FORMAT_VERSION})
            self.listed = listed_episodes(self.file)
            self._check(data.attrs, {"robot": robot, "task": task, "level": level})
            first = min(self.done(), default=None)  # a header of an older version may lack task and level
            if first is not None:
                self._check(data[f"{S.DEMO_PREFIX}{first}"].attrs, {"task": task, "level": level})
            for name in [k for k in data if k.startswith(S.TMP_PREFIX)]:  # an interrupted episode: drop it
                del data[name]
            if self.listed is not None:
                self._reconcile()
        except READ_ERRORS as exc:
            self.file.close()
            raise DatasetError(f"{self.path}: cannot be read ({exc}); the file is damaged") from None
        except DatasetError:
            self.file.close()
            raise

    def _reconcile(self) -> None:
        """Match the header's list with the episodes there (a kill may have come between the two)."""
        assert self.listed is not None
        found = self.done()
        missing = sorted(self.listed - found)
        if missing:
            raise DatasetError(f"{self.path}: episodes {missing} are listed but missing; the file is damaged")
        unlisted = sorted(found - self.listed)
        for index in unlisted:  # renamed into place, not yet listed: kept if whole
            name = f"{S.DEMO_PREFIX}{index}"
            try:
                verify_episode(self.file, name, required=True)
                self.listed.add(index)
            except DatasetError:
                del self.data[name]
        if unlisted:
            seal_header(self.data, self.listed)
            self.file.flush()

    def _check(self, attrs: h5py.AttributeManager, wanted: dict[str, object]) -> None:
        for key, value in wanted.items():
            held = attrs.get(key, "")
            held = held.decode() if isinstance(held, bytes) else held.item() if isinstance(held, np.generic) else held
            if value != "" and held != "" and held != value:
                shown = (held, value) if key == "format_version" else (repr(held), repr(value))
                raise DatasetError(
                    f"{self.path}: holds demonstrations with {key} {shown[0]}, not {shown[1]}; "
                    "write to a new file (one file holds one robot, task, level and format)"
                )

    def done(self) -> set[int]:
        """Indices of the episodes already in the file.

        Raises:
            DatasetError: an entry named like an episode has no index (a damaged file).
        """
        out = set()
        for key in self.data:
            if key.startswith(S.DEMO_PREFIX):
                index = key.removeprefix(S.DEMO_PREFIX)
                if not index.isdigit():
                    raise DatasetError(f"{self.path}: entry {key!r} is not demo_<index>; the file is damaged")
                out.add(int(index))
        return out

    def write(
        self,
        index: int,
        attrs: dict[str, object],
        keyframes: list[KeyFrame],
        proprio: dict[str, np.ndarray],
        waypoints: list[str] | None = None,
        wrist: dict[str, np.ndarray] | None = None,
    ) -> None:
        """Write episode ``index`` whole: its key frames, its dense tracks (``proprio``, with the
        ``waypoints`` label list the track's indices point into) and its wrist frames."""
        tmp = f"{S.TMP_PREFIX}{index}"
        if tmp in self.data:
            del self.data[tmp]
        g = self.data.create_group(tmp)
        for key, value in attrs.items():
            g.attrs[key] = value
        kfs = g.create_group(S.KEYFRAMES)
        for k, kf in enumerate(keyframes):
            _write_keyframe(kfs.create_group(str(k)), kf)
        p = g.create_group(S.PROPRIO)
        for key, value in proprio.items():
            p[key] = value
        p.attrs[S.WAYPOINTS_ATTR] = json.dumps(list(waypoints or []))
        if wrist:
            w = g.create_group(S.WRIST)
            for key, value in wrist.items():
                big = key in ("rgb", "depth")
                w.create_dataset(key, data=value, **({"compression": "gzip", "compression_opts": 1} if big else {}))
        name = f"{S.DEMO_PREFIX}{index}"
        g.attrs[S.CHECKSUM_ATTR] = episode_digest(g, name)
        self.data.move(tmp, name)
        if self.listed is not None:
            self.listed.add(index)
            seal_header(self.data, self.listed)
        self.file.flush()

    def close(self) -> None:
        self.file.close()
