"""Compiled (numba) kernels of the perceived world: its decomposition and its self-filter.

A bin or a cabinet is split into a dozen parts at every refresh, and each part's convexity test
and hull ask the same two questions of a few hundred voxels: which voxels end their axis-parallel
lines, and how many seen-free voxels lie inside a hull. NumPy answers both with sorts and full
matrix products; these loops answer them in one pass (the second stops as soon as the answer is
known). The self-filter tests each point against the robot's bodies in one loop, stopping at the
first body it lies in. Compiled once and cached on disk (``cache=True``), as the fine stage's
kernels are.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def line_ends(voxels: np.ndarray, axis: int) -> np.ndarray:
    """Which voxels (indices M×3, distinct) are the first or the last of their line along ``axis``."""
    a, b = (1, 2) if axis == 0 else ((0, 2) if axis == 1 else (0, 1))
    n = voxels.shape[0]
    lo_a, lo_b = voxels[:, a].min(), voxels[:, b].min()
    na, nb = voxels[:, a].max() - lo_a + 1, voxels[:, b].max() - lo_b + 1
    first = np.full((na, nb), np.iinfo(np.int64).max, dtype=np.int64)
    last = np.full((na, nb), np.iinfo(np.int64).min, dtype=np.int64)
    for i in range(n):
        la, lb, c = voxels[i, a] - lo_a, voxels[i, b] - lo_b, voxels[i, axis]
        first[la, lb] = min(first[la, lb], c)
        last[la, lb] = max(last[la, lb], c)
    keep = np.empty(n, dtype=np.bool_)
    for i in range(n):
        la, lb, c = voxels[i, a] - lo_a, voxels[i, b] - lo_b, voxels[i, axis]
        keep[i] = c == first[la, lb] or c == last[la, lb]
    return keep


@njit(cache=True)
def count_inside(points: np.ndarray, planes: np.ndarray, depth: float, limit: int) -> int:
    """How many points (N×3) lie at least ``depth`` inside every plane (rows [n, d]: n·p + d ≤ −depth), counted
    up to ``limit`` + 1 (more are not looked for)."""
    count = 0
    for i in range(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        inside = True
        for k in range(planes.shape[0]):
            if planes[k, 0] * x + planes[k, 1] * y + planes[k, 2] * z + planes[k, 3] > -depth:
                inside = False
                break
        if inside:
            count += 1
            if count > limit:
                break
    return count


@njit(cache=True)
def seen_through_pixels(
    centers: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    K: np.ndarray,
    depth: np.ndarray,
    min_z: float,
    beyond: float,
    free: np.ndarray,
) -> None:
    """Mark in ``free`` the points (N×3, world) whose pixel in a camera (pose ``R``, ``t``; intrinsics ``K``)
    has a return more than ``beyond`` past them; points less than ``min_z`` in front of it are skipped."""
    h, w = depth.shape
    for i in range(centers.shape[0]):
        dx, dy, dz = centers[i, 0] - t[0], centers[i, 1] - t[1], centers[i, 2] - t[2]
        x = dx * R[0, 0] + dy * R[1, 0] + dz * R[2, 0]  # camera frame: (c − t) R
        y = dx * R[0, 1] + dy * R[1, 1] + dz * R[2, 1]
        z = dx * R[0, 2] + dy * R[1, 2] + dz * R[2, 2]
        if not z > min_z:
            continue
        u = np.floor((x * K[0, 0] + y * K[0, 1] + z * K[0, 2]) / z)
        v = np.floor((x * K[1, 0] + y * K[1, 1] + z * K[1, 2]) / z)
        if 0 <= u < w and 0 <= v < h:
            d = depth[int(v), int(u)]
            if d > 0 and d > z + beyond:
                free[i] = True


@njit(cache=True)
def drop_inside(
    points: np.ndarray,
    rotations: np.ndarray,
    translations: np.ndarray,
    spheres: np.ndarray,
    planes: np.ndarray,
    offsets: np.ndarray,
    keep: np.ndarray,
) -> None:
    """Clear ``keep`` for the points (N×3, world) inside any body: body k is posed at (``rotations[k]``,
    ``translations[k]``), bounded by the sphere ``spheres[k]`` (world centre, radius), and is the polytope
    ``planes[offsets[k]:offsets[k + 1]]`` (rows [n, d]: n·x + d ≤ 0 inside, in its own frame)."""
    for i in range(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        for k in range(spheres.shape[0]):
            dx, dy, dz = x - spheres[k, 0], y - spheres[k, 1], z - spheres[k, 2]
            if dx * dx + dy * dy + dz * dz > spheres[k, 3] * spheres[k, 3]:
                continue
            px, py, pz = x - translations[k, 0], y - translations[k, 1], z - translations[k, 2]
            R = rotations[k]
            lx = px * R[0, 0] + py * R[1, 0] + pz * R[2, 0]
            ly = px * R[0, 1] + py * R[1, 1] + pz * R[2, 1]
            lz = px * R[0, 2] + py * R[1, 2] + pz * R[2, 2]
            inside = True
            for f in range(offsets[k], offsets[k + 1]):
                if planes[f, 0] * lx + planes[f, 1] * ly + planes[f, 2] * lz + planes[f, 3] > 0.0:
                    inside = False
                    break
            if inside:
                keep[i] = False
                break
