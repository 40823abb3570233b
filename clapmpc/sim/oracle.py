"""The oracle planner: the plan's intents, one key frame at a time, from privileged state.

It has the :class:`CoarsePlanner` interface of the learned planners (``reset``, ``plan``) and
keeps a short-term memory of the completed steps. Demonstrations are its intents executed by
the fine stage.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import mujoco
import numpy as np

from clapmpc.fine.alignment import ABOVE, BEHIND, CARRY_BELOW, PRE_GRASP
from clapmpc.geometry.lifting import ROI_HALF_EXTENT
from clapmpc.geometry.se3 import TCP_DOWN, rz
from clapmpc.intent import Intent, Primitive
from clapmpc.robot.model import RobotModel
from clapmpc.robot.mujoco_model import TCP_SITE
from clapmpc.sim.env import ENTITY_PREFIXES, Observation, TaskEnv
from clapmpc.sim.ik import PostureFinder
from clapmpc.sim.scene import HANDLE_RADIUS

FORWARD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # TCP z along +x, fingers vertical
LIFT_HEIGHT = 0.15  # [m]
MIN_TCP_HEIGHT = 0.022  # [m] keeps the fingertips off the table
PLACE_CLEARANCE = 0.012  # [m] released this far above the support
CLEAR_ENOUGH = 0.04  # [m] grasp yaws with this much free room around the hand count as equally good
DOOR_CHORD = 0.35  # [rad] a door is swung open in equal chords of at most this angle, re-grasping in between
MAX_SKEW = 0.6  # [rad] the most the hand faces a handle off square
DOOR_OVERSHOOT = 0.03  # [rad] each chord aims this far past the goal angle (the door lags the hand)
MIN_DOOR_CHORD = 0.1  # [rad] a door this close to its goal angle is left as it is
MAX_DOOR_CHORDS = 8
BACK_AWAY = 0.10  # [m] a retract whose joint-space path is not clear first backs the hand away this far
FollowUp = Callable[[], Intent | None]  # the next intent of the step in progress; None: the step is done


class OraclePlanner:
    """Emits the task's plan as intents computed from the simulator's true state."""

    name = "oracle"
    uses_cameras = False  # it reads the simulator's state

    def __init__(self, env: TaskEnv):
        self.env = env
        self.memory: list[str] = []  # completed step instructions
        self._next = 0
        self._tip = tip_below_tcp(env.robot)
        self._hand = hand_half_extents(env.robot)
        self._retracted = False
        self._clearing = False  # backing away before a retract
        self._followups: list[FollowUp] = []  # further intents of the step in progress, built when due
        self._finder: PostureFinder | None = None

    def reset(self, instruction: str) -> None:
        self.memory, self._next, self._retracted, self._clearing, self._followups = [], 0, False, False, []

    def plan(self, obs: Observation) -> Intent | None:
        """The next intent: more of the step in progress, else the next step's first; None once all are done.

        A step may take several intents (a carry before a place, the chords of a door), each
        planned from the state its predecessor left.
        """
        while self._followups:
            more = self._followups.pop(0)()
            if more is not None:
                return self._tagged(more, self.env.task.plan[self._next - 1].object)
        task = self.env.task
        if self._next >= len(task.plan):
            return None
        previous = task.plan[self._next - 1] if self._next else None
        if previous is not None and previous.primitive.endswith(("_drawer", "_door")) and not self._retracted:
            # after working a drawer or a door sideways, come back to the home pose before a top-down step
            robot = self.env.robot
            if not self._clearing and not self._path_home_clear():
                self._clearing = True  # first back away: the joint-space path would sweep the hand through it
                return Intent(Primitive.REACH, self._backed_away(), step_text="move back", metadata={"retract": True})
            self._clearing, self._retracted = False, True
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
        intent: Intent | None = getattr(self, f"_{step.primitive}")(step.object, text)
        if intent is None:  # nothing to do (a door already open): on to the next step
            return self.plan(obs)
        return self._tagged(intent, step.object)

    def _tagged(self, intent: Intent, entity: str) -> Intent:
        intent.metadata["referred"] = self.env.entity_key(entity)  # what the step instruction names
        return intent

    def replan(self, obs: Observation) -> Intent | None:
        """The step that just failed, planned again from the current state."""
        self._followups = []
        if self._retracted or self._clearing:  # the retract itself failed: issue it again
            self._retracted = self._clearing = False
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
        lo, hi = center - ROI_HALF_EXTENT, center + ROI_HALF_EXTENT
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
        elif obj.shape == "box":  # square footprint: either way round
            candidates = [yaw, yaw + np.pi / 2]
        else:  # round: any way round
            candidates = [yaw + k * np.pi / 6 for k in range(6)]
        yaw = self._clearest_yaw(T_obj[:3, 3], candidates, f"obj/{name}")
        T = np.eye(4)
        T[:3, :3] = rz(yaw) @ TCP_DOWN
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

    def _clearest_yaw(self, at: np.ndarray, candidates: list[float], exclude: str) -> float:
        """The grasp yaw whose hand footprint keeps clearest of the other entities' geoms.

        Yaws with at least ``CLEAR_ENOUGH`` of room count as equally good; of those, the one
        nearest the wrist's current yaw wins (the least turning).
        """
        hand = self._hand
        footprints = self._footprints(at[:2], exclude)
        R = self._tcp()[:3, :3]
        wrist = float(np.arctan2(R[1, 0], R[0, 0]))

        def score(yaw: float) -> tuple[float, float]:
            mine = (at[:2], yaw, hand)
            room = min((_rect_gap(mine, other) for other in footprints), default=np.inf)
            turn = abs((yaw - wrist + np.pi / 2) % np.pi - np.pi / 2)
            return -min(room, CLEAR_ENOUGH), turn

        return min(candidates, key=score)

    def _footprints(
        self, near: np.ndarray, exclude: str, radius: float = 0.35
    ) -> list[tuple[np.ndarray, float, tuple[float, float]]]:
        """Table footprints (centre, yaw, half extents) of the entities' geoms near ``near``, but ``exclude``'s."""
        m, d = self.env.model, self.env.sim.data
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

    def _place_at(
        self,
        target_center: np.ndarray,
        text: str,
        support: str,
        again: FollowUp,
        finger_axis: np.ndarray | None = None,
    ) -> Intent:
        """Put the held object's centre at ``target_center``, optionally turning the hand first.

        With ``finger_axis`` (a horizontal world direction) the hand turns about the vertical so its
        fingers lie along it. When the place's "above" pose is well over the TCP, a carry straight
        up comes first (the object is not an obstacle the fine stage avoids, so it must not sweep
        through what lies between); ``again`` plans the place once the carry is done.
        """
        held = self._held()
        T_now = self._tcp()
        offset = self._held_offset_now(held) if held else np.zeros(3)
        T = T_now.copy()
        if finger_axis is not None:
            fingers = T_now[:3, 1]
            turn = np.arctan2(finger_axis[1], finger_axis[0]) - np.arctan2(fingers[1], fingers[0])
            turn = (turn + np.pi / 2) % np.pi - np.pi / 2  # fingers either way along the axis
            T[:3, :3] = rz(turn) @ T_now[:3, :3]
            offset = rz(turn) @ offset
        T[:3, 3] = target_center - offset
        if T[2, 3] + ABOVE - T_now[2, 3] > CARRY_BELOW:
            carry = T_now.copy()
            carry[2, 3] = T[2, 3] + ABOVE
            self._followups.insert(0, again)
            meta: dict[str, object] = {"object": held, "carry": True}
            held_only: tuple[str, ...] = (f"obj/{held}",) if held else ()
            return Intent(Primitive.REACH, carry, step_text=text, allowed_contacts=held_only, metadata=meta)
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
        center = np.array([b[0], b[1], top + half + PLACE_CLEARANCE])
        return self._place_at(center, text, f"obj/{base}", lambda: self._place_on(base, text))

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
            across = np.array([0.0, 1.0, 0.0])  # fingers along the drawer's front: it is wider than it is out
            again = lambda: self._place_in(container, text)  # noqa: E731
            return self._place_at(center, text, f"cabinet/{container}/drawer{k}/panel0", again, across)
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
        return self._place_at(center, text, f"container/{container}", lambda: self._place_in(container, text))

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
        handle = self._handle(cabinet, step.drawer)
        if pull:
            distance = max(0.0, step.fraction - opened) * d.travel + 0.01
        else:  # the closed fingertips touch the bar short of the TCP: push them on to the drawer's stop
            distance = opened * d.travel + self._tip + HANDLE_RADIUS
        direction = np.array([-1.0, 0.0, 0.0]) if pull else np.array([1.0, 0.0, 0.0])  # along the slide

        def facing(skew: float) -> tuple[Intent, np.ndarray, tuple[np.ndarray, ...]]:
            T = np.eye(4)
            T[:3, :3] = rz(skew) @ FORWARD  # fingers stay vertical: they pinch the bar whatever the yaw
            T[:3, 3] = handle
            approach = T[:3, 2]
            intent = Intent(
                Primitive.PULL if pull else Primitive.PUSH,
                T,
                gripper_width=0.0,
                approach=(float(approach[0]), float(approach[1]), 0.0),
                direction=(float(direction[0]), 0.0, 0.0),
                distance=distance,
                step_text=text,
                allowed_contacts=self._drawer_geoms(cabinet, step.drawer),
                roi=self._roi(handle),
                metadata={"object": cabinet, "drawer": step.drawer},
            )
            first = _shifted(T, -PRE_GRASP * approach) if pull else _shifted(T, -BEHIND * direction)
            return intent, first, (T, _shifted(T, distance * direction))

        return self._facing(facing, 0.0, handle, cabinet)

    def _facing(
        self,
        build: Callable[[float], tuple[Intent, np.ndarray, tuple[np.ndarray, ...]]],
        square: float,
        target: np.ndarray,
        entity: str,
    ) -> Intent:
        """A sideways intent (on a handle), preceded by a joint-space move to a posture for it.

        ``build(skew)`` gives the intent with the hand turned ``skew`` [rad] about the vertical
        off ``square`` (the yaw facing the handle square on), its first pose and the poses it
        goes on to. The fine stage's local IK, started far from a pose that faces sideways, can
        run into joint limits on the way there; so the skews are tried in turn (the one facing
        out from the robot's base first) until :class:`PostureFinder` finds a posture from which
        every pose is a short move, and the arm goes there in joint space first. A handle is
        grasped as well up to ``MAX_SKEW`` off square.
        """
        base = self.env.robot.T_world_base[:3, 3]
        outward = float(np.arctan2(target[1] - base[1], target[0] - base[0]))
        preferred = float(np.clip((outward - square + np.pi) % (2 * np.pi) - np.pi, -MAX_SKEW, MAX_SKEW))
        others = sorted((k * MAX_SKEW / 2 for k in (-2, -1, 0, 1, 2)), key=lambda c: abs(c - preferred))
        for skew in [preferred, *others]:
            intent, first, then = build(skew)
            way = self._posture(first, then)
            if way is not None:
                later = [functools.partial(self._joint_move, q, intent.step_text, entity) for q in way[1:]]
                self._followups[:0] = [*later, _given(intent)]
                return self._joint_move(way[0], intent.step_text, entity)
        return build(preferred)[0]

    def _pull_drawer(self, cabinet: str, text: str) -> Intent:
        return self._drawer_intent(cabinet, text, pull=True)

    def _push_drawer(self, cabinet: str, text: str) -> Intent:
        return self._drawer_intent(cabinet, text, pull=False)

    def _pull_door(self, cabinet: str, text: str) -> Intent | None:
        """Swing the door open to the step's fraction of its range, one chord at a time.

        The handle moves on an arc about the hinge; the fine stage's pull is a straight line.
        So each intent grasps the handle, pulls it along the chord to where it will be a turn
        of at most ``DOOR_CHORD`` further on, and lets go; the next chord is planned from where
        the door stopped, with the hand turned to the door's new angle.
        """
        step = self.env.task.plan[self._next - 1]
        return self._door_chord(cabinet, text, step.fraction, MAX_DOOR_CHORDS)

    def _door_chord(self, cabinet: str, text: str, fraction: float, left: int) -> Intent | None:
        """The next chord (after a posture for it), or None once the door is open to ``fraction``."""
        env = self.env
        m, d = env.model, env.sim.data
        name = f"cabinet/{cabinet}/door"
        j = m.joint(name).id
        lo, hi = m.jnt_range[j]
        angle = float(d.qpos[m.jnt_qposadr[j]])
        rest = lo + fraction * (hi - lo) + DOOR_OVERSHOOT - angle
        if rest < MIN_DOOR_CHORD or left <= 0:  # open enough (the goal has that much margin)
            return None
        swing = rest / np.ceil(rest / DOOR_CHORD)  # equal chords: no short one at the end
        hinge, axis = d.xanchor[j].copy(), d.xaxis[j].copy()
        handle = env.obstacle_pose(f"{name}/handle")[:3, 3]
        chord = hinge + _rotation(axis, swing) @ (handle - hinge) - handle
        inward = d.xmat[m.body(name).id].reshape(3, 3)[:, 0]  # the door's frame: +x points into the cabinet
        square = _rotation(axis, swing / 2) @ inward  # square to the door halfway through the chord
        square_yaw = float(np.arctan2(square[1], square[0]))

        def facing(skew: float) -> tuple[Intent, np.ndarray, tuple[np.ndarray, ...]]:
            T = _door_grasp(handle, square_yaw + skew)
            approach = T[:3, 2]
            intent = Intent(
                Primitive.PULL,
                T,
                gripper_width=0.0,
                approach=(float(approach[0]), float(approach[1]), float(approach[2])),
                direction=tuple(float(v) for v in chord / np.linalg.norm(chord)),  # type: ignore[arg-type]
                distance=float(np.linalg.norm(chord)),
                step_text=text,
                allowed_contacts=self._door_geoms(cabinet),
                roi=self._roi(handle),
                metadata={"object": cabinet, "door": True, "chord": MAX_DOOR_CHORDS - left},
            )
            return intent, _shifted(T, -PRE_GRASP * approach), (T, _shifted(T, chord))

        self._followups.insert(0, lambda: self._door_chord(cabinet, text, fraction, left - 1))
        return self._facing(facing, square_yaw, handle, cabinet)

    def _joint_move(self, q: np.ndarray, text: str, entity: str) -> Intent:
        robot = self.env.robot
        meta: dict[str, object] = {"object": entity, "ready": True}
        return Intent(Primitive.REACH, robot.tcp_pose(q), step_text=text, q_target=tuple(q.tolist()), metadata=meta)

    def _posture(self, T: np.ndarray, then: tuple[np.ndarray, ...] = ()) -> list[np.ndarray] | None:
        env = self.env
        return self.finder.solve(T, env.sim.q_arm, env.sim.data.qpos, seed=env.task.seed, then=then)

    @property
    def finder(self) -> PostureFinder:
        if self._finder is None:
            self._finder = PostureFinder(self.env.robot, self.env.model)
        return self._finder

    def _path_home_clear(self) -> bool:
        env = self.env
        return self.finder.path_clear(env.sim.q_arm, env.robot.home, env.sim.data.qpos)

    def _backed_away(self) -> np.ndarray:
        """The TCP moved back towards the robot's base and up, keeping its orientation."""
        T = self._tcp()
        back = self.env.robot.T_world_base[:3, 3] - T[:3, 3]
        back[2] = 0.0
        T[:3, 3] += BACK_AWAY * back / max(float(np.linalg.norm(back)), 1e-9) + np.array([0.0, 0.0, BACK_AWAY / 2])
        return T

    def _door_geoms(self, cabinet: str) -> tuple[str, ...]:
        prefix = f"cabinet/{cabinet}/door/"
        return tuple(o for o in self.env.moving_obstacles() if o.startswith(prefix))

    def _press(self, button: str, text: str) -> Intent:
        env = self.env
        b = env.task.scene.buttons[button]
        cap = env.model.body(f"button/{button}").id
        top = float(env.sim.data.xpos[cap][2]) + 0.008
        T = np.eye(4)
        T[:3, :3] = TCP_DOWN
        T[:3, 3] = [b.position[0], b.position[1], top - b.travel - 0.004 + self._tip]  # to its stop
        return Intent(
            Primitive.PRESS,
            T,
            step_text=text,
            allowed_contacts=(f"button/{button}",),
            roi=self._roi(T[:3, 3]),
            metadata={"object": button},
        )


def _given(intent: Intent) -> FollowUp:
    return lambda: intent


def _door_grasp(handle: np.ndarray, yaw: float) -> np.ndarray:
    """TCP pose on a vertical bar handle, approaching horizontally at ``yaw`` [rad], fingers closing across it."""
    approach = rz(yaw)[:, 0]
    fingers = np.cross([0.0, 0.0, 1.0], approach)  # horizontal
    T = np.eye(4)
    T[:3, :3] = np.column_stack([np.cross(fingers, approach), fingers, approach])
    T[:3, 3] = handle
    return T


def _shifted(T: np.ndarray, offset: np.ndarray) -> np.ndarray:
    out = T.copy()
    out[:3, 3] = T[:3, 3] + offset
    return out


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation by ``angle`` [rad] about the unit ``axis`` (Rodrigues)."""
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * K @ K


Rect = tuple[np.ndarray, float, tuple[float, float]]  # centre (x, y), yaw [rad], half extents along and across


def _corners(rect: Rect) -> np.ndarray:
    c, yaw, (hx, hy) = rect
    R = rz(yaw)[:2, :2]
    return np.asarray(c) + np.array([[sx * hx, sy * hy] for sx in (-1, 1) for sy in (-1, 1)]) @ R.T


def _point_rect_distance(points: np.ndarray, rect: Rect) -> np.ndarray:
    c, yaw, (hx, hy) = rect
    local = (points - np.asarray(c)) @ rz(yaw)[:2, :2]
    out = np.maximum(np.abs(local) - np.array([hx, hy]), 0.0)
    return np.linalg.norm(out, axis=1)


def _rect_gap(a: Rect, b: Rect) -> float:
    """Distance between two oriented rectangles on the table [m]; negative (SAT depth) where they overlap."""
    ca, cb = _corners(a), _corners(b)
    depth = -np.inf
    for yaw in (a[1], b[1]):
        for axis in (rz(yaw)[:2, 0], rz(yaw)[:2, 1]):
            pa, pb = ca @ axis, cb @ axis
            depth = max(depth, float(max(pb.min() - pa.max(), pa.min() - pb.max())))
    if depth < 0.0:
        return depth
    return float(min(_point_rect_distance(ca, b).min(), _point_rect_distance(cb, a).min()))


def hand_half_extents(robot: RobotModel) -> tuple[float, float]:
    """Half extents of the open hand seen along the TCP's z: across (TCP x) and along the fingers (TCP y) [m]."""
    if robot.gripper is None:
        return 0.02, 0.02
    hand = {robot.urdf.joints[j].child for j in robot.gripper.names}
    hand |= {robot.urdf.joints[j].parent for j in robot.gripper.names}
    m = robot.mjmodel
    data = mujoco.MjData(m)
    data.qpos[robot.arm.mj_qpos] = robot.home
    width = robot.spec.gripper.open_width if robot.spec.gripper is not None else 0.0
    data.qpos[robot.gripper.mj_qpos] = robot.gripper_joint_values(width)
    mujoco.mj_kinematics(m, data)
    tcp = data.site(TCP_SITE)
    R_tcp, origin = tcp.xmat.reshape(3, 3), tcp.xpos
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    extent = np.zeros(2)
    for g in range(m.ngeom):
        if m.body(m.geom_bodyid[g]).name not in hand or m.geom_contype[g] == 0:
            continue
        R = data.geom_xmat[g].reshape(3, 3)
        center = data.geom_xpos[g] + R @ m.geom_aabb[g][:3]
        points = (center + (corners * m.geom_aabb[g][3:]) @ R.T - origin) @ R_tcp
        extent = np.maximum(extent, np.abs(points[:, :2]).max(axis=0))
    return float(extent[0]), float(extent[1])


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
