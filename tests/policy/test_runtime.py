"""The coarse-to-fine policy in a scripted environment (no simulator): reaching, buffering, replanning."""

from __future__ import annotations

import numpy as np
import pytest

from clapmpc.errors import ClapmpcError, TargetError
from clapmpc.fine.obstacles import Obstacle
from clapmpc.intent import Intent, Primitive
from clapmpc.observation import Observation
from clapmpc.policy.runtime import CoarseToFinePolicy, Phase, PolicyConfig
from clapmpc.robot.model import RobotModel


@pytest.fixture(scope="module")
def panda() -> RobotModel:
    return RobotModel.from_name("panda")


class ScriptedPlanner:
    """Hands out a fixed list of intents; ``replan`` hands out the ``retries`` list instead."""

    name = "scripted"
    uses_cameras = True

    def __init__(self, intents: list[Intent | list[Intent]], retries: list[Intent] | None = None):
        self.script, self.retries = list(intents), list(retries or [])
        self.calls: list[str] = []
        self.instruction = ""

    def reset(self, instruction: str) -> None:
        self.instruction = instruction

    def plan(self, obs: Observation) -> Intent | list[Intent] | None:
        self.calls.append("plan")
        return self.script.pop(0) if self.script else None

    def replan(self, obs: Observation) -> Intent | list[Intent] | None:
        self.calls.append("replan")
        return self.retries.pop(0) if self.retries else None


class KinematicArm:
    """A perfect position-controlled arm: it is wherever it was last commanded."""

    def __init__(self, robot: RobotModel):
        self.robot, self.q, self.gripper = robot, robot.home.copy(), 0.08

    def observe(self) -> Observation:
        return Observation(self.q.copy(), np.zeros_like(self.q), self.gripper, "reach the targets")

    def run(self, policy: CoarseToFinePolicy, max_ticks: int = 20000) -> int:
        for tick in range(max_ticks):
            if policy.done:
                return tick
            action = policy.act(self.observe())
            self.q = action.q.copy()
            if action.gripper is not None:
                self.gripper = action.gripper
        return max_ticks


def _target(robot: RobotModel, dx: float, dy: float, dz: float) -> np.ndarray:
    T = robot.tcp_pose(robot.home)
    T[:3, 3] += (dx, dy, dz)
    return T


def test_reaches_each_target_through_act(panda: RobotModel) -> None:
    targets = [_target(panda, 0.1, 0.05, -0.1), _target(panda, -0.05, -0.1, 0.0)]
    reached: list[float] = []
    planner = ScriptedPlanner([Intent(Primitive.REACH, T, step_text=f"go {k}") for k, T in enumerate(targets)])
    policy = CoarseToFinePolicy(panda, planner)
    arm = KinematicArm(panda)
    policy.reset("reach the targets", arm.q)
    for _ in range(20000):
        if policy.done:
            break
        before = len(policy.steps)
        action = policy.act(arm.observe())
        arm.q = action.q.copy()
        if len(policy.steps) > before:  # an intent just ended: where is the TCP?
            reached.append(float(np.linalg.norm(panda.tcp_pose(arm.q)[:3, 3] - targets[len(reached)][:3, 3])))
    assert policy.phase is Phase.DONE
    assert [s.status for s in policy.steps] == ["reached", "reached"]
    assert planner.calls == ["plan", "plan", "plan"]  # two intents, then "done"
    assert max(reached) < 0.006
    assert len(policy.latency.coarse_ms) == 3 and len(policy.latency.fine_us) > 100


def test_unreachable_target_is_replanned(panda: RobotModel) -> None:
    far = _target(panda, 3.0, 0.0, 0.0)  # far outside the workspace
    good = _target(panda, 0.05, 0.0, -0.05)
    planner = ScriptedPlanner([Intent(Primitive.REACH, far, step_text="too far")], [Intent(Primitive.REACH, good)])
    policy = CoarseToFinePolicy(panda, planner)
    KinematicArm(panda).run(policy)
    assert planner.calls == ["plan", "replan", "plan"]
    assert [s.status for s in policy.steps] == ["unreachable", "reached"]
    assert policy.phase is Phase.DONE and policy.failure is None


def test_gives_up_after_max_replans(panda: RobotModel) -> None:
    far = _target(panda, 3.0, 0.0, 0.0)
    planner = ScriptedPlanner([Intent(Primitive.REACH, far)], [Intent(Primitive.REACH, far)] * 5)
    policy = CoarseToFinePolicy(panda, planner, PolicyConfig(max_replans=2))
    KinematicArm(panda).run(policy)
    assert policy.phase is Phase.FAILED and policy.failure == "unreachable"
    assert planner.calls == ["plan", "replan", "replan"]


def test_low_confidence_triggers_a_replan(panda: RobotModel) -> None:
    T = _target(panda, 0.05, 0.0, 0.0)
    planner = ScriptedPlanner([Intent(Primitive.REACH, T, confidence=0.1)], [Intent(Primitive.REACH, T)])
    policy = CoarseToFinePolicy(panda, planner, PolicyConfig(min_confidence=0.5))
    KinematicArm(panda).run(policy)
    assert [s.status for s in policy.steps] == ["low_confidence", "reached"]
    assert policy.phase is Phase.DONE


def test_token_mode_plans_every_k_ticks_and_replaces_the_chunk(panda: RobotModel) -> None:
    chunk = [Intent(Primitive.REACH, _target(panda, 0.0, 0.0, -0.001 * (k + 1))) for k in range(50)]
    planner = ScriptedPlanner([chunk, chunk, chunk])
    policy = CoarseToFinePolicy(panda, planner, PolicyConfig(plan_every=100, buffer_capacity=64))
    arm = KinematicArm(panda)
    for _ in range(250):
        arm.q = policy.act(arm.observe()).q
    assert planner.calls == ["plan", "plan", "plan"]  # at ticks 0, 100 and 200
    assert len(policy.buffer) < len(chunk)
    small = CoarseToFinePolicy(panda, ScriptedPlanner([chunk]), PolicyConfig(plan_every=100, buffer_capacity=16))
    with pytest.raises(ClapmpcError, match="buffer holds 16"):  # never drop intents silently
        small.act(arm.observe())


def test_a_timed_out_intent_is_a_timeout(panda: RobotModel) -> None:
    far = _target(panda, 0.3, 0.0, -0.2)
    planner = ScriptedPlanner([Intent(Primitive.REACH, far, timeout=0.05)], [])
    policy = CoarseToFinePolicy(panda, planner, PolicyConfig(max_replans=0))
    KinematicArm(panda).run(policy)
    assert [s.status for s in policy.steps] == ["timeout"] and policy.failure == "timeout"


def test_a_nan_intent_is_an_error_not_a_motion(panda: RobotModel) -> None:
    T = _target(panda, 0.0, 0.0, 0.0)
    T[0, 3] = np.nan
    policy = CoarseToFinePolicy(panda, ScriptedPlanner([Intent(Primitive.REACH, T)]))
    with pytest.raises(TargetError, match="finite"):
        policy.act(KinematicArm(panda).observe())


def test_a_reach_with_closed_fingers_may_touch_what_they_hold(panda: RobotModel) -> None:
    """A learned planner's lift names no objects; the one between the fingers must not block it."""
    tcp = panda.tcp_pose(panda.home)[:3, 3]
    block = Obstacle.box("obj/block", (0.04, 0.04, 0.04), tuple(tcp))
    far = Obstacle.box("obj/other", (0.04, 0.04, 0.04), tuple(tcp + np.array([0.0, 0.3, 0.0])))
    policy = CoarseToFinePolicy(panda, ScriptedPlanner([]), obstacles=[block, far])
    policy.reset("lift the block", panda.home)
    lift = Intent(Primitive.REACH, _target(panda, 0.0, 0.0, 0.15), step_text="lift the block")
    assert policy._with_contacts(lift).allowed_contacts == ()  # open fingers hold nothing
    policy.fine.gripper = 0.02
    assert policy._with_contacts(lift).allowed_contacts == ("obj/block",)
    policy.config = PolicyConfig(auto_contacts=False)
    assert policy._with_contacts(lift).allowed_contacts == ()


def test_a_blocked_grasp_turns_the_hand_before_asking_the_planner(panda: RobotModel) -> None:
    T = _target(panda, 0.1, 0.0, -0.25)  # tool down, low over the table
    x, y, z = T[:3, 3]
    walls = [Obstacle.box(f"wall{s}", (0.12, 0.02, 0.12), (x, y + s * 0.055, z)) for s in (-1, 1)]  # beside the fingers
    fingers_y = T[:3, 1]
    assert abs(fingers_y[1]) > 0.99  # the fingers open towards the walls at this yaw
    planner = ScriptedPlanner([Intent(Primitive.GRASP, T, gripper_width=0.0, timeout=6.0)])
    policy = CoarseToFinePolicy(panda, planner, PolicyConfig(auto_contacts=False), obstacles=walls)
    policy.reset("grasp between the walls")
    KinematicArm(panda).run(policy, 12000)
    outcomes = [s.status for s in policy.steps]
    assert outcomes[0] == "blocked" and "reached" in outcomes, outcomes
    assert "replan" not in planner.calls  # the runtime turned the hand itself
    final = panda.tcp_pose(policy.fine.q)
    assert abs(final[:3, 1] @ fingers_y) < 0.75  # it grasped turned


def test_what_the_fingers_may_touch_follows_a_refined_grasp(panda: RobotModel) -> None:
    """A refiner moves the grasp 8 cm: the block there, outside the coarse target's region, may now be touched."""
    from tests.fine.test_refiner import ShiftRefiner

    T = _target(panda, 0.1, 0.0, -0.25)
    block = Obstacle.box("obj/block", (0.04, 0.04, 0.04), tuple(T[:3, 3] + [0.08, 0.0, 0.0]))
    grasp = Intent(Primitive.GRASP, T, gripper_width=0.0, step_text="grasp it")
    policy = CoarseToFinePolicy(panda, ScriptedPlanner([grasp]), obstacles=[block], refiner=ShiftRefiner((0.08, 0, 0)))
    policy.reset("grasp it")
    assert policy._with_contacts(grasp).allowed_contacts == ()  # around the coarse target: not the block
    arm = KinematicArm(panda)
    for _ in range(50):
        arm.q = policy.act(arm.observe()).q.copy()
    assert policy.current is not None and policy.current.allowed_contacts == ("obj/block",)
    assert policy.fine.intent is not None and policy.fine.intent.allowed_contacts == ("obj/block",)
    np.testing.assert_allclose(policy.fine.steering.key_shift, [0.08, 0.0, 0.0], atol=1e-9)


def test_obstacles_are_added_moved_and_removed_by_name(panda: RobotModel) -> None:
    policy = CoarseToFinePolicy(panda, ScriptedPlanner([]))
    policy.add_obstacle(Obstacle.box("crate", (0.1, 0.1, 0.1), (0.5, 0.0, 0.05)))
    assert list(policy.obstacles) == ["crate"]
    T = np.eye(4)
    T[:3, 3] = (0.4, 0.2, 0.05)
    policy.move_obstacle("crate", T)
    assert policy.obstacles["crate"].T_world_obstacle[1, 3] == pytest.approx(0.2)
    policy.remove_obstacle("crate")
    assert policy.obstacles == {}
    with pytest.raises(ClapmpcError, match="no obstacle 'crate'"):
        policy.remove_obstacle("crate")
