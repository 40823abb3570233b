"""Does a robot fit the task suite? The task area, and ``clapmpc robot check --scene``.

The robot alone can pass ``robot check`` and still be useless here: fingers in the table at
home, a reach that ends short of the task area, a 5-joint arm that cannot hold the tool down
at a free yaw, a gripper whose links have no collision geometry. These checks put the robot
in the task scene (the table top z = 0, the families' placement boxes and cabinet fronts) and
say, per family, which physical limit stops it, in one line.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from clapmpc.errors import ConfigError
from clapmpc.geometry.se3 import TCP_DOWN, Array, rz
from clapmpc.robot.check import CheckResult
from clapmpc.robot.model import RobotModel
from clapmpc.robot.reach import Reacher, TaskArea, area_points
from clapmpc.sim.entities import BUTTON_BASE, ButtonSpec
from clapmpc.sim.env import make_env
from clapmpc.sim.hand_geometry import tool_face_radius
from clapmpc.sim.handle_geometry import FORWARD, MAX_SKEW
from clapmpc.sim.task_spec import TaskFamily, available_families, load_family

GRASPING = (
    "grasp",
    "place_on",
    "place_in",
    "lift",
    "pull_drawer",
    "pull_door",
)  # steps that close a gripper on something
WORK_HEIGHTS = (0.03, 0.20)  # [m] of the TCP above the table where objects are picked and placed


def families() -> list[TaskFamily]:
    return [load_family(path) for path in available_families().values()]


def task_area(fams: Iterable[TaskFamily] | None = None) -> TaskArea:
    """The union of the families' placement boxes, at the heights the tool works at."""
    fams = list(fams) if fams is not None else families()
    xs = [v for f in fams for v in f.placement.x]
    ys = [v for f in fams for v in f.placement.y]
    return TaskArea(x=(min(xs), max(xs)), y=(min(ys), max(ys)), z=WORK_HEIGHTS)


def needs_gripper(family: TaskFamily) -> bool:
    """Does the family's plan close a gripper on something?"""
    return any(step.primitive in GRASPING for step in family.plan)


def _tool_words(robot: RobotModel) -> str:
    return "a fixed-jaw tool" if robot.spec.tool_kind == "fixed_jaw" else "no tool but its flange"


def check_can_run(families: Iterable[TaskFamily], robot: RobotModel) -> None:
    """Refuse, in one line, tasks whose plan grasps on a robot without a gripper.

    Raises:
        ConfigError: naming the tasks and the robot's tool.
    """
    grasping = sorted(f.family for f in families if needs_gripper(f))
    if grasping and robot.spec.gripper is None:
        tool = _tool_words(robot)
        raise ConfigError(
            f"task{'s' if len(grasping) > 1 else ''} {', '.join(grasping)} need{'' if len(grasping) > 1 else 's'} a "
            f"gripper (the plan grasps); robot {robot.name!r} has {tool} (`clapmpc robot check {robot.name} --scene` "
            "lists what it can do)"
        )


def _handles(family: TaskFamily, robot: RobotModel) -> list[Array]:
    """Where the hand takes the cabinets' handles in the family's first scene: closed, and drawers pulled out."""
    env = make_env(family, robot, 0, 0)
    out = []
    for cabinet in family.cabinets:
        for i, d in enumerate(cabinet.drawers):
            handle = env.obstacle_pose(f"cabinet/{cabinet.name}/drawer{i}/handle")[:3, 3]
            out += [handle, handle - np.array([d.travel, 0.0, 0.0])]
        if cabinet.door is not None:
            out.append(env.obstacle_pose(f"cabinet/{cabinet.name}/door/handle")[:3, 3])
    return out


def family_targets(family: TaskFamily, robot: RobotModel) -> list[tuple[Array, list[Array]]]:
    """(point, TCP rotations) the family needs reached: the placement box's points (:func:`area_points`: corners,
    edge middles, centre, the point nearest the base; tool down), handles (facing)."""
    down = [rz(yaw) @ TCP_DOWN for yaw in (0.0, math.pi / 2, -math.pi / 2, math.pi)]
    facing = [rz(skew) @ FORWARD for skew in (0.0, -MAX_SKEW, MAX_SKEW)]
    pts: list[tuple[Array, list[Array]]] = []
    if family.objects or family.containers or family.buttons:
        p = family.placement
        base = np.asarray(robot.spec.base.xyz, dtype=float)
        pts += [(point, down) for point in area_points(p.x, p.y, WORK_HEIGHTS, base)]
    if family.cabinets:
        pts += [(h, facing) for h in _handles(family, robot)]
    return pts


def family_limit(robot: RobotModel, family: TaskFamily, reacher: Reacher) -> str | None:
    """One line naming what stops the robot doing ``family``, or None when nothing does."""
    if needs_gripper(family) and robot.spec.gripper is None:
        return (f"{family.family}: needs a gripper (its plan grasps); {robot.name} has {_tool_words(robot)} "
                "(`clapmpc robot import --gripper FILE` fits one in its place)")  # fmt: skip
    if any(step.primitive == "press" for step in family.plan):
        face, base = tool_face_radius(robot), BUTTON_BASE * ButtonSpec.radius
        if face > base:
            return (f"{family.family}: tool: its face reaches {100 * face:.1f} cm from the TCP's axis, wider than "
                    f"a button's base ({100 * base:.1f} cm): it meets the base before the button's stop")  # fmt: skip
    if robot.dof < 6:
        return (f"{family.family}: degrees of freedom: {robot.dof} arm joints cannot hold the tool at a free "
                "yaw and pointing down (6 needed)")  # fmt: skip
    targets = family_targets(family, robot)
    missed = [p for p, rotations in targets if reacher.reach(p, rotations) is None]
    if missed:
        at = np.asarray(robot.spec.base.xyz[:2], dtype=float)
        away = [float(np.linalg.norm(p[:2] - at)) for p in missed]
        typical = float(np.median([np.linalg.norm(p[:2] - at) for p, _ in targets]))
        k, word = (int(np.argmin(away)), "nearest") if min(away) < typical else (int(np.argmax(away)), "farthest")
        where = [round(float(v), 2) for v in missed[k]]
        return (f"{family.family}: reach: {len(missed)}/{len(targets)} of its poses are out of reach, the {word} at "
                f"{where} m ({away[k]:.2f} m from the base); `clapmpc robot place {robot.name} --tasks "
                f"{family.family}` proposes a base")  # fmt: skip
    return None


def scene_checks(robot: RobotModel, fams: list[TaskFamily] | None = None) -> tuple[list[CheckResult], list[str]]:
    """(check rows, one line per family the robot cannot do) of ``robot check --scene``."""
    fams = fams if fams is not None else families()
    reacher = Reacher(robot, starts=6)
    area = task_area(fams)
    rows = []
    clearance = reacher.table_clearance(robot.home)
    free = clearance >= 0.01 and reacher.free(robot.home)
    rows.append(CheckResult("scene_home_contact", clearance * 1000, 10.0, free, "mm",
                            "the moving links' lowest point above the table at home"))  # fmt: skip
    points = area.points(np.asarray(robot.spec.base.xyz, dtype=float))
    reached = reacher.reached(points)
    rows.append(CheckResult("scene_area", float(sum(reached)), float(len(points)), all(reached), "points",
                            f"task area x {list(area.x)} y {list(area.y)} z {list(area.z)} m (corners, edge "
                            "middles, centre, nearest the base), tool down"))  # fmt: skip
    rows += _gripper_rows(robot)
    limits = [line for f in fams if (line := family_limit(robot, f, reacher)) is not None]
    rows.append(CheckResult("scene_families", float(len(fams) - len(limits)), float(len(fams)), not limits, "families",
                            "families the robot can do (the lines below name each limit)"))  # fmt: skip
    return rows, limits


def _gripper_rows(robot: RobotModel) -> list[CheckResult]:
    spec = robot.spec.gripper
    if spec is None:
        return []
    links = {robot.urdf.joints[j].child for j in spec.joints}
    with_geometry = {robot.model.frames[o.parentFrame].name for o in robot.collision_model.geometryObjects}
    bare = sorted(links - with_geometry)
    revolute = robot.urdf.joints[spec.joints[0]].type != "prismatic"
    unit = "rad (a revolute jaw: the width is its angle)" if revolute else "m"
    return [
        CheckResult(
            "scene_gripper_geometry",
            float(len(bare)),
            0.0,
            not bare,
            "links",
            f"gripper links without collision geometry: {', '.join(bare)}" if bare else "every gripper link collides",
        ),
        CheckResult(
            "scene_gripper_width",
            spec.open_width,
            spec.closed_width,
            True,
            unit.split()[0],
            f"open {spec.open_width:g}, closed {spec.closed_width:g} {unit}",
        ),
    ]
