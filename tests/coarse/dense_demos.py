"""Tiny synthetic demonstration files of format 3 (dense tracks, wrist frames) for the refiner tests.

Each demonstration grasps a red block lying on the table near (0.5, 0) and places it on a blue
block near (0.45, 0.15). Depth images are rendered analytically from cameras looking straight
down (the table at z = 0 and the blocks' tops), so a block offset from the intent's target shows
up offset in the clouds. The TCP moves in straight lines between the waypoints at 50 Hz; the
wrist camera (0.1 m above the TCP, looking down) is recorded at 10 Hz on the approach segments,
with a few NaN depth pixels.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from clapmpc.geometry.se3 import TCP_DOWN, rz
from clapmpc.schema import demo as S

HZ = S.PROPRIO_HZ
BLOCK = 0.04  # [m] side of the blocks
LABELS = ["pre-grasp", "grasp", "lift", "above", "place", "retreat"]
RED, BLUE = (220, 30, 30), (30, 40, 220)
R_CAM = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # OpenCV camera looking down (z = −z world)


def pose(xyz: np.ndarray, yaw: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rz(yaw) @ TCP_DOWN
    T[:3, 3] = xyz
    return T


def render(eye: np.ndarray, blocks: list[tuple[np.ndarray, tuple[int, int, int]]], size: int, f: float) -> dict:
    """A downward camera at ``eye``: rgb, depth (to the table or a block's top), K, T_world_cam."""
    K = np.array([[f, 0.0, (size - 1) / 2], [0.0, f, (size - 1) / 2], [0.0, 0.0, 1.0]])
    v, u = np.mgrid[0:size, 0:size].astype(float)
    ray = np.stack([(u - K[0, 2]) / f, (v - K[1, 2]) / f, np.ones_like(u)], -1) @ R_CAM.T
    depth = np.full((size, size), eye[2], dtype=np.float32)  # the table
    rgb = np.full((size, size, 3), 150, dtype=np.uint8)
    for center, color in sorted(blocks, key=lambda b: b[0][2]):  # the higher block drawn last
        top = center[2] + BLOCK / 2
        d = eye[2] - top
        xy = eye[:2] + d * ray[..., :2]
        inside = np.all(np.abs(xy - center[:2]) <= BLOCK / 2, axis=-1)
        depth[inside], rgb[inside] = d, color
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_CAM, eye
    return {"rgb": rgb, "depth": depth, "segmentation": np.full((size, size), -1, np.int32), "K": K, "T_world_cam": T}


def _segments(item: np.ndarray, base: np.ndarray, yaw: float) -> list[tuple[str, int, np.ndarray, float, float]]:
    """(label, key frame, end position, seconds, gripper width at the end) of each straight leg."""
    grasp, place = item.copy(), base + np.array([0.0, 0.0, BLOCK])
    up = np.array([0.0, 0.0, 0.1])
    return [
        ("pre-grasp", 0, grasp + up, 0.8, 0.08),
        ("grasp", 0, grasp, 0.5, 0.08),
        ("grasp", 0, grasp, 0.3, BLOCK),  # the fingers close on the block
        ("lift", 0, grasp + up, 0.4, BLOCK),
        ("above", 1, place + up, 0.8, BLOCK),
        ("place", 1, place, 0.5, BLOCK),
        ("place", 1, place, 0.3, 0.08),
        ("retreat", 1, place + up, 0.4, 0.08),
    ]


def track(item: np.ndarray, base: np.ndarray, yaw: float) -> dict[str, np.ndarray]:
    """The dense track (t, q, dq, gripper, T_world_tcp, keyframe, waypoint) of one demonstration."""
    p, w = np.array([0.4, 0.0, 0.35]), 0.08
    rows: list[tuple[np.ndarray, float, int, int]] = [(p, w, -1, -1)]
    for label, k, end, seconds, width in _segments(item, base, yaw):
        n = round(seconds * HZ)
        for s in range(1, n + 1):
            a = s / n
            rows.append((p + a * (end - p), w + a * (width - w), k, LABELS.index(label)))
        p, w = end, width
    n = len(rows)
    T = np.stack([pose(r[0], yaw) for r in rows])
    return {
        "t": np.arange(n) / HZ,
        "q": np.zeros((n, 7)),
        "dq": np.zeros((n, 7)),
        "gripper": np.array([r[1] for r in rows]),
        "T_world_tcp": T,
        "keyframe": np.array([r[2] for r in rows], dtype=np.int32),
        "waypoint": np.array([r[3] for r in rows], dtype=np.int16),
    }


def _keyframe(group: h5py.Group, scene: dict, intent: dict, attrs: dict) -> None:
    obs = group.create_group(S.OBS)
    obs["q"], obs["dq"], obs["gripper"] = np.zeros(7), np.zeros(7), 0.08
    cam = obs.create_group(S.CAMERAS).create_group("top")
    for key, value in scene.items():
        cam[key] = value
    it = group.create_group(S.INTENT)
    for key, value in attrs.items():
        it.attrs[key] = value
    for key, value in intent.items():
        it[key] = value


def _intent(T: np.ndarray, width: float) -> dict:
    return {"T_world_tcp": T, "gripper_width": width, "approach": np.array([0.0, 0.0, -1.0]),
            "direction": np.zeros(3), "distance": 0.0, "roi": np.full((2, 3), np.nan)}  # fmt: skip


def write_demo(data: h5py.Group, index: int, rng: np.random.Generator, wrist: bool, success: bool) -> None:
    item = np.array([0.5, 0.0, BLOCK / 2]) + np.array([*rng.uniform(-0.02, 0.02, 2), 0.0])
    base = np.array([0.45, 0.15, BLOCK / 2]) + np.array([*rng.uniform(-0.02, 0.02, 2), 0.0])
    yaw = float(rng.uniform(-0.5, 0.5))
    g = data.create_group(f"{S.DEMO_PREFIX}{index}")
    attrs = {"task": "put_on", "variation": index % 3, "level": "L1", "seed": 0, "success": success,
             "instruction": "put the red block on the blue block", "segments": json.dumps({})}  # fmt: skip
    for key, value in attrs.items():
        g.attrs[key] = value
    kfs = g.create_group(S.KEYFRAMES)
    eye = np.array([0.48, 0.07, 1.0])
    scene0 = render(eye, [(item, RED), (base, BLUE)], 64, 200.0)
    scene1 = render(eye, [(base, BLUE)], 64, 200.0)
    grasp = {"primitive": "grasp", "step_text": "grasp the red block", "memory": "[]", "referred": "obj/item"}
    _keyframe(kfs.create_group("0"), scene0, _intent(pose(item, yaw), 0.035), grasp)
    place = {"primitive": "place", "step_text": "place it on the blue block",
             "memory": json.dumps(["grasp the red block"]), "referred": "obj/base"}  # fmt: skip
    _keyframe(kfs.create_group("1"), scene1, _intent(pose(base + np.array([0.0, 0.0, BLOCK]), yaw), np.nan), place)
    tr = track(item, base, yaw)
    p = g.create_group(S.PROPRIO)
    for key, value in tr.items():
        p[key] = value
    p.attrs[S.WAYPOINTS_ATTR] = json.dumps(LABELS)
    if wrist:
        _wrist(g, tr, item, base)


def _wrist(g: h5py.Group, tr: dict[str, np.ndarray], item: np.ndarray, base: np.ndarray) -> None:
    approach = {LABELS.index(x) for x in ("pre-grasp", "grasp", "above", "place")}
    frames = [i for i in range(0, len(tr["t"]), HZ // S.WRIST_HZ) if int(tr["waypoint"][i]) in approach]
    shots = []
    for i in frames:
        eye = tr["T_world_tcp"][i, :3, 3] + [0.0, 0.0, 0.1]
        blocks = [(base, BLUE)] + ([(item, RED)] if tr["keyframe"][i] == 0 else [])
        shot = render(eye, blocks, 32, 30.0)
        shot["depth"][0, :4] = np.nan  # a few pixels without a valid return
        shots.append(shot)
    w = g.create_group(S.WRIST)
    w["t"], w["sample"] = tr["t"][frames], np.asarray(frames, dtype=np.int32)
    w["rgb"], w["depth"] = np.stack([s["rgb"] for s in shots]), np.stack([s["depth"] for s in shots])
    w["K"], w["T_world_cam"] = shots[0]["K"], np.stack([s["T_world_cam"] for s in shots])


def write_dense_demos(path: Path, demos: int = 4, seed: int = 0, wrist: bool = True) -> Path:
    """A demonstration file of ``demos`` successful demonstrations and one failed one."""
    rng = np.random.default_rng(seed)
    with h5py.File(path, "w") as f:
        data = f.create_group(S.DATA)
        data.attrs["robot"], data.attrs["format_version"] = "panda", S.FORMAT_VERSION
        for i in range(demos + 1):
            write_demo(data, i, rng, wrist, success=i < demos)
    return path
