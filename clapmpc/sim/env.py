"""The task environment: a task instance in MuJoCo, stepped at control rate.

``TaskEnv`` owns the simulation. It applies joint targets and a gripper width, renders camera
observations on request, evaluates the success predicate, and exposes privileged state (object
poses, joint positions) that only the oracle and the success check may use.
"""

from __future__ import annotations

import mujoco
import numpy as np

from clapmpc.errors import TaskSpecError
from clapmpc.fine.obstacles import Obstacle
from clapmpc.observation import Observation
from clapmpc.robot.model import RobotModel
from clapmpc.robot.mujoco_model import WRIST_CAMERA
from clapmpc.robot.mujoco_robot import MujocoRobot
from clapmpc.sim.cameras import render_cameras
from clapmpc.sim.scene import TABLE_CENTER_X, TABLE_SIZE
from clapmpc.sim.task import TaskInstance, instantiate
from clapmpc.sim.task_spec import TaskFamily, parse_predicate

LIFT_MARGIN = 0.005  # [m]
WRIST_RESOLUTION = (64, 64)  # (height, width) of the wrist camera's images
ENTITY_PREFIXES = ("obj/", "container/", "button/", "cabinet/")


class TaskEnv:
    """One task instance in MuJoCo (see the module docstring)."""

    def __init__(self, family: TaskFamily, robot: RobotModel, variation: int, seed: int):
        self.task: TaskInstance = instantiate(family, robot, variation, seed)
        self.robot = robot
        self.model = self.task.scene.model
        self.sim = MujocoRobot(robot, self.model)
        self.dt = float(self.model.opt.timestep)
        self._terms = parse_predicate(family.success, family.entity_names())
        self._pressed: set[str] = set()
        self.time = 0.0
        self.reset()
        if self.success():  # the load-time check judges this from the spec; the built scene has the last word
            raise TaskSpecError(
                f"{family.success!r} already holds at reset (variation {variation}, seed {seed}): nothing to do",
                file=family.spec_path,
                field="success",
            )

    # -- lifecycle ------------------------------------------------------------------------
    def reset(self) -> None:
        mujoco.mj_resetData(self.model, self.sim.data)
        data = self.sim.data
        data.qpos[:] = self.model.qpos0
        for joint, value in self.task.scene.initial_qpos.items():
            data.qpos[self._qadr(joint)] = value
        data.qpos[self.robot.arm.mj_qpos] = self.robot.home
        data.ctrl[self.sim.arm_act] = self.robot.home
        if self.robot.gripper is not None and self.robot.spec.gripper is not None:
            data.qpos[self.robot.gripper.mj_qpos] = self.robot.gripper_joint_values(self.robot.spec.gripper.open_width)
            self.sim.command_gripper(self.robot.spec.gripper.open_width)
        mujoco.mj_forward(self.model, data)
        self._pressed.clear()
        self.time = 0.0
        self.initial_z = {name: self.object_pose(name)[2, 3] for name in self.task.scene.objects}

    def step(self, q: np.ndarray, dq: np.ndarray | None, gripper: float | None) -> None:
        """Apply joint targets (with velocity feed-forward) and a gripper width; advance one tick."""
        self.sim.command_arm(q, dq)
        if gripper is not None and self.robot.gripper is not None:
            self.sim.command_gripper(gripper)
        mujoco.mj_step(self.model, self.sim.data)
        self.time += self.dt
        for name, b in self.task.scene.buttons.items():
            if self.sim.data.qpos[self._qadr(f"button/{name}")] < -0.6 * b.travel:
                self._pressed.add(name)

    # -- state ----------------------------------------------------------------------------
    def _qadr(self, joint: str) -> int:
        return int(self.model.jnt_qposadr[self.model.joint(joint).id])

    def object_pose(self, name: str) -> np.ndarray:
        """World pose of an object (privileged)."""
        body = self.model.body(f"obj/{name}").id
        T = np.eye(4)
        T[:3, :3] = self.sim.data.xmat[body].reshape(3, 3)
        T[:3, 3] = self.sim.data.xpos[body]
        return T

    def gripper_width(self) -> float:
        return self.sim.gripper_width if self.robot.gripper is not None else 0.0

    def observe(self, cameras: bool = False, wrist: bool = False) -> Observation:
        """Proprioception and the instruction; the fixed cameras and the wrist camera when asked (and present)."""
        obs = Observation(
            self.sim.q_arm,
            self.sim.data.qvel[self.robot.arm.mj_dof].copy(),
            self.gripper_width(),
            self.task.instruction,
        )
        if cameras:
            obs.cameras = render_cameras(self.model, self.sim.data, self.task.scene.cameras)
        if wrist and self.has_wrist_camera:
            view = render_cameras(self.model, self.sim.data, (WRIST_CAMERA,), WRIST_RESOLUTION)
            obs.wrist = view[WRIST_CAMERA]
        return obs

    @property
    def has_wrist_camera(self) -> bool:
        return self.robot.spec.wrist_camera is not None

    def entity_key(self, name: str) -> str:
        """The scene prefix of a task entity: ``obj/item``, ``container/bin``, ``button/b``, ``cabinet/c``."""
        scene = self.task.scene
        for prefix, names in (
            ("obj", scene.objects),
            ("container", scene.containers),
            ("button", scene.buttons),
            ("cabinet", scene.cabinets),
        ):
            if name in names:
                return f"{prefix}/{name}"
        return ""

    def segments(self) -> dict[str, list[int]]:
        """Geom ids (the segmentation values) of each entity, of the table and of the robot."""
        m = self.model
        out: dict[str, list[int]] = {}
        for g in range(m.ngeom):
            name = m.geom(g).name
            if name.startswith(ENTITY_PREFIXES):
                key = "/".join(name.split("/")[:2])
            elif name in ("table", "floor"):
                key = name
            elif m.geom_bodyid[g] != 0 and not m.body(m.geom_bodyid[g]).name.startswith(ENTITY_PREFIXES):
                key = "robot"  # every other body is the robot's
            else:
                continue
            out.setdefault(key, []).append(g)
        return out

    def obstacles(self) -> list[Obstacle]:
        """The scene as collision obstacles for the fine stage (world frame), current poses."""
        sx, sy = TABLE_SIZE
        out = [Obstacle.box("table", (sx, sy, 0.04), (TABLE_CENTER_X, 0.0, -0.02))]
        m = self.model
        for g in range(m.ngeom):
            name = m.geom(g).name
            if not name or m.geom_contype[g] == 0 or name in ("table", "floor"):
                continue
            if not name.startswith(ENTITY_PREFIXES):
                continue
            out.append(self._geom_obstacle(g))
        return out

    def moving_obstacles(self) -> list[str]:
        """Obstacles that can move: free objects, drawers and doors (their poses need refreshing)."""
        return [
            o.name for o in self.obstacles() if o.name.startswith("obj/") or "/drawer" in o.name or "/door/" in o.name
        ]

    def obstacle_pose(self, name: str) -> np.ndarray:
        g = self.model.geom(name).id
        T = np.eye(4)
        T[:3, :3] = self.sim.data.geom_xmat[g].reshape(3, 3)
        T[:3, 3] = self.sim.data.geom_xpos[g]
        return T

    def _geom_obstacle(self, g: int) -> Obstacle:
        m = self.model
        name = m.geom(g).name
        T = self.obstacle_pose(name)
        size = m.geom_size[g]
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            return Obstacle(name, "box", tuple(2 * size[:3]), T)
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER:
            return Obstacle(name, "cylinder", (float(size[0]), float(2 * size[1])), T)
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:  # a handle bar: as a cylinder with its caps
            return Obstacle(name, "cylinder", (float(size[0]), float(2 * (size[1] + size[0]))), T)
        return Obstacle(name, "sphere", (float(m.geom_rbound[g]),), T)

    # -- success --------------------------------------------------------------------------
    def success(self) -> bool:
        return all(self._holds(fn, args) for fn, args in self._terms)

    def _holds(self, fn: str, args: tuple[str, ...]) -> bool:
        scene = self.task.scene
        if fn == "pressed":
            return args[0] in self._pressed
        if fn == "lifted":
            return bool(self.object_pose(args[0])[2, 3] - self.initial_z[args[0]] > float(args[1]))
        if fn in ("on", "inside"):
            a = self.object_pose(args[0])[:3, 3]
            half_a = scene.objects[args[0]].height / 2
            if fn == "on":
                b = self.object_pose(args[1])[:3, 3]
                ob = scene.objects[args[1]]
                half_b = ob.height / 2
                footprint = (ob.size[0] / 2 if ob.shape == "box" else ob.size[0]) + 0.01
                return bool(np.hypot(*(a[:2] - b[:2])) < footprint and abs(a[2] - half_a - (b[2] + half_b)) < 0.015)
            if args[1] in scene.cabinets:  # inside the (open) drawer the plan uses
                k = self._drawer_of(args[1])
                g = self.model.geom(f"cabinet/{args[1]}/drawer{k}/panel0").id  # its bottom
                bottom = self.sim.data.geom_xpos[g]
                d = scene.cabinets[args[1]].drawers[k]
                rel = a - bottom
                return bool(
                    abs(rel[0]) < d.depth / 2 - 0.01
                    and abs(rel[1]) < d.width / 2 - 0.01
                    and rel[2] - half_a < d.drawer_height
                )
            c = scene.containers[args[1]]
            rel = a[:2] - np.asarray(c.position)
            inner = (c.size[0] / 2 - 0.008, c.size[1] / 2 - 0.008) if c.kind == "bin" else (c.size[0], c.size[0])
            return bool(abs(rel[0]) < inner[0] and abs(rel[1]) < inner[1] and a[2] - half_a < c.size[2])
        if fn in ("joint_open", "joint_closed", "drawer_open", "drawer_closed"):
            fraction = self.joint_fraction(self.articulation(args[0]))
            return fraction >= float(args[1]) if fn.endswith("_open") else fraction <= float(args[1])
        raise AssertionError(fn)  # parse_predicate admits only the names above

    def _drawer_of(self, cabinet: str) -> int:
        step = next((s for s in self.task.plan if s.object == cabinet and "drawer" in s.primitive), None)
        return step.drawer if step is not None else 0

    def articulation(self, cabinet: str) -> str:
        """The joint of ``cabinet`` the task is about: its door, or the drawer its plan works."""
        if self.task.scene.cabinets[cabinet].door is not None:
            return f"cabinet/{cabinet}/door"
        return f"cabinet/{cabinet}/drawer{self._drawer_of(cabinet)}"

    def joint_fraction(self, joint: str) -> float:
        """Where a joint stands in its range: 0 at its lower limit (closed), 1 at its upper (fully open)."""
        j = self.model.joint(joint).id
        lo, hi = self.model.jnt_range[j]
        return float((self.sim.data.qpos[self.model.jnt_qposadr[j]] - lo) / (hi - lo))

    def drawer_fraction(self, cabinet: str, drawer: int) -> float:
        """How far a drawer is open, 0 (closed) to 1 (fully open)."""
        return self.joint_fraction(f"cabinet/{cabinet}/drawer{drawer}")


def make_env(family: TaskFamily, robot: RobotModel, variation: int, seed: int) -> TaskEnv:
    return TaskEnv(family, robot, variation, seed)
