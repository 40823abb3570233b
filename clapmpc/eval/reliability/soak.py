"""A random-target soak of the fine stage: what must never happen, counted.

:func:`soak` drives one :class:`~clapmpc.fine.stage.FineStage` kinematically (each command fed back
as the measured state, no physics) through ``targets`` random intents among obstacles (default: a
table slab with its top at z = 0 and a few random boxes above it, see :func:`soak_scene`):

* Cartesian REACH targets in and around the workspace: up to 25 cm and 0.4 rad an axis from the
  TCP, poses of random configurations moved by up to 5 cm, points anywhere in a box around the arm
  (some beyond its reach or outside the workspace), and points inside the obstacles; a fifth of
  them with a random valid gripper width;
* joint-space targets (``Intent.q_target``): up to 0.7 rad a joint from the arm, or random
  configurations with the TCP below the table top (a straight joint-space path there drives the
  hand through the table);
* a few invalid intents (a NaN pose or joint, a gripper width of −1 m, 5 m or 1e300 m, a joint past
  its limit), which must be refused.

Each intent runs until its status leaves ``tracking``/``infeasible`` (it has a short timeout).
Counted: joint-limit violations (ticks whose command leaves the position limits or exceeds the
velocity limits), non-finite commands, the deepest penetration into the true obstacles
(``CollisionModel(robot, obstacles, self_collision=False).distances`` every ``check_every`` ticks,
the minimum over the robot's links; negative = penetration), the final statuses, refused intents
(a :class:`~clapmpc.errors.TargetError` from ``set_intent``: an unreachable or invalid target) and
failures (any other exception, with its message). Run it as
``python -m clapmpc.eval.reliability.soak --robot panda --backend pinocchio --targets 2000``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pinocchio as pin
from scipy.spatial.transform import Rotation

from clapmpc.errors import TargetError
from clapmpc.fine.collision import CollisionModel
from clapmpc.fine.obstacles import Obstacle
from clapmpc.fine.stage import Command, FineConfig, FineStage, RobotState, Status
from clapmpc.geometry.se3 import rz
from clapmpc.intent import Intent, Primitive
from clapmpc.robot.model import RobotModel

TABLE = ("table", (1.6, 1.4, 0.04), (0.45, 0.0, -0.02))  # (name, size [m], centre [m]): its top at z = 0
TOP_DOWN = np.diag([1.0, -1.0, -1.0])  # the TCP's z axis pointing down
BOX_CLEARANCE = 0.03  # [m] random boxes keep at least this far from the arm at its start
RUNNING = (Status.TRACKING, Status.INFEASIBLE)


@dataclass(frozen=True)
class SoakTarget:
    """One random intent and what kind it is (``cartesian``, ``joint`` or ``invalid``)."""

    kind: str
    intent: Intent


def soak_scene(robot: RobotModel, rng: np.random.Generator, boxes: int = 3) -> list[Obstacle]:
    """The table slab of :data:`TABLE` and ``boxes`` random boxes (4–15 cm) above it, clear of the arm at home."""
    table = Obstacle.box(*TABLE)
    out = [table]
    q_home = robot.full_q(robot.home)
    while len(out) < boxes + 1:
        size = tuple(rng.uniform(0.04, 0.15, 3).tolist())
        centre = (rng.uniform(0.25, 0.75), rng.uniform(-0.5, 0.5), rng.uniform(0.02, 0.5))
        box = Obstacle.box(f"box{len(out)}", size, centre)
        clear = CollisionModel(robot, [box], self_collision=False).distances(q_home).min()
        if clear > BOX_CLEARANCE:
            out.append(box)
    return out


def _rotation(rng: np.random.Generator) -> np.ndarray:
    """Top-down with a random yaw and up to 30° of tilt, or (one time in three) any rotation."""
    if rng.random() < 1 / 3:
        return np.asarray(Rotation.random(random_state=rng).as_matrix())
    heading = rng.uniform(0.0, 2 * np.pi)
    tilt = pin.exp3(rng.uniform(0.0, np.deg2rad(30.0)) * np.array([np.cos(heading), np.sin(heading), 0.0]))
    return np.asarray(tilt) @ rz(rng.uniform(-np.pi, np.pi)) @ TOP_DOWN


def _cartesian(robot: RobotModel, rng: np.random.Generator, obstacles: Sequence[Obstacle], q_now: np.ndarray) -> Intent:
    T = np.eye(4)
    pick = rng.random()
    if pick < 0.4:  # near the TCP: up to 25 cm and 0.4 rad about each axis away
        T = robot.tcp_pose(q_now).copy()
        T[:3, 3] += rng.uniform(-0.25, 0.25, 3)
        T[:3, :3] = np.asarray(pin.exp3(rng.uniform(-0.4, 0.4, 3))) @ T[:3, :3]
    elif pick < 0.6:  # near a reachable pose
        T = robot.tcp_pose(robot.random_configuration(rng)).copy()
        T[:3, 3] += rng.uniform(-0.05, 0.05, 3)
    elif pick < 0.8:  # anywhere around the arm
        T[:3, :3] = _rotation(rng)
        T[:3, 3] = rng.uniform((-0.6, -0.9, -0.3), (1.1, 0.9, 1.2))
    else:  # inside an obstacle
        box = obstacles[int(rng.integers(len(obstacles)))]
        T[:3, :3] = _rotation(rng)
        T[:3, 3] = box.T_world_obstacle[:3, 3] + rng.uniform(-0.5, 0.5, 3) * np.asarray(box.size)
    width = None
    if robot.spec.gripper is not None and rng.random() < 0.2:
        g = robot.spec.gripper
        width = float(rng.uniform(min(g.closed_width, g.open_width), max(g.closed_width, g.open_width)))
    return Intent(Primitive.REACH, T, gripper_width=width, step_text="soak: cartesian")


def _joint(robot: RobotModel, rng: np.random.Generator, q_now: np.ndarray) -> Intent:
    if rng.random() < 0.5:  # near the arm: up to 0.7 rad a joint
        q = np.clip(q_now + rng.uniform(-0.7, 0.7, robot.dof), robot.lower, robot.upper)
    else:  # with the TCP below the table top, if a few tries find one
        q = robot.random_configuration(rng)
        for _ in range(50):
            if robot.tcp_pose(q)[2, 3] < -0.02:
                break
            q = robot.random_configuration(rng)
    return Intent(Primitive.REACH, robot.tcp_pose(q), step_text="soak: joint", q_target=tuple(q.tolist()))


def _invalid(robot: RobotModel, rng: np.random.Generator) -> Intent:
    T = robot.tcp_pose(robot.home).copy()
    q = robot.home.copy()
    pick = int(rng.integers(6))
    if pick == 0:
        T[int(rng.integers(3)), 3] = np.nan
    elif pick in (1, 2, 3):
        return Intent(Primitive.REACH, T, gripper_width=(-1.0, 5.0, 1e300)[pick - 1], step_text="soak: invalid")
    elif pick == 4:
        q[int(rng.integers(robot.dof))] = np.inf
    else:
        i = int(rng.integers(robot.dof))
        q[i] = robot.upper[i] + 0.5
    q_target = tuple(q.tolist()) if pick >= 4 else None
    return Intent(Primitive.REACH, T, step_text="soak: invalid", q_target=q_target)


def random_target(
    robot: RobotModel, rng: np.random.Generator, obstacles: Sequence[Obstacle], q_now: np.ndarray, timeout: float
) -> SoakTarget:
    """A random intent from the arm at ``q_now`` [rad]: 55 % Cartesian, 40 % joint, 5 % invalid; ``timeout`` [s]."""
    pick = rng.random()
    if pick < 0.55:
        target = SoakTarget("cartesian", _cartesian(robot, rng, obstacles, q_now))
    elif pick < 0.95:
        target = SoakTarget("joint", _joint(robot, rng, q_now))
    else:
        target = SoakTarget("invalid", _invalid(robot, rng))
    return SoakTarget(target.kind, replace(target.intent, timeout=timeout))


class _Tally:
    """What the soak counts (see the module docstring)."""

    def __init__(self, robot: RobotModel, obstacles: Sequence[Obstacle]):
        self.robot = robot
        self._lower, self._upper = robot.lower - 1e-9, robot.upper + 1e-9
        self._speed = robot.velocity_limits * (1 + 1e-6)
        self._acceleration = robot.acceleration_limits * (1 + 1e-6)
        self.braking = 0  # ticks with status infeasible (braking)
        self.hard_stops = 0  # ticks whose velocity change exceeds the acceleration limits (an emergency stop)
        self.checker = CollisionModel(robot, obstacles, self_collision=False)
        self.statuses: Counter[str] = Counter()  # "<kind> <status>"
        self.kinds: Counter[str] = Counter()
        self.failures: list[dict[str, Any]] = []
        self.violations: list[dict[str, Any]] = []  # the first few joint-limit violations
        self.refused = self.invalid_accepted = self.limit_violations = self.non_finite = self.ticks = 0
        self.min_distance = float("inf")
        self.worst: dict[str, Any] = {}

    def command(self, cmd: Command, dq_before: np.ndarray, dt: float) -> bool:
        """Count one command; False if it is not finite (it cannot be fed back)."""
        self.ticks += 1
        q, dq, width = cmd.q, cmd.dq, cmd.gripper_width
        self.braking += cmd.status is Status.INFEASIBLE
        if not (np.isfinite(q).all() and np.isfinite(dq).all() and (width is None or math.isfinite(width))):
            self.non_finite += 1
            return False
        if (q < self._lower).any() or (q > self._upper).any() or (np.abs(dq) > self._speed).any():
            self.limit_violations += 1
            if len(self.violations) < 10:
                over = np.abs(dq) / self._speed
                self.violations.append({"tick": self.ticks, "q": q.tolist(), "speed_ratio": float(over.max())})
        self.hard_stops += bool((np.abs(dq - dq_before) > self._acceleration * dt).any())
        return True

    def distance(self, q: np.ndarray, width: float | None, index: int, kind: str) -> None:
        d = self.checker.distances(self.robot.full_q(q, width))
        k = int(np.argmin(d))
        if d[k] < self.min_distance:
            self.min_distance = float(d[k])
            self.worst = {"target": index, "kind": kind, "pair": list(self.checker.pair_names[k])}

    def failure(self, index: int, kind: str, error: Exception) -> None:
        self.failures.append({"target": index, "kind": kind, "error": f"{type(error).__name__}: {error}"})


def _run_target(stage: FineStage, target: SoakTarget, index: int, tally: _Tally, check_every: int) -> None:
    """One intent, from where the last one left the arm, until it stops running (or twice its timeout)."""
    tally.kinds[target.kind] += 1
    try:
        stage.set_intent(target.intent)
    except TargetError:
        tally.refused += 1
        return
    except Exception as error:  # every other exception is what the soak looks for
        tally.failure(index, target.kind, error)
        return
    if target.kind == "invalid":
        tally.invalid_accepted += 1
    max_ticks = int(2 * target.intent.timeout / stage.dt) + 1
    q, dq = stage.q.copy(), stage.dq.copy()
    width: float | None = stage.gripper
    for tick in range(max_ticks):
        try:
            cmd = stage.step(RobotState(q, dq, width))
        except Exception as error:  # every other exception is what the soak looks for
            tally.failure(index, target.kind, error)
            stage.reset(q, width)
            return
        if not tally.command(cmd, dq, stage.dt):
            tally.failure(index, target.kind, ValueError(f"non-finite command at tick {tick}"))
            stage.reset(q, width)
            return
        q, dq, width = cmd.q, cmd.dq, cmd.gripper_width
        if tick % check_every == 0:
            tally.distance(q, width, index, target.kind)
        if cmd.status not in RUNNING:
            break
    tally.distance(q, width, index, target.kind)
    late = stage.status is Status.BLOCKED and stage.elapsed > target.intent.timeout
    tally.statuses[f"{target.kind} {stage.status.value}{' (timeout)' if late else ''}"] += 1


def soak(
    robot_name: str,
    backend: str,
    targets: int,
    seed: int,
    scene_obstacles: Sequence[Obstacle] | None = None,
    timeout: float = 1.5,
    dt: float = 0.002,
    check_every: int = 5,
) -> dict[str, Any]:
    """Drive a fine stage through ``targets`` random intents; return the counts (see the module docstring).

    Args:
        robot_name: a robot name (``panda``, ``ur5``…).
        backend: the IK backend (``pinocchio``, ``mink``, ``placo``).
        targets: how many random intents.
        seed: seeds the scene and the intents.
        scene_obstacles: the obstacles; default :func:`soak_scene` (the table and three boxes).
        timeout: each intent's timeout [s].
        dt: the control period [s].
        check_every: ticks between two penetration checks (each intent's last tick is checked too).

    Returns:
        ``robot``, ``backend``, ``seed``, ``targets``; ``kinds`` and ``statuses`` (counts; a status is
        ``"<kind> <status>"``, ``(timeout)`` added to a blocked one past its timeout);
        ``refused`` (TargetError), ``invalid_accepted`` (invalid intents not refused);
        ``failures`` (list of ``{target, kind, error}``) and ``failure_count``;
        ``joint_limit_violations`` (ticks; ``violations``: the first ten) and
        ``non_finite_commands`` (ticks); ``braking_ticks`` (status ``infeasible``) and
        ``acceleration_exceeded_ticks`` (a velocity change past the acceleration limits: an
        emergency stop at an obstacle, or the position-limit bound near a joint limit);
        ``min_distance`` [m] (negative: penetration), ``penetration`` [m] (≥ 0) and ``worst``
        (where it was); ``ticks`` and ``seconds`` (wall time).
    """
    robot = RobotModel.from_name(robot_name)
    rng = np.random.default_rng(seed)
    obstacles = list(scene_obstacles) if scene_obstacles is not None else soak_scene(robot, rng)
    stage = FineStage(robot, obstacles, FineConfig(backend=backend), dt=dt)
    tally = _Tally(robot, obstacles)
    start = time.perf_counter()
    for index in range(targets):
        target = random_target(robot, rng, obstacles, stage.q, timeout)
        _run_target(stage, target, index, tally, check_every)
    return {
        "robot": robot_name,
        "backend": backend,
        "seed": seed,
        "targets": targets,
        "kinds": dict(tally.kinds),
        "statuses": dict(tally.statuses),
        "refused": tally.refused,
        "invalid_accepted": tally.invalid_accepted,
        "failures": tally.failures,
        "failure_count": len(tally.failures),
        "joint_limit_violations": tally.limit_violations,
        "violations": tally.violations,
        "non_finite_commands": tally.non_finite,
        "braking_ticks": tally.braking,
        "acceleration_exceeded_ticks": tally.hard_stops,
        "min_distance": tally.min_distance,
        "penetration": max(0.0, -tally.min_distance),
        "worst": tally.worst,
        "ticks": tally.ticks,
        "seconds": time.perf_counter() - start,
    }


def main(argv: Sequence[str] | None = None) -> None:
    """Run :func:`soak` per backend and print one JSON line each."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="panda")
    parser.add_argument("--backend", action="append", help="repeatable; default: pinocchio, mink, placo")
    parser.add_argument("--targets", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timeout", type=float, default=1.5, help="each intent's timeout [s]")
    args = parser.parse_args(argv)
    for backend in args.backend or ["pinocchio", "mink", "placo"]:
        result = soak(args.robot, backend, args.targets, args.seed, timeout=args.timeout)
        result["failures"] = result["failures"][:20]
        print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
