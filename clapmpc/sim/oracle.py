"""The oracle planner: the plan's intents, one key frame at a time, from privileged state.

It has the :class:`CoarsePlanner` interface of the learned planners (``reset``, ``plan``) and
keeps a short-term memory of the completed steps. Demonstrations are its intents executed by
the fine stage.

Its geometry lives beside it: grasp-yaw clearance (:mod:`clapmpc.sim.grasp_clearance`), the hand's
measures (:mod:`clapmpc.sim.hand_geometry`), poses on handles and a door's chords
(:mod:`clapmpc.sim.handle_geometry`) and where a place in a container aims
(:mod:`clapmpc.sim.place_targets`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np

from clapmpc.fine.alignment import ABOVE, BEHIND, CARRY_BELOW, PRE_GRASP
from clapmpc.geometry.lifting import ROI_HALF_EXTENT
from clapmpc.geometry.se3 import TCP_DOWN, rz
from clapmpc.intent import Intent, Primitive
from clapmpc.sim.cabinets import HANDLE_RADIUS
from clapmpc.sim.env import Observation, TaskEnv
from clapmpc.sim.grasp_clearance import clearest_yaw, entity_footprints, grasp_yaw_candidates
from clapmpc.sim.hand_geometry import hand_half_extents, tip_below_tcp
from clapmpc.sim.handle_geometry import door_chord, door_grasp, drawer_grasp, shifted, skews_to_try
from clapmpc.sim.ik import PostureFinder
from clapmpc.sim.place_targets import bin_place_center, drawer_place_center

LIFT_HEIGHT = 0.15  # [m]
MIN_TCP_HEIGHT = 0.022  # [m] keeps the fingertips off the table
PLACE_CLEARANCE = 0.012  # [m] released this far above the support
MAX_DOOR_CHORDS = 8
BACK_AWAY = 0.10  # [m] a retract whose joint-space path is not clear first backs the hand away this far
FollowUp = Callable[[], Intent | None]  # the next intent of the step in progress; None: the step is done


class OraclePlanner:
    """Emits the task's plan as intents computed from the simulator's true state."""

    name = "oracle"
    uses_cameras = False  # it reads the simulator's state
    privileged = True  # built from each episode's environment (see clapmpc.eval.planners)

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
        candidates = grasp_yaw_candidates(obj.shape, obj.size, float(np.arctan2(T_obj[1, 0], T_obj[0, 0])))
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
        """The grasp yaw of ``candidates`` that keeps the hand clearest of the other entities (see
        :func:`~clapmpc.sim.grasp_clearance.clearest_yaw`), the wrist's current yaw breaking ties."""
        footprints = entity_footprints(self.env.model, self.env.sim.data, at[:2], exclude)
        R = self._tcp()[:3, :3]
        return clearest_yaw(at[:2], candidates, footprints, self._hand, float(np.arctan2(R[1, 0], R[0, 0])))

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
            center = drawer_place_center(env.task.scene.cabinets[container], k, bottom, half)
            across = np.array([0.0, 1.0, 0.0])  # fingers along the drawer's front: it is wider than it is out
            again = lambda: self._place_in(container, text)  # noqa: E731
            return self._place_at(center, text, f"cabinet/{container}/drawer{k}/panel0", again, across)
        others = [env.object_pose(n)[:3, 3] for n in env.task.scene.objects if n != held]
        center = bin_place_center(env.task.scene.containers[container], half, others)
        return self._place_at(center, text, f"container/{container}", lambda: self._place_in(container, text))

    def _handle(self, cabinet: str, drawer: int) -> np.ndarray:
        return self.env.obstacle_pose(f"cabinet/{cabinet}/drawer{drawer}/handle")[:3, 3]

    def _moving_geoms(self, prefix: str) -> tuple[str, ...]:
        """The moving obstacles (a drawer's or a door's geoms) whose names start with ``prefix``."""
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
            T = drawer_grasp(handle, skew)
            approach = T[:3, 2]
            intent = Intent(
                Primitive.PULL if pull else Primitive.PUSH,
                T,
                gripper_width=0.0,
                approach=(float(approach[0]), float(approach[1]), 0.0),
                direction=(float(direction[0]), 0.0, 0.0),
                distance=distance,
                step_text=text,
                allowed_contacts=self._moving_geoms(f"cabinet/{cabinet}/drawer{step.drawer}/"),
                roi=self._roi(handle),
                metadata={"object": cabinet, "drawer": step.drawer},
            )
            first = shifted(T, -PRE_GRASP * approach) if pull else shifted(T, -BEHIND * direction)
            return intent, first, (T, shifted(T, distance * direction))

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
        skews = skews_to_try(self.env.robot.T_world_base[:3, 3], target, square)
        for skew in skews:
            intent, first, then = build(skew)
            way = self._posture(first, then)
            if way is not None:
                # the posture lies next to what the intent will touch: its moves may touch it too
                touch = intent.allowed_contacts
                later = [functools.partial(self._joint_move, q, intent.step_text, entity, touch) for q in way[1:]]
                self._followups[:0] = [*later, _given(intent)]
                return self._joint_move(way[0], intent.step_text, entity, touch)
        return build(skews[0])[0]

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
        name = f"cabinet/{cabinet}/door"
        handle = env.obstacle_pose(f"{name}/handle")[:3, 3]
        step = door_chord(env.model, env.sim.data, name, handle, fraction) if left > 0 else None
        if step is None:  # open enough, or out of chords
            return None
        chord, square_yaw = step

        def facing(skew: float) -> tuple[Intent, np.ndarray, tuple[np.ndarray, ...]]:
            T = door_grasp(handle, square_yaw + skew)
            approach = T[:3, 2]
            intent = Intent(
                Primitive.PULL,
                T,
                gripper_width=0.0,
                approach=(float(approach[0]), float(approach[1]), float(approach[2])),
                direction=tuple(float(v) for v in chord / np.linalg.norm(chord)),  # type: ignore[arg-type]
                distance=float(np.linalg.norm(chord)),
                step_text=text,
                allowed_contacts=self._moving_geoms(f"cabinet/{cabinet}/door/"),
                roi=self._roi(handle),
                metadata={"object": cabinet, "door": True, "chord": MAX_DOOR_CHORDS - left},
            )
            return intent, shifted(T, -PRE_GRASP * approach), (T, shifted(T, chord))

        self._followups.insert(0, lambda: self._door_chord(cabinet, text, fraction, left - 1))
        return self._facing(facing, square_yaw, handle, cabinet)

    def _joint_move(self, q: np.ndarray, text: str, entity: str, touch: tuple[str, ...] = ()) -> Intent:
        robot = self.env.robot
        meta: dict[str, object] = {"object": entity, "ready": True}
        return Intent(Primitive.REACH, robot.tcp_pose(q), step_text=text, q_target=tuple(q.tolist()),
                      allowed_contacts=touch, metadata=meta)  # fmt: skip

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
