"""What an arm reaches with its tool: inverse kinematics, a ready pose and a base placement.

* :func:`solve_tcp`: damped least squares on the Pinocchio model, within the joint limits.
* :class:`Reacher`: a configuration putting the TCP at a point with the tool pointing down (at
  one of a few yaws) or in given rotations, touching neither itself nor the table.
* :func:`ready_pose`: the "home" an importer chooses: the tool down above the middle of the
  task area, as high as the arm comfortably gets there, with the most room to its joint limits.
* :func:`propose_base`: where to stand the arm (behind the task area, facing it) so that it
  reaches the area's points (:meth:`TaskArea.points`: corners, edge middles, centre, the point
  nearest the base) with the tool down.

The task area is a box in the world frame; the table top is the plane z = 0. Nothing here
knows the tasks themselves: the command line derives the area from the task families.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from clapmpc.geometry.se3 import TCP_DOWN, Array, make_transform, rz
from clapmpc.robot.model import RobotModel
from clapmpc.robot.pinocchio_model import geometry_vertices

IK_ITERATIONS = 200
IK_DAMPING = 1e-4  # [m²] of the damped least squares
IK_STEP = 0.5  # fraction of the Newton step taken per iteration
POSITION_TOLERANCE = 5e-4  # [m]
ROTATION_TOLERANCE = 2e-3  # [rad]
STALL = 25  # iterations without 1 % progress that end an attempt
TABLE_CLEARANCE = 0.01  # [m] the moving links' lowest point above the table top
SELF_CLEARANCE = 0.005  # [m] between the robot's own links: the fine stage's safety distance, where it stops
YAWS = (0.0, math.pi / 2, -math.pi / 2, math.pi)  # tool-down yaws tried for a point
READY_HEIGHTS = (0.30, 0.25, 0.20, 0.15, 0.10)  # [m] of the TCP above the table, tried in turn
FOLLOW_TURN = 1.5  # [rad] the most a joint may turn on the way from a ready pose to a point of the task area
FOLLOW_YAWS = (0.0, math.pi / 4, -math.pi / 4, math.pi / 2)  # [rad] grasp yaws a ready pose must reach them at


@dataclass(frozen=True)
class TaskArea:
    """Where tasks put things [m]: x and y ranges on the table, and the heights the tool works at."""

    x: tuple[float, float] = (0.40, 0.60)
    y: tuple[float, float] = (-0.22, 0.22)
    z: tuple[float, float] = (0.03, 0.25)

    @property
    def centre(self) -> Array:
        return np.array([sum(self.x) / 2, sum(self.y) / 2, sum(self.z) / 2])

    def points(self, base: Array | None = None) -> list[Array]:
        """What an arm must reach of the area, at both heights: a 3 × 3 grid (the corners, the middles
        of the edges, the centre) and, given the arm's ``base`` (world xy), the area's point nearest
        to it. The corners are the farthest an arm reaches; an arm standing close behind the area
        reaches every corner and still not what lies right in front of it, where it has to fold."""
        return area_points(self.x, self.y, self.z, base)


def area_points(
    x: tuple[float, float], y: tuple[float, float], z: Sequence[float], base: Array | None = None
) -> list[Array]:
    """:meth:`TaskArea.points` of the box x × y at the heights ``z``."""
    xs, ys = [x[0], sum(x) / 2, x[1]], [y[0], sum(y) / 2, y[1]]
    out = [np.array([a, b, h]) for a in xs for b in ys for h in z]
    if base is not None:
        near = np.clip(np.asarray(base, dtype=float)[:2], [x[0], y[0]], [x[1], y[1]])
        if not any(np.allclose(p[:2], near) for p in out):
            out += [np.array([near[0], near[1], h]) for h in z]
    return out


def solve_tcp(robot: RobotModel, data: pin.Data, q0: Array, T: Array) -> Array | None:
    """Damped least squares from ``q0`` to the TCP pose ``T`` within the joint limits; None if it does not converge."""
    model, frame = robot.model, robot.tcp_frame_id
    target = pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())
    q = np.clip(q0, robot.lower, robot.upper)
    cols = robot.arm.pin_v
    best, since = np.inf, 0
    for _ in range(IK_ITERATIONS):
        full = robot.full_q(q)
        pin.framesForwardKinematics(model, data, full)
        err = pin.log6(data.oMf[frame].actInv(target)).vector  # in the TCP frame
        if np.linalg.norm(err[:3]) < POSITION_TOLERANCE and np.linalg.norm(err[3:]) < ROTATION_TOLERANCE:
            return q
        size = float(np.linalg.norm(err))
        best, since = (size, 0) if size < 0.99 * best else (best, since + 1)
        if since > STALL:  # stuck against a joint limit: another start will do better
            return None
        J = pin.computeFrameJacobian(model, data, full, frame, pin.LOCAL)[:, cols]
        dq = J.T @ np.linalg.solve(J @ J.T + IK_DAMPING * np.eye(6), err)
        q = np.clip(q + IK_STEP * dq, robot.lower, robot.upper)
    return None


class Reacher:
    """Tool-down reaching for one robot, optionally as if its base stood at ``T_world_base``."""

    def __init__(self, robot: RobotModel, T_world_base: Array | None = None, starts: int = 12, seed: int = 0):
        self.robot = robot
        self.data = robot.model.createData()
        self.gdata = pin.GeometryData(robot.collision_model)
        self.rng = np.random.default_rng(seed)
        self.starts = starts
        here = make_transform(robot.spec.base.xyz, robot.spec.base.rpy)
        there = here if T_world_base is None else T_world_base
        self._to_model = here @ np.linalg.inv(there)  # a world pose for the base 'there', in the built model's world
        self._lowest = self._lowest_points()
        self._open = robot.spec.gripper.open_width if robot.spec.gripper is not None else None

    def _lowest_points(self) -> list[tuple[int, Array]]:
        out = []
        for i, obj in enumerate(self.robot.collision_model.geometryObjects):
            if obj.parentJoint > 0:  # links fixed to the base stand on the table by design
                out.append((i, geometry_vertices(obj.geometry)))
        return out

    def table_clearance(self, q: Array) -> float:
        """The moving links' lowest point above the table top [m], for the base at its (hypothetical) pose."""
        full = self.robot.full_q(q, self._open)
        pin.updateGeometryPlacements(self.robot.model, self.data, self.robot.collision_model, self.gdata, full)
        back = np.linalg.inv(self._to_model)
        low = np.inf
        for i, verts in self._lowest:
            T = back @ self.gdata.oMg[i].homogeneous
            low = min(low, float(np.min(verts @ T[2, :3] + T[2, 3])))
        return low

    def free(self, q: Array) -> bool:
        """Clear of the table, and the robot's links at least :data:`SELF_CLEARANCE` apart (where the fine
        stage's self-collision rows would hold the arm, the pose is as good as blocked)."""
        full = self.robot.full_q(q, self._open)
        return self_clearance(self.robot, self.data, self.gdata, full) >= SELF_CLEARANCE and (
            self.table_clearance(q) >= TABLE_CLEARANCE
        )

    def room(self, q: Array) -> float:
        """The smallest distance to a joint limit, as a fraction of that joint's range."""
        span = self.robot.upper - self.robot.lower
        return float(np.min(np.minimum(q - self.robot.lower, self.robot.upper - q) / span))

    def elbows_height(self, q: Array) -> float:
        """The mean height of the arm's inner joints (all but the first and the last two) [m]: high is elbow-up."""
        inner = [self.robot.model.getJointId(j) for j in self.robot.spec.arm.joints[1:-2]]
        if not inner:
            return 0.0
        pin.forwardKinematics(self.robot.model, self.data, self.robot.full_q(q))
        return float(np.mean([self.data.oMi[j].translation[2] for j in inner]))

    def follows(self, q: Array, points: list[Array]) -> float:
        """The fraction of (point, yaw) pairs of ``points`` × :data:`FOLLOW_YAWS` reached tool-down from ``q`` (or
        turned by π, for a parallel gripper) by IK started there alone, each joint turning less than
        :data:`FOLLOW_TURN`: what the fine stage's local IK gets to from this posture, at any grasp yaw."""
        reached = 0
        for p, yaw in ((p, yaw) for p in points for yaw in FOLLOW_YAWS):
            for R in (rz(yaw) @ TCP_DOWN, rz(yaw + math.pi) @ TCP_DOWN):
                T = np.eye(4)
                T[:3, :3], T[:3, 3] = R, p
                sol = solve_tcp(self.robot, self.data, q, self._to_model @ T)
                if sol is not None and float(np.max(np.abs(sol - q))) < FOLLOW_TURN and self.free(sol):
                    reached += 1
                    break
        return reached / (len(points) * len(FOLLOW_YAWS)) if points else 1.0

    def reach(
        self, xyz: Array, rotations: list[Array] | None = None, upright: bool = False, follow: Sequence[Array] = ()
    ) -> Array | None:
        """A free configuration with the TCP at ``xyz`` (world) in one of ``rotations`` (default: tool down at
        :data:`YAWS`): the roomiest of those found, or with ``upright`` the one from which most ``follow``
        points are reached locally, then with its elbows highest (a ready pose: the arm above its work,
        not reaching round it)."""
        robot = self.robot
        starts = [robot.home, (robot.lower + robot.upper) / 2]
        starts += [robot.random_configuration(self.rng) for _ in range(self.starts)]
        best: tuple[float, Array] | None = None
        for R in rotations if rotations is not None else [rz(yaw) @ TCP_DOWN for yaw in YAWS]:
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, np.asarray(xyz, dtype=float)
            T = self._to_model @ T
            for q0 in starts:
                q = solve_tcp(robot, self.data, q0, T)
                if q is None or not self.free(q) or (upright and self.room(q) < 0.05):
                    continue
                score = self.room(q)
                if upright:
                    score = 2.0 * self.follows(q, list(follow)) + self.elbows_height(q) + 0.1 * self.room(q)
                if best is None or score > best[0]:
                    best = (score, q)
            if best is not None and not upright and best[0] > 0.15:
                break
        return None if best is None else best[1]

    def reached(self, points: list[Array]) -> list[bool]:
        return [self.reach(p) is not None for p in points]


def ready_pose(robot: RobotModel, area: TaskArea, seed: int = 0) -> tuple[Array, Array] | None:
    """(q, TCP point) of a free tool-down pose above the task area's middle; None if the arm gets nowhere near.

    Heights are tried from high to low; where the middle is out of reach, points on the way
    from the middle towards the base are tried at each height.
    """
    reacher = Reacher(robot, seed=seed)
    centre = area.centre
    base = np.asarray(robot.spec.base.xyz, dtype=float)
    for height in READY_HEIGHTS:
        for towards in (0.0, 0.25, 0.5):
            xy = centre[:2] + towards * (base[:2] - centre[:2])
            point = np.array([xy[0], xy[1], height])
            rotations = [TCP_DOWN, rz(math.pi) @ TCP_DOWN]
            q = reacher.reach(point, rotations, upright=True, follow=area.points(base))
            if q is not None:
                return q, point
    return None


def propose_base(
    robot: RobotModel, area: TaskArea, standoff: float = 0.08, seed: int = 0
) -> tuple[tuple[float, float, float], float, float]:
    """(base xyz, yaw, fraction of the area's points reached) of the best base pose behind the task area.

    Bases are tried on the line y = area's middle, from ``standoff`` behind the area's near
    edge backwards, facing +x. Of the run of bases that reach every point of :meth:`TaskArea.points`,
    the middle one wins: from there the arm neither folds up for the near points nor stretches
    for the far ones (a long arm placed as near as it can be has its elbow by a joint limit). With
    no such base, the one reaching most wins (the nearest among equals).
    """
    y = sum(area.y) / 2
    best: tuple[float, tuple[float, float, float]] | None = None
    full: list[tuple[float, float, float]] = []
    for back in np.arange(0.0, 0.75, 0.025):
        xyz = (round(float(area.x[0] - standoff - back), 3), round(float(y), 3), 0.0)
        reacher = Reacher(robot, make_transform(xyz, (0.0, 0.0, 0.0)), starts=6, seed=seed)
        score = float(np.mean(reacher.reached(area.points(np.asarray(xyz)))))
        if score == 1.0:
            full.append(xyz)
        elif full:
            break  # past the run of bases that reach it all
        if best is None or score > best[0] + 1e-9:
            best = (score, xyz)
    assert best is not None
    if full:
        return full[(len(full) - 1) // 2], 0.0, 1.0
    return best[1], 0.0, best[0]


def self_clearance(robot: RobotModel, data: pin.Data, gdata: pin.GeometryData, full_q: Array) -> float:
    """The smallest distance between the robot's own links over its active collision pairs [m] (inf: none)."""
    geom = robot.collision_model
    if not geom.collisionPairs:
        return math.inf
    pin.computeDistances(robot.model, data, geom, gdata, full_q)
    return min(float(r.min_distance) for r in gdata.distanceResults)


def reachable(robot: RobotModel, data: pin.Data, T: Array, q0: Array, starts: int = 6, seed: int = 0) -> bool:
    """Can the TCP get to ``T`` at all (the joint limits only; turned by π about its axis counts)?

    Asked once when a move stalls: a stall short of an unreachable target is ``unreachable``,
    not a collision, whatever the arm brushed on its way.
    """
    rng = np.random.default_rng(seed)
    flipped = T.copy()
    flipped[:3, :2] = -flipped[:3, :2]
    for q in [q0, robot.home, *(robot.random_configuration(rng) for _ in range(starts))]:
        if solve_tcp(robot, data, q, T) is not None or solve_tcp(robot, data, q, flipped) is not None:
            return True
    return False
