"""The refiners' input features: the local map, the gripper's self-filter, the wrist cloud, the intent vector."""

from __future__ import annotations

import numpy as np
import torch

from clapmpc.coarse.refiner_inputs import (
    HEIGHT_SCALE,
    INTENT_DIM,
    MAP_BELOW,
    MAP_EXTENT,
    MAP_SIZE,
    PRIMITIVES,
    WAYPOINTS,
    RefinerFeatures,
    intent_features,
    local_map,
    refiner_features,
    self_filter,
    wrist_cloud,
)
from clapmpc.geometry.backprojection import backproject
from clapmpc.geometry.se3 import TCP_DOWN, rz
from clapmpc.observation import Camera
from tests.coarse.dense_demos import RED, pose, render

CELL = MAP_EXTENT / MAP_SIZE


def _block(center: np.ndarray, half: float = 0.01, step: float = 0.002) -> np.ndarray:
    g = np.arange(-half, half + 1e-9, step)
    x, y = np.meshgrid(g, g, indexing="ij")
    return np.stack([x.ravel() + center[0], y.ravel() + center[1], np.full(x.size, center[2])], axis=1)


def test_an_object_offset_from_the_target_is_offset_in_the_map() -> None:
    target = np.array([0.5, -0.1, 0.02])
    offset = np.array([0.03, -0.02, 0.0])
    points = _block(target + offset + [0.0, 0.0, 0.02])
    colors = np.tile(np.array(RED, dtype=np.uint8), (len(points), 1))
    m = local_map(points, colors, target)
    assert m.shape == (5, MAP_SIZE, MAP_SIZE) and m.dtype == np.float32
    rows, cols = np.nonzero(m[1])
    center = MAP_SIZE / 2 - 0.5
    assert abs(rows.mean() - (center + offset[0] / CELL)) < 0.6  # rows run along world x
    assert abs(cols.mean() - (center + offset[1] / CELL)) < 0.6  # columns along world y
    assert np.allclose(m[0][m[1] > 0], 0.02 / HEIGHT_SCALE, atol=1e-6)
    assert np.allclose(m[0][m[1] == 0], -MAP_BELOW / HEIGHT_SCALE)
    assert np.allclose(m[2:, rows[0], cols[0]], np.array(RED) / 255.0)
    moved = local_map(points, colors, target + offset)  # centred on the object instead
    r2, c2 = np.nonzero(moved[1])
    assert abs(r2.mean() - center) < 0.6 and abs(c2.mean() - center) < 0.6


def test_the_top_point_of_a_cell_wins_and_out_of_range_points_are_dropped() -> None:
    target = np.zeros(3)
    points = np.array([[0.0, 0.0, 0.01], [0.0, 0.0, 0.05], [0.0, 0.0, 0.5], [1.0, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    colors = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [9, 9, 9], [9, 9, 9]], dtype=np.uint8)
    m = local_map(points, colors, target)
    assert m[1].sum() == 1
    r, c = np.argwhere(m[1])[0]
    assert np.isclose(m[0, r, c], 0.05 / HEIGHT_SCALE) and np.allclose(m[2:, r, c], [0.0, 1.0, 0.0])
    assert np.all(np.isfinite(local_map(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), target)))


def test_the_self_filter_removes_the_fingers_and_keeps_what_is_between_them() -> None:
    T = pose(np.array([0.5, 0.1, 0.2]), 0.7)
    width = 0.06

    def world(p: np.ndarray) -> np.ndarray:
        return p @ T[:3, :3].T + T[:3, 3]

    fingers = np.array([[0.0, s * (width / 2 + 0.01), z] for s in (-1, 1) for z in (-0.05, -0.02, 0.0, 0.008)])
    hand = np.array([[0.0, 0.0, -0.06], [0.03, 0.08, -0.1], [0.0, 0.0, -0.15]])
    between = np.array([[0.0, 0.0, 0.0], [0.005, 0.02, -0.01], [0.0, -0.02, 0.005]])
    away = np.array([[0.0, 0.0, 0.05], [0.1, 0.0, 0.0], [0.0, 0.2, -0.05]])  # below the tips, beside, far
    keep = self_filter(world(np.concatenate([fingers, hand, between, away])), T, width)
    assert not keep[: len(fingers) + len(hand)].any()
    assert keep[len(fingers) + len(hand) :].all()
    tips = fingers[fingers[:, 2] > -0.03]  # closed, the fingertips are elsewhere: these points stay
    assert self_filter(world(tips), T, 0.0).all()


def test_the_wrist_cloud_matches_the_back_projection_and_skips_bad_pixels() -> None:
    shot = render(np.array([0.5, 0.0, 0.3]), [(np.array([0.5, 0.0, 0.02]), RED)], 16, 20.0)
    cam = Camera(**shot)
    points, colors = wrist_cloud(cam)
    xyz, valid = backproject(shot["depth"], shot["K"], shot["T_world_cam"])
    assert np.allclose(points, xyz.numpy()[valid.numpy()], atol=1e-5) and len(colors) == len(points) == 256
    bad = shot["depth"].copy()
    bad[0, :5], bad[1, 0], bad[1, 1], bad[2, 2] = np.nan, np.inf, -1.0, 0.0
    p2, _ = wrist_cloud(Camera(shot["rgb"], bad, shot["segmentation"], shot["K"], shot["T_world_cam"]))
    assert len(p2) == 256 - 8 and np.all(np.isfinite(p2))
    singular = Camera(shot["rgb"], shot["depth"], shot["segmentation"], np.zeros((3, 3)), shot["T_world_cam"])
    assert len(wrist_cloud(singular)[0]) == 0 and len(wrist_cloud(None)[0]) == 0


def test_the_intent_vector() -> None:
    target = pose(np.array([0.5, 0.0, 0.02]), 0.3)
    tcp = pose(np.array([0.52, 0.0, 0.12]), 0.3 + np.pi)  # a half turn: the same grasp for a parallel gripper
    v = intent_features(tcp, target, 0.04, "grasp", "pre-grasp")
    assert v.shape == (INTENT_DIM,) and v.dtype == np.float32
    assert np.allclose(v[:3], [0.2, 0.0, 1.0], atol=1e-6) and np.allclose(v[3:5], [0.0, 1.0], atol=1e-6)
    assert v[7] == 0.5 and v[-1] == 1.0
    assert v[8 + PRIMITIVES.index("grasp")] == 1 and v[8 + len(PRIMITIVES) + WAYPOINTS.index("pre-grasp")] == 1
    assert v[8:-1].sum() == 2
    side = np.eye(4)  # a tool pointing sideways
    side[:3, :3] = rz(0.2) @ TCP_DOWN @ np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    w = intent_features(np.full((4, 4), np.nan), side, np.nan, "magic", "nowhere")
    assert np.all(np.isfinite(w)) and w[-1] == 0.0 and w[8:-1].sum() == 0


def test_features_fill_the_given_buffers_and_survive_any_input() -> None:
    buffers = RefinerFeatures(np.zeros((5, MAP_SIZE, MAP_SIZE), np.float32), np.zeros(INTENT_DIM, np.float32))
    target = pose(np.array([0.5, 0.0, 0.02]), 0.0)
    shot = render(np.array([0.5, 0.0, 0.15]), [(np.array([0.5, 0.0, 0.02]), RED)], 16, 20.0)
    shot["depth"][:4] = np.nan
    out = refiner_features(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), Camera(**shot), target, 0.08, target,
                           "grasp", "grasp", buffers)  # fmt: skip
    assert out is buffers and buffers.local_map[1].sum() > 0
    garbage = refiner_features(np.full((10, 3), np.nan), np.zeros((3, 3)), None, np.full((4, 4), np.inf), np.nan,
                               target, "grasp", "grasp")  # fmt: skip
    assert np.all(np.isfinite(garbage.local_map)) and np.all(np.isfinite(garbage.intent))
    assert torch.isfinite(torch.from_numpy(garbage.local_map)).all()
