"""Read the dense tracks and wrist frames of demonstrations (format 3; the layout: :mod:`clapmpc.schema.demo`).

Per demonstration, :func:`read_dense` gives the 50 Hz track (joints, gripper width, TCP pose, the
active key frame and waypoint label of every sample) and :func:`read_wrist` the wrist camera's
frames taken during the approach segments. Every problem (a missing group or key, arrays of other
lengths or shapes, indices out of range, non-finite poses) is a :class:`~clapmpc.errors.DatasetError`
naming the file and the demonstration.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from clapmpc.data.checksum import READ_ERRORS, listed_episodes, verify_episode
from clapmpc.data.reader import open_demos
from clapmpc.errors import DatasetError
from clapmpc.observation import Camera
from clapmpc.schema import demo as S

TRACK_KEYS = ("t", *S.PROPRIO_KEYS, *S.DENSE_KEYS)


@dataclass(frozen=True)
class DenseTrack:
    """A demonstration's dense track, one row per sample at :data:`~clapmpc.schema.demo.PROPRIO_HZ`.

    Attributes:
        t: (T,) time [s].
        q, dq: (T, n) arm joints [rad] and velocities [rad/s].
        gripper: (T,) gripper width [m].
        T_world_tcp: (T, 4, 4) the TCP pose at the measured joints.
        keyframe: (T,) the key frame whose intent is active (−1: none).
        waypoint: (T,) index into ``waypoints`` of the waypoint being tracked (−1: none).
        waypoints: the waypoint labels.
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    gripper: np.ndarray
    T_world_tcp: np.ndarray
    keyframe: np.ndarray
    waypoint: np.ndarray
    waypoints: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.t)

    def label(self, i: int) -> str:
        """The waypoint label of sample ``i`` ("" for none)."""
        w = int(self.waypoint[i])
        return self.waypoints[w] if w >= 0 else ""

    def samples(self, keyframe: int, labels: Iterable[str]) -> np.ndarray:
        """Indices (ascending) of the samples of key frame ``keyframe`` that track one of ``labels``."""
        ids = [k for k, name in enumerate(self.waypoints) if name in set(labels)]
        return np.flatnonzero((self.keyframe == keyframe) & np.isin(self.waypoint, ids))


@dataclass(frozen=True)
class WristFrames:
    """The wrist camera's frames of a demonstration (none when the robot has no wrist camera).

    Attributes:
        t: (M,) time [s].
        sample: (M,) the dense-track sample each frame was taken at.
        rgb: (M, h, w, 3) uint8.
        depth: (M, h, w) float32 [m], 0 where unknown.
        K: (3, 3) intrinsics [px].
        T_world_cam: (M, 4, 4) camera poses (OpenCV convention).
    """

    t: np.ndarray
    sample: np.ndarray
    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_world_cam: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    def camera(self, j: int) -> Camera:
        """Frame ``j`` as a :class:`~clapmpc.observation.Camera` (no segmentation: all −1)."""
        seg = np.full(self.depth.shape[1:], -1, dtype=np.int32)
        return Camera(self.rgb[j], self.depth[j], seg, self.K, self.T_world_cam[j])

    def nearest(self, sample: int) -> int | None:
        """The frame taken nearest dense sample ``sample`` (the earlier one on a tie); None without frames."""
        if not len(self):
            return None
        return int(np.argmin(np.abs(self.sample.astype(np.int64) - int(sample))))


def _where(f: h5py.File, demo: str) -> str:
    return f"{f.filename}: {demo}"


def _group(f: h5py.File, demo: str) -> h5py.Group:
    """The demonstration's group, checked against its checksum (see :mod:`clapmpc.data.checksum`)."""
    try:
        if S.DATA not in f or demo not in f[S.DATA]:
            raise DatasetError(f"{_where(f, demo)}: no such demonstration")
        group = f[S.DATA][demo]
    except READ_ERRORS as exc:
        raise DatasetError(f"{_where(f, demo)}: cannot be read ({exc}); the file is damaged") from None
    verify_episode(f, demo, required=listed_episodes(f) is not None)
    return group


def _arrays(group: h5py.Group, keys: tuple[str, ...], where: str) -> dict[str, np.ndarray]:
    missing = [k for k in keys if k not in group]
    if missing:
        raise DatasetError(f"{where}: {group.name} lacks {missing} (format {S.FORMAT_VERSION} has {list(keys)})")
    try:
        return {k: np.asarray(group[k][()]) for k in keys}
    except READ_ERRORS as exc:
        raise DatasetError(f"{where}: {group.name} cannot be read ({exc})") from None


def _labels(group: h5py.Group, where: str) -> tuple[str, ...]:
    try:
        raw = group.attrs.get(S.WAYPOINTS_ATTR)
    except READ_ERRORS as exc:
        raise DatasetError(f"{where}: {group.name}.{S.WAYPOINTS_ATTR} cannot be read ({exc})") from None
    if raw is None:
        raise DatasetError(f"{where}: {group.name} has no {S.WAYPOINTS_ATTR!r} attribute (the waypoint labels)")
    try:
        labels = json.loads(raw)
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"{where}: {group.name}.{S.WAYPOINTS_ATTR} is not JSON ({exc})") from None
    if not isinstance(labels, list) or not all(isinstance(x, str) for x in labels):
        raise DatasetError(f"{where}: {group.name}.{S.WAYPOINTS_ATTR} must be a JSON list of labels, got {raw!r}")
    return tuple(labels)


def _check_shape(where: str, name: str, a: np.ndarray, shape: tuple[int | None, ...]) -> None:
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape, strict=True)):
        want = tuple("*" if s is None else s for s in shape)
        raise DatasetError(f"{where}: {name} has shape {a.shape}, expected {want}")


def _check_range(where: str, name: str, a: np.ndarray, lo: int, hi: int) -> None:
    bad = (a < lo) | (a >= hi)
    if np.any(bad):
        raise DatasetError(f"{where}: {name} holds {int(a[bad][0])}, expected values in [{lo}, {hi})")


def read_dense(f: h5py.File, demo: str) -> DenseTrack:
    """The dense track of demonstration ``demo`` of an open demonstration file.

    Raises:
        DatasetError: see the module docstring.
    """
    try:
        return _read_dense(f, demo)
    except READ_ERRORS as exc:
        raise DatasetError(f"{_where(f, demo)}: the dense track cannot be read ({exc}); the file is damaged") from None


def _read_dense(f: h5py.File, demo: str) -> DenseTrack:
    where = _where(f, demo)
    g = _group(f, demo)
    if S.PROPRIO not in g:
        raise DatasetError(f"{where}: no {S.PROPRIO} group (the dense track)")
    p = g[S.PROPRIO]
    a = _arrays(p, TRACK_KEYS, where)
    labels = _labels(p, where)
    n = len(a["t"])
    _check_shape(where, "proprio/t", a["t"], (n,))
    _check_shape(where, "proprio/q", a["q"], (n, None))
    _check_shape(where, "proprio/dq", a["dq"], a["q"].shape)
    _check_shape(where, "proprio/gripper", a["gripper"], (n,))
    _check_shape(where, "proprio/T_world_tcp", a["T_world_tcp"], (n, 4, 4))
    _check_shape(where, "proprio/keyframe", a["keyframe"], (n,))
    _check_shape(where, "proprio/waypoint", a["waypoint"], (n,))
    for name in ("t", "gripper", "T_world_tcp"):
        if not np.all(np.isfinite(a[name])):
            raise DatasetError(f"{where}: proprio/{name} is not finite")
    keyframes = len(g[S.KEYFRAMES]) if S.KEYFRAMES in g else 0
    _check_range(where, "proprio/keyframe", a["keyframe"], -1, keyframes)
    _check_range(where, "proprio/waypoint", a["waypoint"], -1, len(labels))
    return DenseTrack(
        t=a["t"].astype(float),
        q=a["q"].astype(float),
        dq=a["dq"].astype(float),
        gripper=a["gripper"].astype(float),
        T_world_tcp=a["T_world_tcp"].astype(float),
        keyframe=a["keyframe"].astype(np.int64),
        waypoint=a["waypoint"].astype(np.int64),
        waypoints=labels,
    )


def _empty_wrist() -> WristFrames:
    return WristFrames(np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros((0, 1, 1, 3), dtype=np.uint8),
                       np.zeros((0, 1, 1), dtype=np.float32), np.eye(3), np.zeros((0, 4, 4)))  # fmt: skip


def read_wrist(f: h5py.File, demo: str, samples: int | None = None) -> WristFrames:
    """The wrist frames of demonstration ``demo`` (none when it has no ``wrist`` group).

    Args:
        f: an open demonstration file.
        demo: the demonstration's group name.
        samples: the dense track's length, to check the frames' sample indices against.

    Raises:
        DatasetError: see the module docstring.
    """
    try:
        return _read_wrist(f, demo, samples)
    except READ_ERRORS as exc:
        raise DatasetError(f"{_where(f, demo)}: the wrist frames cannot be read ({exc}); the file is damaged") from None


def _read_wrist(f: h5py.File, demo: str, samples: int | None) -> WristFrames:
    where = _where(f, demo)
    g = _group(f, demo)
    if S.WRIST not in g:
        return _empty_wrist()
    a = _arrays(g[S.WRIST], S.WRIST_KEYS, where)
    m = len(a["t"])
    _check_shape(where, "wrist/t", a["t"], (m,))
    _check_shape(where, "wrist/sample", a["sample"], (m,))
    _check_shape(where, "wrist/rgb", a["rgb"], (m, None, None, 3))
    _check_shape(where, "wrist/depth", a["depth"], a["rgb"].shape[:3])
    _check_shape(where, "wrist/K", a["K"], (3, 3))
    _check_shape(where, "wrist/T_world_cam", a["T_world_cam"], (m, 4, 4))
    if a["rgb"].dtype != np.uint8:
        raise DatasetError(f"{where}: wrist/rgb is {a['rgb'].dtype}, expected uint8")
    if not (np.all(np.isfinite(a["K"])) and np.all(np.isfinite(a["T_world_cam"]))):
        raise DatasetError(f"{where}: wrist/K or wrist/T_world_cam is not finite")
    if samples is not None:
        _check_range(where, "wrist/sample", a["sample"], 0, samples)
    return WristFrames(
        t=a["t"].astype(float),
        sample=a["sample"].astype(np.int64),
        rgb=a["rgb"],
        depth=a["depth"].astype(np.float32),
        K=a["K"].astype(float),
        T_world_cam=a["T_world_cam"].astype(float),
    )


def read_demo(path: str | Path, demo: str) -> tuple[DenseTrack, WristFrames]:
    """The dense track and wrist frames of one demonstration of a file.

    Raises:
        DatasetError: the file is not a demonstration file, or see the module docstring.
    """
    with open_demos(path) as f:
        track = read_dense(f, demo)
        return track, read_wrist(f, demo, len(track))
