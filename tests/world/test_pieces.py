"""The decomposition's geometric helpers against brute-force answers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from clapmpc.world.kernels import count_inside, line_ends
from clapmpc.world.pieces import VoxelGrid, extremes, hull_vertices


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
