"""Demo motions in MuJoCo for one robot.

* :func:`run_motion`: a joint-space tour, ruckig references tracked by the position actuators;
* :func:`run_pick_and_place`: the fine stage (QP IK with collision avoidance) picks a cube
  from the table, lifts it over a wall, and places it on the other side.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from rich.console import Console
from rich.table import Table

from clapmpc.fine.collision import CollisionModel
from clapmpc.fine.obstacles import Obstacle, add_to_mjspec
from clapmpc.fine.reference import JointReference
from clapmpc.fine.stage import FineStage, RobotState, Status
from clapmpc.geometry.se3 import TCP_DOWN
from clapmpc.intent import Intent, Primitive
from clapmpc.robot.check import results_json, run_checks
from clapmpc.robot.model import RobotModel
from clapmpc.robot.mujoco_robot import MujocoRobot
from clapmpc.sim.render import FrameRenderer, write_video
from clapmpc.sim.robot_scene import OVERVIEW_CAMERA, robot_on_floor

VIDEO_FPS = 25
CUBE = 0.04  # [m] edge of the cube


@dataclass(frozen=True)
class MotionResult:
    """How well the simulated arm followed the reference."""

    robot: str
    waypoints: int
    sim_seconds: float
    max_tracking_error: float  # [rad], simulated joints vs the reference
    final_error: float  # [rad], simulated joints vs the last waypoint
    within_limits: bool
    video: str | None


def waypoints_around_home(robot: RobotModel, count: int, seed: int = 0) -> list[np.ndarray]:
    """Configurations reached from home by moving each joint up to 40 % of its range."""
    rng = np.random.default_rng(seed)
    span = robot.upper - robot.lower
    lo, hi = robot.lower + 0.05 * span, robot.upper - 0.05 * span
    out = [
        np.clip(robot.home + rng.uniform(-0.2, 0.2, robot.dof) * np.minimum(span, 2 * np.pi), lo, hi)
        for _ in range(count)
    ]
    return [*out, robot.home.copy()]


class _Recorder:
    def __init__(self, sim: MujocoRobot, video: str | Path | None):
        self.video = video
        self.renderer = FrameRenderer(sim.model) if video is not None else None
        self.every = max(1, round(1.0 / (VIDEO_FPS * sim.model.opt.timestep)))
        self.frames: list[np.ndarray] = []
        self.steps = 0

    def tick(self, data: mujoco.MjData) -> None:
        if self.renderer is not None and self.steps % self.every == 0:
            self.frames.append(self.renderer.render(data, OVERVIEW_CAMERA))
        self.steps += 1

    def close(self) -> str | None:
        if self.renderer is None or self.video is None:
            return None
        self.renderer.close()
        return str(write_video(self.frames, self.video, VIDEO_FPS))


def run_motion(robot: RobotModel, waypoints: list[np.ndarray], video: str | Path | None = None) -> MotionResult:
    """Track ``waypoints`` in turn, each reached at rest, through the MuJoCo actuators."""
    sim = MujocoRobot(robot, robot_on_floor(robot) if video is not None else None)
    sim.set_state(robot.home)
    dt = sim.model.opt.timestep
    ref = JointReference(
        robot.velocity_limits, robot.acceleration_limits, robot.jerk_limits, dt, robot.lower, robot.upper
    )
    ref.reset(robot.home)
    rec = _Recorder(sim, video)
    worst, inside = 0.0, True
    for target in waypoints:
        ref.set_target(target)
        settle = 0
        while settle < int(0.3 / dt):  # hold the target 0.3 s once the reference has arrived
            q_ref, dq_ref = ref.step()
            sim.command_arm(q_ref, dq_ref)
            mujoco.mj_step(sim.model, sim.data)
            q = sim.q_arm
            worst = max(worst, float(np.abs(q - q_ref).max()))
            inside &= bool(np.all(q >= robot.lower - 1e-3) and np.all(q <= robot.upper + 1e-3))
            settle += ref.finished
            rec.tick(sim.data)
    final = float(np.abs(sim.q_arm - waypoints[-1]).max())
    return MotionResult(robot.name, len(waypoints), rec.steps * dt, worst, final, inside, rec.close())


@dataclass(frozen=True)
class PickPlaceResult:
    """Outcome of the fine-stage pick-and-place."""

    robot: str
    success: bool  # the cube ended within 2 cm of the place target, on the table
    statuses: list[str]  # final status of each intent
    cube_error: float  # [m] cube position vs the place target
    sim_seconds: float
    min_wall_distance: float  # [m] closest approach of the robot to the wall (coal)
    video: str | None


def _pick_scene(robot: RobotModel, pick: np.ndarray, wall: Obstacle) -> mujoco.MjModel:
    spec = robot.mjspec.copy()
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.1], rgba=[0.85, 0.8, 0.7, 1])
    spec.worldbody.add_light(pos=[0, 0, 3], dir=[0, 0, -1])
    add_to_mjspec(spec, [wall])
    cube = spec.worldbody.add_body(name="cube", pos=[pick[0], pick[1], CUBE / 2])
    cube.add_freejoint()
    cube.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[CUBE / 2] * 3,
        rgba=[0.8, 0.1, 0.1, 1],
        mass=0.05,
        friction=[1.5, 0.01, 0.001],
        condim=4,
    )
    tmp = robot_on_floor(robot)  # reuse the overview camera placement
    cam = tmp.camera(OVERVIEW_CAMERA)
    spec.worldbody.add_camera(name=OVERVIEW_CAMERA, pos=cam.pos, quat=cam.quat, fovy=45)
    return spec.compile()


def run_pick_and_place(robot: RobotModel, video: str | Path | None = None) -> PickPlaceResult:
    """Pick a cube, carry it over a wall, place it: three intents through the fine stage."""
    reach = np.linalg.norm(robot.tcp_pose(robot.home)[:2, 3])
    radius = float(np.clip(reach, 0.35, 0.55))
    pick = np.array([radius, 0.15, CUBE / 2])
    place = np.array([radius, -0.15, CUBE / 2])
    wall = Obstacle.box("wall", (0.25, 0.02, 0.06), (radius, 0.0, 0.03))
    table = Obstacle.box("table", (2.0, 2.0, 0.04), (0.0, 0.0, -0.02))
    model = _pick_scene(robot, pick, wall)
    sim = MujocoRobot(robot, model)
    sim.set_state(robot.home)
    dt = model.opt.timestep
    cube_obstacle = Obstacle.box("cube", (CUBE,) * 3, tuple(pick))
    stage = FineStage(robot, [table, wall, cube_obstacle], dt=dt)
    stage.reset(robot.home)
    assert robot.spec.gripper is not None
    g = robot.spec.gripper
    closed = max(min(g.closed_width, g.open_width), 0.0)
    T_pick, T_place = np.eye(4), np.eye(4)
    T_pick[:3, :3] = T_place[:3, :3] = TCP_DOWN
    T_pick[:3, 3], T_place[:3, 3] = pick, place + np.array([0.0, 0.0, 0.005])
    intents = [
        Intent(Primitive.GRASP, T_pick, gripper_width=closed, allowed_contacts=("cube",), step_text="grasp the cube"),
        Intent(
            Primitive.PLACE,
            T_place,
            gripper_width=g.open_width,
            allowed_contacts=("cube",),
            step_text="place it behind the wall",
        ),
    ]
    rec = _Recorder(sim, video)
    probe = _wall_probe(robot, wall)
    cube_body = model.body("cube").id
    statuses, min_wall = [], np.inf
    for intent in intents:
        stage.set_intent(intent)
        for _ in range(int(intent.timeout / dt)):
            cmd = stage.step(RobotState(sim.q_arm, None, sim.gripper_width))
            sim.command_arm(cmd.q, cmd.dq)
            if cmd.gripper_width is not None:
                sim.command_gripper(cmd.gripper_width)
            mujoco.mj_step(model, sim.data)
            T_cube = np.eye(4)
            T_cube[:3, :3] = sim.data.xmat[cube_body].reshape(3, 3)
            T_cube[:3, 3] = sim.data.xpos[cube_body]
            stage.move_obstacle("cube", T_cube)  # the cube travels with the gripper
            if rec.steps % 10 == 0:
                min_wall = min(min_wall, probe(sim.q_arm))
            rec.tick(sim.data)
            if cmd.status not in (Status.TRACKING, Status.INFEASIBLE):
                break
        statuses.append(stage.status.value)
    for _ in range(int(0.5 / dt)):  # let the cube settle
        mujoco.mj_step(model, sim.data)
        rec.tick(sim.data)
    cube_pos = sim.data.xpos[cube_body].copy()
    error = float(np.linalg.norm(cube_pos[:2] - place[:2]))
    success = error < 0.02 and abs(cube_pos[2] - CUBE / 2) < 0.01 and all(s == "reached" for s in statuses)
    return PickPlaceResult(robot.name, bool(success), statuses, error, rec.steps * dt, float(min_wall), rec.close())


def _wall_probe(robot: RobotModel, wall: Obstacle):  # type: ignore[no-untyped-def]
    cm = CollisionModel(robot, [wall], influence_distance=1.0, safety_distance=0.0, self_collision=False)
    return lambda q: float(cm.distances(robot.full_q(q)).min())


def _oracle_tasks(out: Path, robots: list[str], video: bool, console: Console) -> dict[str, Any]:
    """One oracle episode of every task family, per robot (a video of the first family)."""
    from clapmpc.eval.episode import run_episode
    from clapmpc.eval.planners import planner_factory
    from clapmpc.sim.task_spec import available_families, find_family

    table = Table("task", "level", *robots, title="oracle + fine stage, one episode per family and robot")
    results: dict[str, Any] = {}
    models = {name: RobotModel.from_name(name) for name in robots}
    oracle = {name: planner_factory("oracle", "", model) for name, model in models.items()}
    for k, task in enumerate(sorted(available_families())):
        family = find_family(task)
        level = family.levels()[0]
        cells = []
        for name, model in models.items():
            clip = out / f"{name}_{task}.mp4" if video and k == 0 else None
            res = run_episode(family, model, family.variations_of(level)[0], 0, oracle[name], video=clip)
            results.setdefault(task, {})[name] = res.to_json()
            cells.append("success" if res.success else f"[red]{res.failure}[/red]")
        table.add_row(task, level, *cells)
    console.print(table)
    return results


def run_robot_demo(out: Path, robots: list[str], video: bool = True, console: Console | None = None) -> dict[str, Any]:
    """For each robot: the checks, a joint-space tour, and a fine-stage pick-and-place over a wall.

    Writes ``summary.json`` (and one video per robot and motion) in ``out``.
    """
    console = console or Console()
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {"robots": {}, "passed": True}
    table = Table(
        "robot",
        "checks",
        "tour: max tracking [rad]",
        "pick-place",
        "cube error [mm]",
        "closest to wall [mm]",
        "videos",
        title="clapmpc demo",
    )
    for name in robots:
        t0 = time.perf_counter()
        robot = RobotModel.from_name(name)
        results = run_checks(robot)
        motion = run_motion(robot, waypoints_around_home(robot, 3), out / f"{name}_tour.mp4" if video else None)
        pick = run_pick_and_place(robot, out / f"{name}_pick_place.mp4" if video else None)
        passed = all(r.passed for r in results) and motion.within_limits and pick.success
        summary["robots"][name] = {
            "checks": results_json(robot, results),
            "tour": asdict(motion),
            "pick_and_place": asdict(pick),
            "wall_seconds": time.perf_counter() - t0,
        }
        summary["passed"] &= passed
        n_ok = sum(r.passed for r in results)
        videos = ", ".join(v for v in (motion.video, pick.video) if v) or "-"
        table.add_row(
            name,
            f"{n_ok}/{len(results)}",
            f"{motion.max_tracking_error:.4f}",
            "success" if pick.success else f"failed ({', '.join(pick.statuses)})",
            f"{pick.cube_error * 1e3:.1f}",
            f"{pick.min_wall_distance * 1e3:.1f}",
            videos,
        )
    console.print(table)
    summary["tasks"] = _oracle_tasks(out, robots, video, console)
    path = out / "summary.json"
    path.write_text(json.dumps(summary, indent=2))
    console.print(f"summary: {path}")
    return summary
