"""The decomposition's geometric helpers against brute-force answers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from clapmpc.observation import Camera
from clapmpc.world.kernels import count_inside, line_ends
from clapmpc.world.pieces import FreeSpace, PieceConfig, VoxelGrid, decompose, extremes, hull_vertices


def _random_voxels(rng: np.random.Generator, n: int, size: int) -> np.ndarray:
    return np.unique(rng.integers(0, size, size=(n, 3)), axis=0).astype(np.int64) + rng.integers(-5, 5, size=3)


@pytest.mark.parametrize("seed", range(5))
def test_line_ends_are_the_first_and_last_voxel_of_each_line(seed: int) -> None:
    v = _random_voxels(np.random.default_rng(seed), 300, 9)
    for axis in range(3):
        others = [k for k in range(3) if k != axis]
        expected = np.zeros(len(v), dtype=bool)
        for i, voxel in enumerate(v):
            line = v[np.all(v[:, others] == voxel[others], axis=1), axis]
            expected[i] = voxel[axis] in (line.min(), line.max())
        assert np.array_equal(line_ends(v, axis), expected)


@pytest.mark.parametrize("seed", range(5))
def test_extremes_keep_every_hull_vertex_and_drop_inner_voxels(seed: int) -> None:
    v = _random_voxels(np.random.default_rng(seed), 400, 10)
    ext = extremes(v)
    hull = {tuple(p) for p in v[ConvexHull(v).vertices]}
    assert hull <= {tuple(p) for p in ext}
    assert len(ext) < len(v)
    assert len({tuple(p) for p in ext}) == len(ext)  # no voxel twice


def test_the_hull_of_a_solid_box_of_voxels_is_its_grown_box() -> None:
    grid = VoxelGrid(np.zeros(3), np.ones(3), 0.01)
    box = np.argwhere(np.ones((4, 3, 2), dtype=bool)) + 10
    vertices = hull_vertices(box, grid, grow=0.005)
    lo, hi = grid.centers(box).min(0) - 0.01, grid.centers(box).max(0) + 0.01
    assert len(vertices) == 8
    assert np.allclose(np.sort(vertices, axis=0)[[0, -1]], [lo, hi])


@pytest.mark.parametrize("limit", [0, 3, 10_000])
def test_count_inside_counts_points_deep_inside_every_plane_up_to_its_limit(limit: int) -> None:
    rng = np.random.default_rng(7)
    points = rng.uniform(-1.0, 1.0, size=(500, 3))
    planes = ConvexHull(rng.normal(size=(40, 3))).equations
    depth = 0.05
    exact = int(np.count_nonzero(np.all(points @ planes[:, :3].T + planes[:, 3] <= -depth, axis=1)))
    assert exact > 3
    assert count_inside(points, np.ascontiguousarray(planes), depth, limit) == min(exact, limit + 1)


def test_seen_free_marks_the_points_a_camera_sees_past() -> None:
    from clapmpc.world.pieces import pixels_of, seen_free

    rng = np.random.default_rng(11)
    K = np.array([[60.0, 0.0, 32.0], [0.0, 60.0, 24.0], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, 3] = (0.0, 0.0, -1.0)  # looking along +z from 1 m below the points
    depth = rng.uniform(0.5, 1.5, size=(48, 64)).astype(np.float32)
    depth[:, :8] = 0.0  # no return there: never seen through
    camera = Camera(np.zeros((48, 64, 3), np.uint8), depth, np.full((48, 64), -1, np.int32), K, T)
    points = rng.uniform((-0.6, -0.5, -1.2), (0.6, 0.5, 0.4), size=(2000, 3))  # some behind it, some outside the image
    front, u, v, z = pixels_of(points, camera, 1e-3)
    ok = (u >= 0) & (u < 64) & (v >= 0) & (v < 48)
    expected = np.zeros(len(points), dtype=bool)
    d = depth[v[ok], u[ok]]
    expected[front[ok]] = (d > 0) & (d > z[front[ok]] + 0.01)
    assert 100 < expected.sum() < len(points) - 100
    assert np.array_equal(seen_free(points, {"c": camera}, 0.01), expected)


def _looking_down(centre: np.ndarray) -> dict[str, Camera]:
    """A camera 1 m above ``centre`` that sees through everything below it (every return 2 m away)."""
    K = np.array([[60.0, 0.0, 32.0], [0.0, 60.0, 32.0], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # optical axis down
    T[:3, 3] = centre + np.array([0.0, 0.0, 1.0])
    depth = np.full((64, 64), 2.0, np.float32)
    return {"top": Camera(np.zeros((64, 64, 3), np.uint8), depth, np.full((64, 64), -1, np.int32), K, T)}


@pytest.mark.parametrize("thickness", [1, 2, 3])
def test_a_thin_ring_is_split_around_the_free_space_it_encloses(thickness: int) -> None:
    """A bin's rim one or two voxels thick is a ring, not a lid: no part's hull covers the hollow it surrounds."""
    grid = VoxelGrid(np.zeros(3), np.full(3, 0.3), 0.01)
    ring = np.zeros(grid.shape, dtype=bool)
    ring[10:20, 10:20, 5 : 5 + thickness] = True
    ring[12:18, 12:18, 5 : 5 + thickness] = False  # the hollow, seen through from above
    space = FreeSpace(grid, ring, _looking_down(grid.centers(np.array([15, 15, 5]))))
    parts = decompose(np.argwhere(ring), space, PieceConfig())
    hollow = grid.centers(np.argwhere(np.ones((4, 4, thickness), dtype=bool)) + np.array([13, 13, 5]))
    assert len(parts) > 1
    for part in parts:
        planes = ConvexHull(hull_vertices(part.voxels, grid, grow=0.0)).equations
        assert count_inside(hollow, np.ascontiguousarray(planes), 1e-4, 0) == 0
    solid = np.zeros(grid.shape, dtype=bool)
    solid[10:20, 10:20, 5 : 5 + thickness] = True
    assert len(decompose(np.argwhere(solid), FreeSpace(grid, solid, space.cameras), PieceConfig())) == 1
