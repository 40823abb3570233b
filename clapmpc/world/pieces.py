"""Occupied voxels → convex pieces that never cover space the cameras saw empty.

    points ──voxelize──► occupancy grid ──connected components──► split until convex enough ──► hulls

A connected component of occupied voxels is one piece if the convex hull of its voxels covers
no voxel that a camera saw through (its depth there lies beyond the voxel): a block's hull is
itself, while a bin's hull would fill its inside, where the cameras see the floor. Such a piece
is split where its occupancy changes most along an axis (a wall ends, the floor begins), and
each part is tried again. Space no camera saw (behind objects) does not split a piece. A part
one or two voxels thin along an axis has the free voxels of its layers on its centres' hull, not
inside: its hull is widened by a voxel across that axis, and the free voxels well inside its
outline are counted (:data:`THIN_DEPTH`, :data:`THIN_FREE`), so a bin's rim cut from its walls
is a ring of parts, not a lid.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import ConvexHull, QhullError

from clapmpc.geometry.se3 import UNIT_CUBE
from clapmpc.observation import Camera
from clapmpc.world.kernels import count_inside, line_ends, seen_through_pixels

_NEIGHBOURS = np.ones((3, 3, 3), dtype=bool)
# a part one or two voxels thin covers too much seen-free space when more than THIN_FREE such voxels lie THIN_DEPTH
# voxels deep inside its outline: a hole it surrounds (a bin's opening inside its rim), not a panel's ragged edge
# or a few pixels seen between its voxels
THIN_DEPTH, THIN_FREE = 0.75, 10
SPARSE_PROBE = 4096  # voxels in a piece's box above which its free space is probed at every other voxel


@dataclass(frozen=True)
class VoxelGrid:
    """An axis-aligned grid of cubic voxels over the box ``lo``–``hi`` (world frame) [m]."""

    lo: np.ndarray
    hi: np.ndarray
    resolution: float

    @property
    def shape(self) -> tuple[int, int, int]:
        n = np.ceil((self.hi - self.lo) / self.resolution).astype(int)
        return int(n[0]), int(n[1]), int(n[2])

    def index(self, points: np.ndarray) -> np.ndarray:
        """Voxel indices (N×3 int) of points inside the grid (the caller crops first)."""
        return np.floor((points - self.lo) / self.resolution).astype(np.int64)

    def centers(self, idx: np.ndarray) -> np.ndarray:
        return self.lo + (np.asarray(idx, dtype=float) + 0.5) * self.resolution

    def voxels(self, points: np.ndarray) -> np.ndarray:
        """The distinct voxels (indices M×3) holding at least one of the points (those outside are ignored)."""
        idx = self.index(points)
        idx = idx[np.all((idx >= 0) & (idx < np.array(self.shape)), axis=1)]
        if not len(idx):
            return idx.reshape(0, 3)
        flat = np.unique(np.ravel_multi_index(tuple(idx.T), self.shape))  # one integer per voxel: a fast sort
        return np.stack(np.unravel_index(flat, self.shape), axis=1).astype(np.int64)

    def occupancy(self, voxels: np.ndarray) -> np.ndarray:
        """Boolean grid with ``voxels`` (indices M×3) set."""
        grid = np.zeros(self.shape, dtype=bool)
        grid[tuple(np.asarray(voxels).T)] = True
        return grid


Pixels = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # (rows in front, pixel columns, pixel rows, depths)


def pixels_of(points: np.ndarray, camera: Camera, min_z: float) -> Pixels:
    """Where world points fall in ``camera``: (the rows of those more than ``min_z`` in front of it, their
    pixel columns and rows (not bounded by the image), and every point's depth along the optical axis)."""
    T = np.asarray(camera.T_world_cam, dtype=float)
    p = (np.asarray(points, dtype=float) - T[:3, 3]) @ T[:3, :3]  # camera frame (OpenCV: z forward)
    z = p[:, 2]
    front = z > min_z
    uv = (p[front] @ np.asarray(camera.K, dtype=float).T)[:, :2] / z[front, None]
    return np.flatnonzero(front), np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int), z


def seen_free(centers: np.ndarray, cameras: Mapping[str, Camera], beyond: float) -> np.ndarray:
    """Which points some camera saw through: its depth at their pixel lies more than ``beyond`` past them."""
    free = np.zeros(len(centers), dtype=bool)
    points = np.ascontiguousarray(centers, dtype=np.float64)
    for cam in cameras.values():
        T = np.asarray(cam.T_world_cam, dtype=np.float64)
        K = np.ascontiguousarray(cam.K, dtype=np.float64)
        depth = np.ascontiguousarray(cam.depth)
        seen_through_pixels(points, np.ascontiguousarray(T[:3, :3]), T[:3, 3].copy(), K, depth, 1e-3, beyond, free)
    return free


@dataclass(frozen=True)
class PieceConfig:
    """How far the decomposition goes.

    Attributes:
        min_voxels: components with fewer voxels are noise and dropped.
        free_voxels: a piece's hull may cover this many seen-free voxels and still be accepted.
        max_pieces: stop splitting once this many pieces exist (the rest keep their hulls).
        max_depth: splits of one component at most.
    """

    min_voxels: int = 2
    free_voxels: int = 2
    max_pieces: int = 64
    max_depth: int = 8


def components(voxels: np.ndarray, min_voxels: int) -> list[np.ndarray]:
    """The 26-connected components of a set of voxels (indices M×3), as index arrays, large ones first."""
    if not len(voxels):
        return []
    lo = voxels.min(0)
    local = voxels - lo
    grid = np.zeros(tuple(local.max(0) + 1), dtype=bool)  # the voxels' bounding box only
    grid[tuple(local.T)] = True
    labels, n = ndimage.label(grid, structure=_NEIGHBOURS)
    if n == 0:
        return []
    lab = labels[tuple(local.T)]
    order = np.argsort(lab, kind="stable")
    idx, lab = voxels[order], lab[order]
    cuts = np.flatnonzero(np.diff(lab)) + 1
    parts = [p for p in np.split(idx, cuts) if len(p) >= min_voxels]
    return sorted(parts, key=len, reverse=True)


class FreeSpace:
    """What the cameras saw through, voxel by voxel, worked out once per voxel and kept.

    Args:
        grid: the voxel grid.
        occupied: its occupancy (boolean grid).
        cameras: the views the cloud came from.
    """

    def __init__(self, grid: VoxelGrid, occupied: np.ndarray, cameras: Mapping[str, Camera]):
        self.grid = grid
        self.occupied = occupied
        self.cameras = dict(cameras)
        self._state = np.full(grid.shape, -1, dtype=np.int8)  # −1 not asked yet, 0 unknown or occupied, 1 seen free

    def free(self, idx: np.ndarray) -> np.ndarray:
        """Which voxels (indices M×3) some camera saw through."""
        key = tuple(idx.T)
        state = self._state[key]
        ask = state < 0
        if ask.any():
            state[ask] = seen_free(self.grid.centers(idx[ask]), self.cameras, self.grid.resolution)
            self._state[tuple(idx[ask].T)] = state[ask]
        return state == 1


@dataclass(frozen=True)
class Part:
    """A convex part: its voxels (M×3 indices) and, when the convexity test computed it, the centres of
    the voxels at its hull's vertices (what :func:`hull_vertices` starts from)."""

    voxels: np.ndarray
    hull_centers: np.ndarray | None = None


def decompose(voxels: np.ndarray, space: FreeSpace, config: PieceConfig) -> list[Part]:
    """Split a component (voxel indices M×3) into parts whose hulls cover no seen-free space."""
    out: list[Part] = []
    todo = [(voxels, 0)]
    while todo:
        part, depth = todo.pop()
        if depth >= config.max_depth or len(out) + len(todo) + 1 >= config.max_pieces:
            out.append(Part(part))
            continue
        convex, hull = _convex_enough(part, space, config.free_voxels)
        if convex:
            out.append(Part(part, hull))
            continue
        a, b = _split(part)
        todo += [(a, depth + 1), (b, depth + 1)]
    return out


def _convex_enough(part: np.ndarray, space: FreeSpace, allowed: int) -> tuple[bool, np.ndarray | None]:
    """Does the part's hull cover at most ``allowed`` seen-free voxels? And its hull's vertex centres, if computed.

    A part one or two voxels thin along an axis is held to :data:`THIN_FREE` and :data:`THIN_DEPTH`
    instead. Only the seen-free voxels of the part's box are tested against its hull (each voxel's free
    state is worked out once per cloud, and a box with few of them needs no hull at all).
    """
    lo, hi = part.min(0), part.max(0)
    if np.count_nonzero(hi - lo < 1) > 1 or len(part) < 4:  # a row of voxels (a component's are connected) is convex
        return True, None
    thin = np.flatnonzero(hi - lo < 2)
    if len(thin):
        allowed = max(allowed, THIN_FREE)
    # a large box is probed at every other voxel: a hull over real free space still covers many probes
    step = 2 if int(np.prod(hi - lo + 1)) > SPARSE_PROBE else 1
    window = ~space.occupied[lo[0] : hi[0] + 1 : step, lo[1] : hi[1] + 1 : step, lo[2] : hi[2] + 1 : step]
    empty = np.argwhere(window) * step + lo
    if len(empty) <= allowed:
        return True, None
    free = empty[space.free(empty)]
    if len(free) <= allowed:  # the hull lies in the box
        return True, None
    grid = space.grid
    centers = points = grid.centers(extremes(part))
    depth = 0.25 * grid.resolution
    for axis in thin:  # a layer's free voxels lie on its centres' hull, not inside: widen it across the layer
        shift = np.zeros(3)
        shift[axis] = grid.resolution
        points = np.concatenate((points - shift, points + shift))
        depth = THIN_DEPTH * grid.resolution  # and count only what lies that far inside its outline
    try:
        hull = ConvexHull(points)
    except QhullError:  # flat: nothing inside it
        return True, None
    # a voxel hull's faces come split into coplanar triangles: planes repeat, harmless for this test
    inside = count_inside(grid.centers(free), np.ascontiguousarray(hull.equations), depth, allowed)
    # a widened hull's vertices are its centres' hull's, shifted (a Minkowski sum's vertices are sums of vertices)
    vertices = np.unique(hull.vertices % len(centers)) if len(thin) else hull.vertices
    return inside <= allowed, centers[vertices]


def _split(part: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two halves, cut where the voxel count per slice jumps most (else the longest axis's middle)."""
    best: tuple[float, int, int] = (-1.0, 0, 0)  # (jump, axis, cut: the first slice of the second half)
    lo = part.min(0)
    for axis in range(3):
        counts = np.bincount(part[:, axis] - lo[axis])
        if len(counts) < 2:
            continue
        jumps = np.abs(np.diff(counts)).astype(float)
        k = int(np.argmax(jumps))  # between slices k and k + 1: a wall ends, a floor begins
        cut = k + 1
        if jumps[k] > best[0]:
            best = (float(jumps[k]), axis, cut)
    jump, axis, cut = best
    if jump <= 0:  # the same count in every slice: halve the longest axis
        extent = part.max(0) - lo
        axis = int(np.argmax(extent))
        cut = int(extent[axis] // 2) + 1
    first = part[:, axis] - lo[axis] < cut
    return part[first], part[~first]


def extremes(voxels: np.ndarray) -> np.ndarray:
    """The voxels (indices M×3, distinct) that are first or last along every axis-parallel line through them.

    Every vertex of the voxels' convex hull is one (a voxel between two others on a line is not
    a vertex), so the hull of these is the hull of all, from far fewer points. One pass per axis
    (z, x, y, while 8 or more are left); the result is sorted by the last pass's line, then along it.
    """
    v = np.ascontiguousarray(voxels, dtype=np.int64)
    key: tuple[int, int, int] | None = None
    for axis in (2, 0, 1):
        if len(v) < 8:
            break
        v = v[line_ends(v, axis)]
        a, b = [k for k in range(3) if k != axis]
        key = (a, b, axis)
    if key is not None:
        v = v[np.lexsort((v[:, key[2]], v[:, key[1]], v[:, key[0]]))]
    return v


def hull_vertices(
    voxels: np.ndarray, grid: VoxelGrid, grow: float, hull_centers: np.ndarray | None = None
) -> np.ndarray:
    """The vertices of the convex hull of the voxels' cubes, each grown by ``grow`` [m] (world frame).

    The hull of the cubes is the hull of the centres plus one cube (a Minkowski sum), so only the
    cubes of the voxels at the centres' hull vertices contribute corners: those of ``hull_centers``
    when already known, else of the voxels' :func:`extremes` (a superset; one hull of their corners
    sorts them out, and a cube's corners are never flat).
    """
    centers = grid.centers(extremes(voxels)) if hull_centers is None else hull_centers
    half = 0.5 * grid.resolution + grow
    corners = (centers[:, None, :] + half * UNIT_CUBE[None]).reshape(-1, 3)
    try:
        return corners[ConvexHull(corners).vertices]
    except QhullError:  # cannot happen for cubes of positive size; keep every corner then
        return corners
