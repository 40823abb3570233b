"""Removing the robot (and what it holds) from a point cloud, with the robot model at the capture's q.

Every collision geometry of the robot becomes a convex polytope in its link frame (the hull of a
convex mesh's vertices, a box's corners, a cylinder's or sphere's bounding box), grown by a
margin; a point inside any of them, at the configuration the cloud was captured at, is the
robot's own and is dropped. A held object is a polytope fixed to the TCP (:class:`Polytope`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.spatial import ConvexHull

from clapmpc.errors import PerceptionError
from clapmpc.robot.model import RobotModel
from clapmpc.robot.pinocchio_model import geometry_vertices
from clapmpc.world.kernels import drop_inside


@dataclass(frozen=True)
class Polytope:
    """A convex region ``A x + b ≤ 0`` in a local frame, with its bounding sphere (centre, radius)."""

    A: np.ndarray  # (F, 3) outward unit normals
    b: np.ndarray  # (F,)
    center: np.ndarray  # (3,)
    radius: float

    @classmethod
    def hull(cls, vertices: np.ndarray, margin: float = 0.0) -> Polytope:
        """The convex hull of ``vertices`` (local frame), grown by ``margin`` [m] along every face."""
        v = np.asarray(vertices, dtype=float)
        eq = ConvexHull(v, qhull_options="QJ").equations  # (F, 4): n·x + d ≤ 0 inside, n unit
        center = 0.5 * (v.min(0) + v.max(0))
        radius = float(np.linalg.norm(v - center, axis=1).max()) + margin
        return cls(eq[:, :3].copy(), eq[:, 3] - margin, center, radius)

    def inside(self, points_local: np.ndarray) -> np.ndarray:
        """Which points (local frame, N×3) lie inside."""
        return np.all(points_local @ self.A.T + self.b <= 0.0, axis=1)


class SelfFilter:
    """Drops the points on the robot's links at a given configuration (see the module docstring).

    Args:
        robot: the robot whose collision geometry is removed.
        margin: how far beyond its geometry a point still counts as the robot's [m] (calibration
            and depth error, the mesh's coarseness).
    """

    def __init__(self, robot: RobotModel, margin: float = 0.015):
        if not margin >= 0.0:
            raise PerceptionError(f"self-filter margin must be ≥ 0 m, got {margin}")
        self.robot = robot
        self.margin = margin
        self._data = robot.model.createData()
        self._links: list[tuple[int, pin.SE3, Polytope]] = []
        for obj in robot.collision_model.geometryObjects:
            poly = Polytope.hull(geometry_vertices(obj.geometry), margin)
            self._links.append((int(obj.parentJoint), obj.placement, poly))
        self._stacked = _stack([poly for _, _, poly in self._links])

    def keep(
        self,
        points: np.ndarray,
        q_arm: np.ndarray,
        gripper: float | None = None,
        attached: Sequence[tuple[np.ndarray, Polytope]] = (),
    ) -> np.ndarray:
        """Mask of the points (world, N×3) that are not the robot at ``q_arm`` (nor ``attached``).

        ``attached`` holds (world pose 4×4, polytope in that frame) pairs: a held object, say.
        """
        pts = np.asarray(points, dtype=float)
        keep = np.ones(len(pts), dtype=bool)
        if not len(pts):
            return keep
        model, data = self.robot.model, self._data
        pin.forwardKinematics(model, data, self.robot.full_q(np.asarray(q_arm, dtype=float), gripper))
        poses = np.array([(data.oMi[j] * placement).homogeneous for j, placement, _ in self._links]
                         + [np.asarray(T, dtype=float) for T, _ in attached]).reshape(-1, 4, 4)  # fmt: skip
        if not len(poses):  # a robot without collision geometry holding nothing
            return keep
        R, t = np.ascontiguousarray(poses[:, :3, :3]), np.ascontiguousarray(poses[:, :3, 3])
        planes, offsets, centers, radii = self._bodies(attached)
        spheres = np.concatenate((np.einsum("kij,kj->ki", R, centers) + t, radii[:, None]), axis=1)
        lo, hi = (spheres[:, :3] - spheres[:, 3:]).min(0), (spheres[:, :3] + spheres[:, 3:]).max(0)
        close = np.flatnonzero(np.all((pts >= lo) & (pts <= hi), axis=1))  # inside the robot's bounding box
        mask = np.ones(len(close), dtype=bool)
        drop_inside(np.ascontiguousarray(pts[close]), R, t, spheres, planes, offsets, mask)
        keep[close[~mask]] = False
        return keep

    def _bodies(self, attached: Sequence[tuple[np.ndarray, Polytope]]) -> tuple[np.ndarray, ...]:
        """The links' polytopes, then ``attached``'s, stacked: face planes (rows [n, d]), where each body's
        start, bounding-sphere centres (own frame) and radii."""
        if not attached:
            return self._stacked
        planes, offsets, centers, radii = self._stacked
        more = _stack([poly for _, poly in attached])  # only these are stacked anew
        starts = np.concatenate((offsets, more[1][1:] + offsets[-1]))
        return (np.ascontiguousarray(np.concatenate((planes, more[0]))), starts,
                np.concatenate((centers, more[2])), np.concatenate((radii, more[3])))  # fmt: skip


def _stack(polys: Sequence[Polytope]) -> tuple[np.ndarray, ...]:
    """Polytopes' face planes stacked (rows [n, d]), where each one's start, their sphere centres and radii."""
    planes = np.ascontiguousarray(np.concatenate([np.concatenate((p.A, p.b[:, None]), axis=1) for p in polys]
                                                 or [np.zeros((0, 4))]))  # fmt: skip
    offsets = np.cumsum([0] + [len(p.b) for p in polys]).astype(np.int64)
    centers = np.array([p.center for p in polys], dtype=float).reshape(-1, 3)
    return planes, offsets, centers, np.array([p.radius for p in polys], dtype=float)
