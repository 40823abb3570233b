"""Macro-token labels (Libra-VLA): TCP displacements over a horizon, quantized by a fitted codec.

The displacements come from the 50 Hz proprio trajectory of each demonstration; a
:class:`~clapmpc.tokens.MacroTokenCodec` fitted on the dataset (:func:`fit_token_codec`) turns
them into token ids, one label per key frame (:func:`keyframe_tokens`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from clapmpc.data.checksum import READ_ERRORS
from clapmpc.data.reader import demo_names, open_demos
from clapmpc.errors import DatasetError
from clapmpc.schema import batch as K
from clapmpc.schema import demo as S
from clapmpc.tokens import MacroTokenCodec

_ROBOTS: dict[str, Any] = {}


def tcp_trajectory(f: h5py.File, demo: str, robot: Any | None = None) -> dict[str, np.ndarray]:
    """The TCP trajectory of a demonstration from its proprio joints (at ``schema.PROPRIO_HZ``).

    Args:
        f: an open demonstration file.
        demo: the demonstration's group name (``"demo_3"``).
        robot: a :class:`~clapmpc.robot.model.RobotModel`; default: the file's robot, by name.

    Returns:
        ``t`` (T,) [s], ``q`` (T, n) [rad], ``T_world_tcp`` (T, 4, 4), ``gripper`` (T,) [m].

    Raises:
        DatasetError: no such demonstration or no proprio trajectory in it.
    """
    from clapmpc.robot.model import RobotModel

    try:
        p = f[S.DATA][demo][S.PROPRIO]
        t, q, gripper = p["t"][()], p["q"][()], p["gripper"][()]
    except READ_ERRORS:
        raise DatasetError(f"{f.filename}: {demo} has no {S.PROPRIO} trajectory (t, q, gripper)") from None
    if robot is None:
        name = str(f[S.DATA].attrs["robot"])
        if name not in _ROBOTS:
            _ROBOTS[name] = RobotModel.from_name(name)
        robot = _ROBOTS[name]
    T = np.stack([np.array(robot.tcp_pose(qi), dtype=float) for qi in q]) if len(q) else np.zeros((0, 4, 4))
    return {"t": np.asarray(t, dtype=float), "q": np.asarray(q), "T_world_tcp": T, "gripper": np.asarray(gripper)}


def tcp_features(T_world_tcp: np.ndarray, gripper: np.ndarray | None = None, yaw: bool = False) -> np.ndarray:
    """(T, A) per-sample action features: TCP x, y, z [m], optionally the unwrapped yaw [rad], then the gripper [m]."""
    T = np.asarray(T_world_tcp, dtype=float)
    cols = [T[:, :3, 3]]
    if yaw:
        cols.append(np.unwrap(np.arctan2(T[:, 1, 0], T[:, 0, 0]))[:, None])
    if gripper is not None:
        cols.append(np.asarray(gripper, dtype=float).reshape(-1, 1))
    return np.concatenate(cols, axis=1)


def feature_names(yaw: bool = False, gripper: bool = True) -> tuple[str, ...]:
    """Names of the displacement dimensions of :func:`tcp_features`."""
    return ("dx", "dy", "dz") + (("dyaw",) if yaw else ()) + (("dgripper",) if gripper else ())


def macro_displacements(
    features: np.ndarray, chunk: int, horizon: int, starts: Sequence[int] | np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Displacements of the features over ``horizon`` consecutive chunks of ``chunk`` samples.

    Token h of start t is ``features[t + (h + 1)·chunk] − features[t + h·chunk]``.

    Args:
        features: (T, A) from :func:`tcp_features`.
        chunk: samples per token (at 50 Hz, 10 samples = 0.2 s).
        horizon: H, tokens per start.
        starts: sample indices to start from (default: every sample).

    Returns:
        values (M, H, A) (NaN past the end of the trajectory) and valid (M, H) bool.

    Raises:
        DatasetError: a chunk or horizon < 1, or a start outside the trajectory.
    """
    if chunk < 1 or horizon < 1:
        raise DatasetError(f"chunk and horizon must be ≥ 1; got {chunk}, {horizon}")
    x = np.asarray(features, dtype=float)
    n = len(x)
    s = np.arange(n) if starts is None else np.asarray(starts, dtype=int).reshape(-1)
    if len(s) and (s.min() < 0 or s.max() >= n):
        raise DatasetError(f"starts must lie in [0, {n}); got {s.min()}…{s.max()}")
    a = s[:, None] + chunk * np.arange(horizon)[None]  # (M, H) chunk starts
    b = a + chunk
    valid = b < n
    values = np.full((len(s), horizon, x.shape[1]), np.nan)
    values[valid] = x[b[valid]] - x[a[valid]]
    return values, valid


def keyframe_steps(proprio_q: np.ndarray, keyframe_q: np.ndarray) -> np.ndarray:
    """The proprio sample of each key frame: the first sample nearest its joints, in order.

    Key frames are not time-stamped; each is matched to the sample whose joints are nearest to the
    key frame's (searching forward from the previous key frame's sample, so repeated poses keep
    their order).
    """
    q = np.asarray(proprio_q, dtype=float)
    out = np.zeros(len(keyframe_q), dtype=int)
    start = 0
    for i, kq in enumerate(np.asarray(keyframe_q, dtype=float)):
        if start >= len(q):
            out[i] = len(q) - 1
            continue
        d = np.linalg.norm(q[start:] - kq, axis=1)
        out[i] = start + int(np.argmin(d))
        start = out[i]
    return out


def fit_token_codec(
    paths: Path | str | Sequence[Path | str],
    bins: int,
    chunk: int,
    horizon: int = 1,
    percentiles: tuple[float, float] = (1.0, 99.0),
    yaw: bool = False,
    gripper: bool = True,
    stride: int = 1,
    successes_only: bool = True,
    symmetric: bool = False,
) -> MacroTokenCodec:
    """A codec fitted on the displacements of every demonstration (every ``stride``-th start, every token).

    Raises:
        DatasetError: unreadable files, or no displacement at all (trajectories shorter than a chunk).
    """
    files = [paths] if isinstance(paths, str | Path) else list(paths)
    chunks: list[np.ndarray] = []
    for path in files:
        with open_demos(path) as f:
            for name in demo_names(f):
                if successes_only and not bool(f[S.DATA][name].attrs.get("success", False)):
                    continue
                tr = tcp_trajectory(f, name)
                feats = tcp_features(tr["T_world_tcp"], tr["gripper"] if gripper else None, yaw)
                if len(feats) <= chunk:
                    continue
                values, valid = macro_displacements(feats, chunk, horizon, np.arange(0, len(feats), stride))
                chunks.append(values[valid])
    if not chunks or not sum(len(c) for c in chunks):
        raise DatasetError(f"{', '.join(map(str, files))}: no trajectory longer than a chunk of {chunk} samples")
    return MacroTokenCodec.fit(
        np.concatenate(chunks), bins, percentiles, symmetric=symmetric, names=feature_names(yaw, gripper)
    )


def token_labels(values: np.ndarray, valid: np.ndarray, codec: MacroTokenCodec) -> np.ndarray:
    """Token ids (M, H, A) of displacements, ``schema.batch.IGNORE_INDEX`` where not valid."""
    out = np.full(values.shape, K.IGNORE_INDEX, dtype=np.int64)
    if valid.any():
        out[valid] = codec.encode(values[valid])
    return out


def keyframe_tokens(
    path: Path | str,
    codec: MacroTokenCodec,
    chunk: int,
    horizon: int,
    yaw: bool = False,
    gripper: bool = True,
    successes_only: bool = True,
) -> dict[tuple[str, str], np.ndarray]:
    """Token labels (H, A) starting at every key frame, keyed like ``KeyframeDataset.index`` (demo, key frame).

    Raises:
        DatasetError: the codec's dimensions do not match the features asked for.
    """
    dims = 3 + int(yaw) + int(gripper)
    if codec.dims != dims:
        raise DatasetError(f"the codec has {codec.dims} dimensions, the features (yaw={yaw}, gripper={gripper}) {dims}")
    out: dict[tuple[str, str], np.ndarray] = {}
    with open_demos(path) as f:
        for name in demo_names(f):
            demo = f[S.DATA][name]
            if successes_only and not bool(demo.attrs.get("success", False)):
                continue
            tr = tcp_trajectory(f, name)
            feats = tcp_features(tr["T_world_tcp"], tr["gripper"] if gripper else None, yaw)
            keys = sorted(demo[S.KEYFRAMES], key=int)
            kq = np.stack([demo[S.KEYFRAMES][k][S.OBS]["q"][()] for k in keys])
            steps = keyframe_steps(tr["q"], kq)
            values, valid = macro_displacements(feats, chunk, horizon, steps)
            labels = token_labels(values, valid, codec)
            for k, lab in zip(keys, labels, strict=True):
                out[(name, k)] = lab
    return out
