"""Collision constraints for the differential IK, from coal distances.

For every pair (robot link ↔ obstacle, or robot link ↔ robot link) closer than the influence
distance, coal gives the distance ``d``, the witness points ``p1``, ``p2`` and the normal ``n``
(from object 1 to object 2). The velocity damper (a control barrier function)

    ḋ = nᵀ (J_p2 − J_p1) q̇ ≥ −γ (d − d_safe)

becomes one row ``G q̇ ≤ h`` with ``G = nᵀ (J_p1 − J_p2)`` and ``h = γ (d − d_safe)``: the arm may
approach an obstacle at most at speed ``γ (d − d_safe)``, so it slows down smoothly and stops
at ``d_safe``.

Speed: distances are computed in one C++ call (``computeDistances``) over the *active* pairs.
A rolling broad phase checks every enabled pair once every ``refresh_every`` ticks — a
``1 / refresh_every`` slice of them per tick, so no tick pays for all pairs at once — and keeps
active the pairs that could come within the influence distance before their next check. Point
Jacobians are built for all near pairs at once from the world-frame joint Jacobians
(``v_p = v + ω × p``).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from operator import attrgetter, methodcaller
from typing import Any

import numpy as np
import pinocchio as pin

from clapmpc.errors import ClapmpcError
from clapmpc.fine.kernels import damper_rows, select_near
from clapmpc.fine.obstacles import Obstacle
from clapmpc.robot.model import RobotModel
from clapmpc.robot.pinocchio_model import link_of


@dataclass(frozen=True)
class CollisionRows:
    """The linear constraints ``G q̇ ≤ h`` of the near pairs, and their distances [m]."""

    G: np.ndarray  # (k, n_arm) [m/rad]
    h: np.ndarray  # (k,) [m/s]
    distances: np.ndarray  # (k,) [m]
    pairs: np.ndarray  # indices into CollisionModel.pair_names
    near: int = 0  # geometry pairs within the influence distance (≥ rows: one row per link pair)
    min_distance: float = float("inf")  # closest active pair [m]


_normal = attrgetter("normal")
_point1 = methodcaller("getNearestPoint1")
_point2 = methodcaller("getNearestPoint2")
_ZERO3 = np.zeros(3)
HELD = "held"  # the label of a held object's pairs


def gripper_links(robot: RobotModel) -> list[str]:
    """The links an allowed contact lets touch: those the gripper joints move, and the hand that carries them."""
    if robot.gripper is None:
        return []
    out = set()
    for name in robot.gripper.names:
        joint = robot.urdf.joints[name]
        out.update({joint.child, joint.parent})
    return sorted(out)


class CollisionModel:
    """The robot's collision geometry plus environment obstacles, and the pairs to watch.

    Args:
        robot: the robot (its collision model and self-collision pairs).
        obstacles: environment obstacles (world frame).
        influence_distance: pairs farther than this produce no constraint [m].
        safety_distance: the distance the damper stops at [m].
        gain: the damper's γ [1/s]; approach speed ≤ γ (d − d_safe).
        self_collision: also constrain the spec's self-collision pairs.
        refresh_every: ticks between two checks of one pair by the rolling broad phase.
        max_point_speed: bound on how fast any robot point moves [m/s], for the broad phase.
        per_link_pair: one row per (link, link or obstacle), from its closest geometry pair
            (a link made of several shapes, a finger of four boxes, say, gives one row, not four).
    """

    def __init__(
        self,
        robot: RobotModel,
        obstacles: Sequence[Obstacle] = (),
        influence_distance: float = 0.05,
        safety_distance: float = 0.005,
        gain: float = 20.0,
        self_collision: bool = True,
        refresh_every: int = 20,
        max_point_speed: float = 1.5,
        per_link_pair: bool = True,
    ):
        if influence_distance <= safety_distance:
            raise ClapmpcError(
                f"influence distance {influence_distance} must exceed the safety distance {safety_distance}"
            )
        self.robot = robot
        self.influence_distance = influence_distance
        self.safety_distance = safety_distance
        self.gain = gain
        self.refresh_every = refresh_every
        self.max_point_speed = max_point_speed
        self.per_link_pair = per_link_pair
        self.obstacles: dict[str, Obstacle] = {}
        self.model = robot.model
        self.held: Obstacle | None = None
        self._allowed: tuple[tuple[str, ...], tuple[str, ...] | None] = ((), None)
        self._self_pairs = [(p.first, p.second) for p in robot.collision_model.collisionPairs] if self_collision else []
        self.set_obstacles(obstacles)

    # -- construction ---------------------------------------------------------------------
    def _add_obstacle_object(self, obstacle: Obstacle) -> None:
        if obstacle.name in self._obstacle_geom:
            raise ClapmpcError(f"two obstacles are named {obstacle.name!r}")
        self._obstacle_geom[obstacle.name] = self.geom.addGeometryObject(obstacle.geometry_object())
        self.obstacles[obstacle.name] = obstacle

    def _build_pairs(self) -> None:
        self.geom.removeAllCollisionPairs()
        pairs = [(r, o) for o in self._obstacle_geom.values() for r in self._robot_geoms]
        pairs += self._self_pairs
        labels = [self._label(i) for i in range(self.geom.ngeoms)]  # each object's once: pybind reads are slow
        joints = np.array([o.parentJoint for o in self.geom.geometryObjects], dtype=int)
        # one group per (link, link-or-obstacle); groups contiguous, so a group's near pairs are too
        keys = [(labels[a], labels[b]) for a, b in pairs]
        order = sorted(range(len(pairs)), key=lambda i: keys[i])
        pairs = [pairs[i] for i in order]
        group_of = {key: g for g, key in enumerate(sorted(set(keys)))}
        self._group = np.array([group_of[keys[i]] for i in order], dtype=int)
        for a, b in pairs:
            self.geom.addCollisionPair(pin.CollisionPair(a, b))
        self.gdata = pin.GeometryData(self.geom)
        self.pair_names = tuple(keys[i] for i in order)
        ab = np.array(pairs, dtype=int).reshape(-1, 2)
        self._j1, self._j2 = joints[ab[:, 0]], joints[ab[:, 1]]
        self._is_self = self._j2 != 0
        n = len(pairs)
        self._results = [self.gdata.distanceResults[k] for k in range(n)]  # live views, updated in place
        self._involves = {gid: (ab[:, 0] == gid) | (ab[:, 1] == gid) for gid in self._obstacle_geom.values()}
        support = np.zeros((self.model.njoints, self.model.nv), dtype=bool)
        for j in range(1, self.model.njoints):
            for s in self.model.supports[j]:
                if s > 0:
                    support[j, self.model.joints[s].idx_v] = True
        arm_v = self.robot.arm.pin_v
        self._support = support[:, arm_v].astype(float)  # (njoints, n_arm)
        self._n_arm = len(arm_v)
        contiguous = np.array_equal(arm_v, np.arange(arm_v[0], arm_v[0] + len(arm_v)))
        self._arm_cols: slice | np.ndarray = slice(int(arm_v[0]), int(arm_v[0]) + len(arm_v)) if contiguous else arm_v
        self._enabled = np.ones(n, dtype=bool)
        self._active = np.ones(n, dtype=bool)
        self._last_d = np.full(n, np.inf)
        self._ticks = 0
        self._refresh_pending = True
        self._active_idx = np.zeros(0, dtype=np.int64)
        self._active_results: list[Any] = []  # coal DistanceResult views
        self._slices: list[np.ndarray] = []  # the rolling broad phase's slices of the enabled pairs
        self._empty = CollisionRows(np.zeros((0, len(arm_v))), np.zeros(0), np.zeros(0), np.zeros(0, dtype=int))

    def _label(self, geom_id: int) -> str:
        obj = self.geom.geometryObjects[geom_id]
        if obj.parentJoint == 0 and obj.name.startswith("obstacle/"):
            return obj.name
        if obj.name == HELD:
            return HELD
        return link_of(self.model, obj)

    # -- configuration --------------------------------------------------------------------
    @property
    def n_pairs(self) -> int:
        return len(self.pair_names)

    def set_obstacles(self, obstacles: Iterable[Obstacle]) -> None:
        """Replace the environment obstacles (rebuilds the pair list; a held object stays held)."""
        self.geom = pin.GeometryModel(self.robot.collision_model)
        self.geom.removeAllCollisionPairs()
        self._obstacle_geom: dict[str, int] = {}
        self.obstacles = {}
        for obstacle in obstacles:
            self._add_obstacle_object(obstacle)
        if self.held is not None:
            frame = self.model.frames[self.robot.tcp_frame_id]
            geometry = self.held.coal_geometry()
            held = pin.GeometryObject(HELD, frame.parentJoint, self.robot.tcp_frame_id, frame.placement, geometry)
            self.geom.addGeometryObject(held)
        self._robot_geoms = [i for i, o in enumerate(self.geom.geometryObjects) if o.parentJoint != 0]
        self._build_pairs()
        self.allow_contacts(*self._allowed)  # the contacts allowed before still are, where those names remain

    def attach(self, held: Obstacle | None) -> None:
        """Carry ``held`` with the hand (its pose is relative to the TCP), or nothing (None).

        A held object is part of the robot: its pairs with the obstacles are watched like a
        link's, and it may touch what the fingers may (:meth:`allow_contacts`).
        """
        self.held = held
        self.set_obstacles(list(self.obstacles.values()))

    def move_obstacle(self, name: str, T_world_obstacle: np.ndarray) -> None:
        """Move an obstacle (an object being carried around, say)."""
        if name not in self._obstacle_geom:
            raise ClapmpcError(f"unknown obstacle {name!r}; known: {', '.join(sorted(self._obstacle_geom))}")
        T = np.asarray(T_world_obstacle, dtype=float)
        gid = self._obstacle_geom[name]
        self.geom.geometryObjects[gid].placement = pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())
        self.obstacles[name] = replace(self.obstacles[name], T_world_obstacle=T.copy())  # where a rebuild puts it
        # its pairs may have come closer: keep them all active until the next broad phase
        mask = self._active | (self._enabled & self._involves[gid])
        if (mask != self._active).any():
            self._set_active(mask)
            self._lists()

    def allow_contacts(self, obstacles: Iterable[str] = (), links: Iterable[str] | None = None) -> None:
        """Let ``links`` (default: the gripper's) touch ``obstacles``; every other pair stays on."""
        self._allowed = (tuple(obstacles), None if links is None else tuple(links))
        names = {f"obstacle/{o}" for o in self._allowed[0]}
        link_set = set(self.gripper_links() if links is None else links) | {HELD}
        self._enabled[:] = True
        for k, (a, b) in enumerate(self.pair_names):
            if (a in link_set and b in names) or (b in link_set and a in names):
                self._enabled[k] = False
        self._refresh_pending = True

    def gripper_links(self) -> list[str]:
        """Links moved by the gripper joints, and the link that carries them (:func:`gripper_links`)."""
        return gripper_links(self.robot)

    # -- per tick -------------------------------------------------------------------------
    def rows(self, data: pin.Data, dt: float) -> CollisionRows:
        """Constraint rows at the configuration ``data`` holds.

        ``data`` must have joint placements and world joint Jacobians up to date
        (``pin.computeJointJacobians``).
        """
        gd = self.gdata
        pin.updateGeometryPlacements(self.model, data, self.geom, gd)
        if self._refresh_pending:
            self._refresh(dt)
            pin.computeDistances(self.geom, gd)
        else:
            pin.computeDistances(self.geom, gd)
            self._check_slice(self._slices[self._ticks % self.refresh_every], dt)
        self._ticks += 1
        n_active = len(self._active_results)
        if n_active == 0:
            return self._empty
        d = np.fromiter([r.min_distance for r in self._active_results], np.float64, n_active)
        pairs, dist = np.empty(n_active, dtype=np.int64), np.empty(n_active)
        k, near, n_self, smallest = select_near(
            d, self._active_idx, self._group, self._is_self, self.influence_distance, self.per_link_pair, pairs, dist
        )
        if k == 0:
            return self._empty
        return self._rows_for(pairs[:k], dist[:k], data, near, n_self > 0, smallest)

    def _refresh(self, dt: float) -> None:
        """Full broad phase (after the pairs changed): keep active the pairs that can come within reach."""
        self._set_active(self._enabled)
        pin.computeDistances(self.geom, self.gdata)
        d = np.array([r.min_distance for r in self._results])
        self._set_active(self._enabled & (d < self._margin(dt)))
        self._lists()
        enabled = np.flatnonzero(self._enabled).astype(np.int64)
        self._slices = [enabled[k :: self.refresh_every] for k in range(self.refresh_every)]
        self._refresh_pending = False

    def _margin(self, dt: float) -> float:
        """How far a pair may be and still come within the influence distance before its next check [m]."""
        return self.influence_distance + self.max_point_speed * self.refresh_every * dt

    def _check_slice(self, checked: np.ndarray, dt: float) -> None:
        """This tick's slice of the rolling broad phase: the distances of its inactive pairs are computed
        alone, then the pairs that can come within reach before their next check are active, the others not."""
        if not len(checked):
            return
        active = self._active[checked]
        for k in checked[~active].tolist():
            pin.computeDistance(self.geom, self.gdata, k)
        results = self._results
        d = np.fromiter([results[k].min_distance for k in checked.tolist()], np.float64, len(checked))
        near = d < self._margin(dt)
        on, off = checked[near & ~active], checked[~near & active]
        if len(on) or len(off):
            for k in on.tolist():
                self.gdata.activateCollisionPair(k)
            for k in off.tolist():
                self.gdata.deactivateCollisionPair(k)
            self._active[on], self._active[off] = True, False
            self._lists()

    def _lists(self) -> None:
        self._active_idx = np.flatnonzero(self._active).astype(np.int64)
        self._active_results = [self._results[k] for k in self._active_idx]

    def _set_active(self, mask: np.ndarray) -> None:
        for k in np.flatnonzero(mask != self._active):
            if mask[k]:
                self.gdata.activateCollisionPair(int(k))
            else:
                self.gdata.deactivateCollisionPair(int(k))
        self._active = mask.copy()

    def _rows_for(self, idx: np.ndarray, dist: np.ndarray, data: pin.Data, near: int, any_self: bool,
                  smallest: float) -> CollisionRows:  # fmt: skip
        results = [self._results[k] for k in idx]
        k = len(results)
        normals = np.array(list(map(_normal, results)))
        p1 = np.array(list(map(_point1, results)))
        is_self = self._is_self
        p2 = p1  # unused by rows of robot–obstacle pairs
        if any_self:
            p2 = np.array([_point2(r) if is_self[i] else _ZERO3 for r, i in zip(results, idx, strict=True)])
        G = np.empty((k, self._n_arm))
        h = np.empty(k)
        damper_rows(
            normals,
            p1,
            p2,
            idx,
            is_self,
            self._j1,
            self._j2,
            self._support,
            data.J[:, self._arm_cols],
            dist,
            self.gain,
            self.safety_distance,
            G,
            h,
        )
        return CollisionRows(G, h, dist, idx, near, smallest)

    def distances(self, q: np.ndarray) -> np.ndarray:
        """Distances of every enabled pair at full configuration ``q`` [m] (slow; for checks)."""
        data = self.model.createData()
        gd = pin.GeometryData(self.geom)
        pin.computeDistances(self.model, data, self.geom, gd, q)
        out = np.array([gd.distanceResults[k].min_distance for k in range(self.n_pairs)])
        return np.where(self._enabled, out, np.inf)

    def __repr__(self) -> str:
        return (
            f"CollisionModel(robot={self.robot.name!r}, obstacles={sorted(self.obstacles)}, pairs={self.n_pairs}, "
            f"influence={self.influence_distance}, safety={self.safety_distance}, gain={self.gain})"
        )
