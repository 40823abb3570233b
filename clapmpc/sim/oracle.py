"""The oracle planner: the plan's intents, one key frame at a time, from privileged state.

It has the :class:`CoarsePlanner` interface of the learned planners (``reset``, ``plan``) and
keeps a short-term memory of the completed steps. Demonstrations are its intents executed by
the fine stage.
"""

from __future__ import annotations

import mujoco
import numpy as np

from clapmpc.intent import Intent, Primitive
from clapmpc.robot.model import RobotModel
from clapmpc.robot.mujoco_model import TCP_SITE
from clapmpc.sim.env import Observation, TaskEnv

DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # TCP z down, fingers along world y
FORWARD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # TCP z along +x, fingers vertical
LIFT_HEIGHT = 0.15  # [m]
MIN_TCP_HEIGHT = 0.022  # [m] keeps the fingertips off the table
PLACE_CLEARANCE = 0.012  # [m] released this far above the support
ROI_HALF = 0.08  # [m]


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class OraclePlanner:
    """Emits the task's plan as intents computed from the simulator's true state."""

    name = "oracle"

    def __init__(self, env: TaskEnv):
        self.env = env
        self.memory: list[str] = []  # completed step instructions
        self._next = 0
        self._tip = tip_below_tcp(env.robot)
        self._retracted = False

    def reset(self, instruction: str) -> None:
        self.memory, self._next, self._retracted = [], 0, False

    def plan(self, obs: Observation) -> Intent | None:
        """The next step's intent, or None once every step was issued."""
        task = self.env.task
        if self._next >= len(task.plan):
            return None
        previous = task.plan[self._next - 1] if self._next else None
        if previous is not None and "drawer" in previous.primitive and not self._retracted:
            # after working a drawer sideways, come back to the home pose before a top-down step
            self._retracted = True
            robot = self.env.robot
            return Intent(
                Primitive.REACH,
                robot.tcp_pose(robot.home),
                step_text="move back",
                q_target=tuple(robot.home.tolist()),
                metadata={"retract": True},
            )
        self._retracted = False
        if self._next:
            self.memory.append(task.step_texts[self._next - 1])
        step, text = task.plan[self._next], task.step_texts[self._next]
        self._next += 1
        intent: Intent = getattr(self, f"_{step.primitive}")(step.object, text)
        intent.metadata["referred"] = self.env.entity_key(step.object)  # what the step instruction names
        return intent

    def replan(self, obs: Observation) -> Intent | None:
        """The step that just failed, planned again from the current state."""
        if self._retracted:  # the retract itself failed: issue it again
            self._retracted = False
            return self.plan(obs)
        if self._next:
            self._next -= 1
            if self._next:
                self.memory.pop()  # plan() records the step before the current one again
        return self.plan(obs)

    # -- per primitive ------------------------------------------------------------------
    def _tcp(self) -> np.ndarray:
        return self.env.robot.tcp_pose(self.env.sim.q_arm, self.env.gripper_width())

    def _roi(self, center: np.ndarray) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        lo, hi = center - ROI_HALF, center + ROI_HALF
        return (float(lo[0]), float(lo[1]), float(lo[2])), (float(hi[0]), float(hi[1]), float(hi[2]))

    def _grasp(self, name: str, text: str) -> Intent:
        env = self.env
        obj = env.task.scene.objects[name]
        T_obj = env.object_pose(name)
        yaw = float(np.arctan2(T_obj[1, 0], T_obj[0, 0]))
        if obj.shape == "box" and obj.size[0] < obj.size[1] - 0.005:
            candidates = [yaw + np.pi / 2]  # close across the narrower side
        elif obj.shape == "box" and obj.size[1] < obj.size[0] - 0.005:
            candidates = [yaw]
        else:  # square footprint or round: either way round, pick the one that keeps the hand clear
            candidates = [yaw, yaw + np.pi / 2]
        yaw = min(candidates, key=lambda a: self._crowding(T_obj[:3, 3], a, name))
        T = np.eye(4)
        T[:3, :3] = _rz(yaw) @ DOWN
        T[:3, 3] = T_obj[:3, 3]
        T[2, 3] = max(T_obj[2, 3], MIN_TCP_HEIGHT)
        return Intent(
            Primitive.GRASP,
            T,
            gripper_width=0.0,
            step_text=text,
            allowed_contacts=(f"obj/{name}",),
            roi=self._roi(T_obj[:3, 3]),
            metadata={"object": name},
        )

    def _crowding(self, at: np.ndarray, yaw: float, name: str) -> float:
        """How much other entities lie along the hand's long (finger) axis at this yaw: lower is clearer."""
        axis = (_rz(yaw) @ DOWN)[:2, 1]
        scene = self.env.task.scene
        others = [np.asarray(o.position) for n, o in scene.objects.items() if n != name]
        others += [np.asarray(c.position) for c in scene.containers.values()]
        others += [np.asarray(b.position) for b in scene.buttons.values()]
        score = 0.0
        for p in others:
            d = p - at[:2]
            dist = float(np.linalg.norm(d))
            if 1e-6 < dist < 0.3:
                score = max(score, abs(float(axis @ d)) / dist / dist)
        return score

    def _held_offset_now(self, name: str) -> np.ndarray:
        return self.env.object_pose(name)[:3, 3] - self._tcp()[:3, 3]

    def _lift(self, name: str, text: str) -> Intent:
        T = self._tcp()
        T[2, 3] += LIFT_HEIGHT
        return Intent(Primitive.REACH, T, step_text=text, allowed_contacts=(f"obj/{name}",), metadata={"object": name})

    def _held(self) -> str:
        for step in reversed(self.env.task.plan[: self._next - 1]):
            if step.primitive == "grasp":
                return step.object
        return ""

    def _place_at(self, target_center: np.ndarray, text: str, support: str) -> Intent:
        held = self._held()
        offset = self._held_offset_now(held) if held else np.zeros(3)
        T = self._tcp()
        T[:3, 3] = target_center - offset
        contacts = (f"obj/{held}", support) if held else (support,)
        return Intent(
            Primitive.PLACE,
            T,
            gripper_width=None,
            step_text=text,
            allowed_contacts=contacts,
            roi=self._roi(target_center),
            metadata={"object": held},
        )

    def _place_on(self, base: str, text: str) -> Intent:
        env = self.env
        held = self._held()
        half = env.task.scene.objects[held].height / 2 if held else 0.0
        b = env.object_pose(base)[:3, 3]
        top = b[2] + env.task.scene.objects[base].height / 2
        return self._place_at(np.array([b[0], b[1], top + half + PLACE_CLEARANCE]), text, f"obj/{base}")

    def _place_in(self, container: str, text: str) -> Intent:
        env = self.env
        held = self._held()
        half = env.task.scene.objects[held].height / 2 if held else 0.0
        if container in env.task.scene.cabinets:  # into the open drawer
            k = env._drawer_of(container)
            bottom = env.obstacle_pose(f"cabinet/{container}/drawer{k}/panel0")[:3, 3]
            cab = env.task.scene.cabinets[container]
            front = cab.position[0] - (max(d.depth for d in cab.drawers) + 0.02) / 2  # the cabinet's open face
            drawer_front = bottom[0] - cab.drawers[k].depth / 2
            x = min(bottom[0], (front + drawer_front) / 2)  # the middle of the part that is out
            center = np.array([x, bottom[1], bottom[2] + half + 0.03])
            return self._place_at(center, text, f"cabinet/{container}/drawer{k}/panel0")
        c = env.task.scene.containers[container]
        center = np.array([c.position[0], c.position[1], 0.008 + half + 0.03])
        inside = [
            env.object_pose(n)[:3, 3]
            for n in env.task.scene.objects
            if n != held
            and abs(env.object_pose(n)[0, 3] - c.position[0]) < c.size[0] / 2
            and abs(env.object_pose(n)[1, 3] - c.position[1]) < c.size[1] / 2
        ]
        if inside:  # the free quarter of the bin farthest from what is already in it
            q = min(c.size[0], c.size[1]) / 4
            spots = [center + np.array([sx * q, sy * q, 0.0]) for sx in (-1, 1) for sy in (-1, 1)]
            center = max(spots, key=lambda s: min(np.linalg.norm(s[:2] - p[:2]) for p in inside))
        return self._place_at(center, text, f"container/{container}")

    def _handle(self, cabinet: str, drawer: int) -> np.ndarray:
        return self.env.obstacle_pose(f"cabinet/{cabinet}/drawer{drawer}/handle")[:3, 3]

    def _drawer_geoms(self, cabinet: str, drawer: int) -> tuple[str, ...]:
        prefix = f"cabinet/{cabinet}/drawer{drawer}/"
        return tuple(o for o in self.env.moving_obstacles() if o.startswith(prefix))

    def _drawer_intent(self, cabinet: str, text: str, pull: bool) -> Intent:
        """Grasp the handle and pull it out, or push it in: horizontally, along the drawer's slide."""
        env = self.env
        step = env.task.plan[self._next - 1]
        d = env.task.scene.cabinets[cabinet].drawers[step.drawer]
        opened = env.drawer_fraction(cabinet, step.drawer)
        T = np.eye(4)
        T[:3, :3] = FORWARD
        T[:3, 3] = self._handle(cabinet, step.drawer)
        distance = max(0.0, step.fraction - opened) * d.travel + 0.01 if pull else opened * d.travel + 0.005
        return Intent(
            Primitive.PULL if pull else Primitive.PUSH,
            T,
            gripper_width=0.0,
            approach=(1.0, 0.0, 0.0),
            direction=(-1.0, 0.0, 0.0) if pull else (1.0, 0.0, 0.0),
            distance=distance,
            step_text=text,
            allowed_contacts=self._drawer_geoms(cabinet, step.drawer),
            roi=self._roi(T[:3, 3]),
            metadata={"object": cabinet, "drawer": step.drawer},
        )

    def _pull_drawer(self, cabinet: str, text: str) -> Intent:
        return self._drawer_intent(cabinet, text, pull=True)

    def _push_drawer(self, cabinet: str, text: str) -> Intent:
        return self._drawer_intent(cabinet, text, pull=False)

    def _press(self, button: str, text: str) -> Intent:
        env = self.env
        b = env.task.scene.buttons[button]
        cap = env.model.body(f"button/{button}").id
        top = float(env.sim.data.xpos[cap][2]) + 0.008
        T = np.eye(4)
        T[:3, :3] = DOWN
        T[:3, 3] = [b.position[0], b.position[1], top - b.travel - 0.004 + self._tip]  # to its stop
        return Intent(
            Primitive.PRESS,
            T,
            step_text=text,
            allowed_contacts=(f"button/{button}",),
            roi=self._roi(T[:3, 3]),
            metadata={"object": button},
        )


def tip_below_tcp(robot: RobotModel) -> float:
    """How far the closed fingertips reach beyond the TCP along its z axis [m]."""
    if robot.gripper is None:
        return 0.0
    fingers = {robot.urdf.joints[j].child for j in robot.gripper.names}
    m = robot.mjmodel
    data = mujoco.MjData(m)
    data.qpos[robot.arm.mj_qpos] = robot.home
    data.qpos[robot.gripper.mj_qpos] = robot.gripper_joint_values(0.0)
    mujoco.mj_kinematics(m, data)
    tcp = data.site(TCP_SITE)
    axis, origin = tcp.xmat.reshape(3, 3)[:, 2], tcp.xpos
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    lowest = 0.0
    for g in range(m.ngeom):
        if m.body(m.geom_bodyid[g]).name not in fingers or m.geom_contype[g] == 0:
            continue
        R = data.geom_xmat[g].reshape(3, 3)
        center = data.geom_xpos[g] + R @ m.geom_aabb[g][:3]
        points = center + (corners * m.geom_aabb[g][3:]) @ R.T
        lowest = max(lowest, float(((points - origin) @ axis).max()))
    return lowest
