"""The rows of one demonstration's refined key frames (how they are used: :mod:`clapmpc.coarse.refiner_data`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import h5py
import numpy as np
import torch

from clapmpc.coarse.refiner_inputs import (
    PRIMITIVES,
    REFINED_LABELS,
    features,
    intent_features,
    local_cloud,
    wrap,
    yaw_of,
)
from clapmpc.data.dense import DenseTrack, WristFrames
from clapmpc.errors import ClapmpcError, DatasetError
from clapmpc.geometry.pointcloud import fuse_cameras
from clapmpc.geometry.se3 import yaw_correction
from clapmpc.schema import demo as S

GT, COARSE, AUG = 0, 1, 2
"""Kinds of input target of a row: the demonstrated key pose, the coarse stage's, a bootstrapped one."""
CROP = 0.15  # [m] half the side of the cube around the key pose that the fixed cloud is cropped to
PRESSING = ("press", "push", "pull")
"""Primitives whose key pose is in contact with something that resists."""
WRIST_GAP = 10  # [samples] a wrist frame farther from a sample than this is not used for it


@dataclass
class KeyframePlan:
    """One refined key frame of a demonstration: where its key pose is and which samples lead there.

    Attributes:
        demo, keyframe: the demonstration's group name and the key frame's index.
        primitive, step_text: of the key frame's intent.
        key_index: the dense sample of the demonstrated key pose.
        key_pose: (4, 4) the TCP pose there.
        commanded: the intent's gripper width [m] (NaN: keep).
        reached: the gripper width at the key pose [m].
        approach: the dense samples of the approach segments up to the key pose.
        coarse: (4, 4) the coarse stage's key pose for this key frame, if known.
        file: the demonstration file; val: a validation demonstration's.
        targets: the input targets (kind, (4, 4) pose).
    """

    demo: str
    keyframe: int
    primitive: str
    step_text: str
    key_index: int
    key_pose: np.ndarray
    commanded: float
    reached: float
    approach: np.ndarray
    coarse: np.ndarray | None = None
    file: str = ""
    val: bool = False
    targets: list[tuple[int, np.ndarray]] = field(default_factory=list)


def pose_error(key: np.ndarray, other: np.ndarray) -> np.ndarray:
    """(4,) ``other`` − ``key``: position [m] and yaw modulo π [rad] (0 for a tool not pointing along z)."""
    d = float(wrap(yaw_of(other) - yaw_of(key), np.pi)) if abs(key[2, 2]) >= 0.7 else 0.0
    return np.array([*(other[:3, 3] - key[:3, 3]), d])


def _coarse_pose(entry: Any) -> np.ndarray | None:
    pose = np.asarray(entry.get("key_pose", []) if isinstance(entry, dict) else [], dtype=float)
    return pose if pose.shape == (4, 4) and np.all(np.isfinite(pose)) else None


def plan_keyframes(f: h5py.File, demo: str, track: DenseTrack, coarse: dict[str, Any]) -> list[KeyframePlan]:
    """The refined key frames of one demonstration that its dense track reached.

    Args:
        f: the open demonstration file.
        demo: the demonstration's group name.
        track: its dense track.
        coarse: key frame index (str) → the coarse-targets entry (``key_pose``) of this demonstration.

    Raises:
        DatasetError: a key frame's intent does not follow the schema.
    """
    out = []
    group = f[S.DATA][demo][S.KEYFRAMES]
    for name in sorted(group, key=int):
        try:
            intent = group[name][S.INTENT]
            primitive, text = str(intent.attrs["primitive"]), str(intent.attrs["step_text"])
            commanded = float(intent["gripper_width"][()])
            target = np.asarray(intent["T_world_tcp"][()], dtype=float)[:3, 3]
        except (KeyError, ValueError, TypeError) as exc:
            raise DatasetError(f"{f.filename}: {demo}/keyframes/{name} has no readable intent ({exc})") from None
        if primitive not in REFINED_LABELS:
            continue
        k, labels = int(name), REFINED_LABELS[primitive]
        key = track.samples(k, labels[-1:])
        if not len(key):
            continue
        breaks = np.flatnonzero(np.diff(key) > 1)
        key_index = int(key[breaks[0]] if len(breaks) else key[-1])  # the end of the key label's first segment
        approach = track.samples(k, labels)
        out.append(
            KeyframePlan(
                demo=demo,
                keyframe=k,
                primitive=primitive,
                step_text=text,
                key_index=key_index,
                key_pose=_key_pose(track.T_world_tcp[key_index], target, primitive),
                commanded=commanded,
                reached=float(track.gripper[key_index]),
                approach=approach[approach <= key_index],
                coarse=_coarse_pose(coarse.get(name)),
            )
        )
    return out


def _key_pose(T_tcp: np.ndarray, target: np.ndarray, primitive: str) -> np.ndarray:
    """The demonstrated key pose: the TCP's there, at the commanded depth where contact stopped it short.

    A press, push or pull meets something that resists (a button's spring, a drawer, a handle), so
    the TCP comes to rest short of the commanded target along the approach: the command's height is
    what the demonstration asked for, and what a refiner must reproduce.
    """
    out = np.array(T_tcp, dtype=float)
    if primitive in PRESSING:
        out[2, 3] = target[2]
    return out


def fixed_cloud(f: h5py.File, demo: str, keyframe: int, center: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The key frame's fixed cameras fused: world points (N, 3) and uint8 colours within :data:`CROP` of ``center``."""
    try:
        group = f[S.DATA][demo][S.KEYFRAMES][str(keyframe)][S.OBS][S.CAMERAS]
        cams = {n: {k: group[n][k][()] for k in S.CAMERA_KEYS} for n in group}
    except (KeyError, OSError, ValueError) as exc:
        raise DatasetError(f"{f.filename}: {demo}/keyframes/{keyframe} cameras cannot be read ({exc})") from None
    if not cams:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.uint8)
    try:
        xyz, rgb, _ = fuse_cameras(cams).numpy()
    except ClapmpcError as exc:
        raise DatasetError(f"{f.filename}: {demo}/keyframes/{keyframe} cameras cannot be fused ({exc})") from None
    inside = np.all(np.abs(xyz - center) <= CROP, axis=1)
    return xyz[inside].astype(float), (rgb[inside] * 255.0 + 0.5).astype(np.uint8)


def chunk(track: DenseTrack, i: int, end: int, horizon: int, step: int) -> np.ndarray:
    """(H, 5) the TCP states ``step``, 2·``step`` … samples after ``i`` (held at ``end``) relative to sample ``i``."""
    j = np.minimum(i + step * np.arange(1, horizon + 1), max(end, i))
    T = track.T_world_tcp
    out = np.empty((horizon, 5))
    out[:, :3] = T[j, :3, 3] - T[i, :3, 3]
    out[:, 3] = wrap(np.arctan2(T[j, 1, 0], T[j, 0, 0]) - yaw_of(T[i]))
    out[:, 4] = track.gripper[j]
    return out


class DemoSamples:
    """Rows accumulated over demonstrations (:meth:`add`), stacked into tensors (:meth:`tensors`)."""

    def __init__(self, horizon: int, spacing: float, stride: int):
        self.horizon, self.stride = horizon, stride
        self.step = max(1, round(spacing * S.PROPRIO_HZ))
        keys = ("local_map", "intent", "intent_shifted", "residual", "chunk", "kind", "entry", "demo", "primitive",
                "text", "val")  # fmt: skip
        self.rows: dict[str, list[Any]] = {k: [] for k in keys}
        self.texts: list[str] = []
        self.entries = 0

    def add(self, f: h5py.File, track: DenseTrack, wrist: WristFrames, plan: KeyframePlan, demo: int) -> None:
        """The rows of one key frame: every ``stride``-th approach sample, once per input target."""
        points, colors = fixed_cloud(f, plan.demo, plan.keyframe, plan.key_pose[:3, 3])
        if plan.step_text not in self.texts:
            self.texts.append(plan.step_text)
        text = self.texts.index(plan.step_text)
        # a width to close on whatever is there (a grasp's 0) is no width to learn: not supervised
        commanded = np.isfinite(plan.commanded)
        closes_on = plan.primitive in ("grasp", "pull") and commanded and plan.commanded < plan.reached
        dw = plan.reached - plan.commanded if commanded and not closes_on else np.nan
        for i in plan.approach[:: self.stride].tolist():
            j = wrist.nearest(i)
            camera = wrist.camera(j) if j is not None and abs(int(wrist.sample[j]) - i) <= WRIST_GAP else None
            target_chunk = chunk(track, i, plan.key_index, self.horizon, self.step)
            T, width = track.T_world_tcp[i], float(track.gripper[i])
            cloud = local_cloud(points, colors, camera, T, width)  # refiner_features, its cloud shared by the targets
            for kind, target in plan.targets:
                feat = features(*cloud, T, width, target, plan.primitive, track.label(i))
                shifted = yaw_correction(plan.key_pose, target) @ T  # as if the TCP had followed the target
                r = self.rows
                r["local_map"].append(feat.local_map.astype(np.float16))
                r["intent"].append(feat.intent)
                r["intent_shifted"].append(intent_features(shifted, target, width, plan.primitive, track.label(i)))
                r["residual"].append(np.array([*pose_error(target, plan.key_pose), dw], dtype=np.float32))
                r["chunk"].append(target_chunk.astype(np.float32))
                r["kind"].append(kind)
                r["entry"].append(self.entries)
                r["demo"].append(demo)
                r["primitive"].append(PRIMITIVES.index(plan.primitive))
                r["text"].append(text)
                r["val"].append(plan.val)
            self.entries += 1

    def tensors(self) -> dict[str, torch.Tensor]:
        if not self.rows["kind"]:
            raise DatasetError("no approach samples in the refined key frames (is the dense track empty?)")
        out = {k: torch.from_numpy(np.stack(self.rows[k])) for k in ("local_map", "intent", "intent_shifted",
                                                                     "residual", "chunk")}  # fmt: skip
        for k, dtype in (("kind", torch.int8), ("entry", torch.int64), ("demo", torch.int64),
                         ("primitive", torch.int64), ("text", torch.int64), ("val", torch.bool)):  # fmt: skip
            out[k] = torch.tensor(self.rows[k], dtype=dtype)
        return out
