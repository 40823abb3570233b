"""Grasp-yaw clearance: the top-down grasp yaw that keeps the hand clearest of its neighbours.

Footprints on the table are oriented rectangles (:data:`Rect`): the hand's at a candidate yaw
(its half extents from :func:`clapmpc.sim.hand_geometry.hand_half_extents`) and those of the
other entities' geoms nearby; the candidate with the most room wins.
"""

from __future__ import annotations

import mujoco
import numpy as np

from clapmpc.geometry.se3 import rz
from clapmpc.sim.env import ENTITY_PREFIXES

CLEAR_ENOUGH = 0.04  # [m] grasp yaws with this much free room around the hand count as equally good

Rect = tuple[np.ndarray, float, tuple[float, float]]  # centre (x, y), yaw [rad], half extents along and across


def corners(rect: Rect) -> np.ndarray:
    """(4, 2) the rectangle's corners [m]."""
    c, yaw, (hx, hy) = rect
    R = rz(yaw)[:2, :2]
    return np.asarray(c) + np.array([[sx * hx, sy * hy] for sx in (-1, 1) for sy in (-1, 1)]) @ R.T


def point_rect_distance(points: np.ndarray, rect: Rect) -> np.ndarray:
    """(M,) distance [m] of points (M, 2) to the rectangle, 0 inside it."""
    c, yaw, (hx, hy) = rect
    local = (points - np.asarray(c)) @ rz(yaw)[:2, :2]
    out = np.maximum(np.abs(local) - np.array([hx, hy]), 0.0)
    return np.linalg.norm(out, axis=1)


def rect_gap(a: Rect, b: Rect) -> float:
    """Distance between two oriented rectangles on the table [m]; negative (SAT depth) where they overlap."""
    ca, cb = corners(a), corners(b)
    depth = -np.inf
    for yaw in (a[1], b[1]):
        for axis in (rz(yaw)[:2, 0], rz(yaw)[:2, 1]):
            pa, pb = ca @ axis, cb @ axis
            depth = max(depth, float(max(pb.min() - pa.max(), pa.min() - pb.max())))
    if depth < 0.0:
        return depth
    return float(min(point_rect_distance(ca, b).min(), point_rect_distance(cb, a).min()))


def grasp_yaw_candidates(shape: str, size: tuple[float, ...], yaw: float) -> list[float]:
    """The TCP yaws [rad] a top-down grasp may take on an object of ``shape`` and ``size`` turned ``yaw``.

    A box is closed across its narrower side, a square one either way round; a round object any
    way round (six yaws, π/6 apart).
    """
    if shape == "box" and size[0] < size[1] - 0.005:
        return [yaw + np.pi / 2]  # close across the narrower side
    if shape == "box" and size[1] < size[0] - 0.005:
        return [yaw]
    if shape == "box":  # square footprint: either way round
        return [yaw, yaw + np.pi / 2]
    return [yaw + k * np.pi / 6 for k in range(6)]  # round: any way round


def entity_footprints(
    model: mujoco.MjModel, data: mujoco.MjData, near: np.ndarray, exclude: str, radius: float = 0.35
) -> list[Rect]:
    """Table footprints (centre, yaw, half extents) of the entities' geoms near ``near``, but ``exclude``'s."""
    m, d = model, data
    out = []
    for g in range(m.ngeom):
        name = m.geom(g).name
        mine = name == exclude or name.startswith(exclude + "/")
        if not name.startswith(ENTITY_PREFIXES) or mine or m.geom_contype[g] == 0:
            continue
        c = d.geom_xpos[g][:2]
        if np.linalg.norm(c - near) > radius:
            continue
        R = d.geom_xmat[g].reshape(3, 3)
        half = np.abs(R) @ m.geom_aabb[g][3:]  # world-aligned half extents of the geom's box
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:  # boxes keep their yaw
            size = m.geom_size[g]
            out.append((c, float(np.arctan2(R[1, 0], R[0, 0])), (float(size[0]), float(size[1]))))
        else:
            out.append((c, 0.0, (float(half[0]), float(half[1]))))
    return out


def clearest_yaw(
    at: np.ndarray, candidates: list[float], footprints: list[Rect], hand: tuple[float, float], wrist: float
) -> float:
    """The grasp yaw at ``at`` (x, y) whose hand footprint keeps clearest of ``footprints``.

    Yaws with at least ``CLEAR_ENOUGH`` of room count as equally good; of those, the one nearest
    the wrist's current yaw ``wrist`` [rad] wins (the least turning).
    """

    def score(yaw: float) -> tuple[float, float]:
        mine = (at, yaw, hand)
        room = min((rect_gap(mine, other) for other in footprints), default=np.inf)
        turn = abs((yaw - wrist + np.pi / 2) % np.pi - np.pi / 2)
        return -min(room, CLEAR_ENOUGH), turn

    return min(candidates, key=score)
