"""Arm configurations for a TCP pose: multi-start inverse kinematics, checked in the simulator.

The oracle uses them where the fine stage's local IK, started from where the arm is, would
wander into its joint limits on the way (a hand turned to face a cabinet door, say): it moves
the arm there in joint space first, and the fine stage takes over from a good posture.

Damped least squares on the robot's Pinocchio model runs from the current configuration, the
home posture and random starts; a solution counts only if, in MuJoCo, neither it nor the
straight joint-space path to it touches anything (the arm itself included), and if its own links
keep the distance the fine stage keeps them at (its self-collision rows would hold a joint move
short of a posture closer than that; on the way they only bend the path).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin

from clapmpc.robot.model import RobotModel
from clapmpc.robot.reach import SELF_CLEARANCE, self_clearance, solve_tcp

RANDOM_STARTS = 40
ENOUGH = 8  # solutions found before the search stops
PATH_SAMPLES = 24  # configurations checked along the joint-space path
FOLLOW_STEP = 1.0  # [rad] the most any joint may turn between two poses the fine stage follows on to
DETOUR = 1.0  # [rad] extra cost of going through the home posture
MIN_ROOM = 0.04  # configurations closer than this fraction of a joint's range to its limit are refused
ROOM = 0.15  # fraction of each joint's range kept to its limits that makes a configuration comfortable


class PostureFinder:
    """Finds arm configurations that put the TCP at a pose, touching nothing (see the module docstring)."""

    def __init__(self, robot: RobotModel, model: mujoco.MjModel):
        self.robot = robot
        self.model = model
        self._data = mujoco.MjData(model)
        self._pdata = robot.model.createData()
        self._gdata = pin.GeometryData(robot.collision_model)
        hand = {robot.urdf.joints[j].child for j in robot.gripper.names} if robot.gripper is not None else set()
        links = set(robot.urdf.links) | hand
        self._robot_bodies = {b for b in range(1, model.nbody) if model.body(b).name in links}

    def solve(
        self,
        T_world_tcp: np.ndarray,
        near: np.ndarray,
        qpos: np.ndarray,
        seed: int = 0,
        symmetric: bool = True,
        then: tuple[np.ndarray, ...] = (),
    ) -> list[np.ndarray] | None:
        """Joint-space waypoints from ``near`` to a configuration reaching ``T_world_tcp`` [4×4]; None if none.

        ``qpos`` is the scene's state (MuJoCo's ``qpos``, with the arm at ``near``). With
        ``symmetric`` the pose turned by π about the tool axis counts too (a parallel gripper).
        ``then`` are the poses the fine stage will go on to (a grasp, a pull): from the
        configuration found, each must be reached by a short move that keeps room to the limits.
        The answer is ``[q]`` when the straight joint-space path from ``near`` is clear, else
        ``[home, q]`` when going through the home posture is. Of the solutions, the nearest to
        ``near`` with room to its joint limits wins; a detour through home costs extra.
        """
        robot = self.robot
        rng = np.random.default_rng(seed)
        near = np.asarray(near, dtype=float)
        targets = [T_world_tcp]
        if symmetric:
            flipped = T_world_tcp.copy()
            flipped[:3, :2] = -flipped[:3, :2]  # turned by π about its z
            targets.append(flipped)
        span = robot.upper - robot.lower
        home_clear: bool | None = None
        found: list[tuple[float, list[np.ndarray]]] = []
        for k in range(2 + RANDOM_STARTS):
            q0 = near if k == 0 else robot.home if k == 1 else robot.random_configuration(rng)
            for T in targets:
                q = self._ik(q0, T)
                if q is None or self._touches(q, qpos) or self._cramped(q):
                    continue
                room = float(np.min(np.minimum(q - robot.lower, robot.upper - q) / span))
                if room < MIN_ROOM or not self._goes_on(q, T, then):
                    continue  # the fine stage would stall against a joint limit moving on from here
                cost = 20.0 * max(0.0, ROOM - room)  # [rad] of joint travel per unit of room lacking
                if self.path_clear(near, q, qpos):
                    found.append((cost + float(np.linalg.norm(q - near)), [q]))
                    continue
                if home_clear is None:
                    home_clear = self.path_clear(near, robot.home, qpos)
                if home_clear and self.path_clear(robot.home, q, qpos):
                    way = float(np.linalg.norm(robot.home - near) + np.linalg.norm(q - robot.home))
                    found.append((cost + way + DETOUR, [robot.home.copy(), q]))
            if len(found) >= ENOUGH:
                break
        return min(found, key=lambda f: f[0])[1] if found else None

    def _goes_on(self, q: np.ndarray, T_start: np.ndarray, then: tuple[np.ndarray, ...]) -> bool:
        """Can the arm follow on from ``q`` (at ``T_start``) to each pose of ``then`` with short moves?

        A pose of ``then`` given for the unflipped target is used turned like ``T_start``.
        """
        robot = self.robot
        span = robot.upper - robot.lower
        for T in then:
            if np.dot(T[:3, 0], T_start[:3, 0]) < 0.0:  # the start was the flipped target
                T = T.copy()
                T[:3, :2] = -T[:3, :2]
            nxt = self._ik(q, T)
            if nxt is None or np.max(np.abs(nxt - q)) > FOLLOW_STEP:
                return False
            if float(np.min(np.minimum(nxt - robot.lower, robot.upper - nxt) / span)) < MIN_ROOM:
                return False
            q = nxt
        return True

    def _ik(self, q0: np.ndarray, T: np.ndarray) -> np.ndarray | None:
        """Damped least squares from ``q0`` within the joint limits; None if it does not converge."""
        return solve_tcp(self.robot, self._pdata, q0, T)

    def _cramped(self, q: np.ndarray) -> bool:
        """Are the arm's own links closer at ``q`` than :data:`SELF_CLEARANCE`, where the fine stage's
        self-collision rows would hold a joint move short of it?"""
        return self_clearance(self.robot, self._pdata, self._gdata, self.robot.full_q(q)) < SELF_CLEARANCE

    def _touches(self, q: np.ndarray, qpos: np.ndarray) -> bool:
        """Does the arm at ``q`` touch anything (itself included) in MuJoCo?"""
        m, d = self.model, self._data
        d.qpos[:] = qpos
        d.qpos[self.robot.arm.mj_qpos] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        for i in range(d.ncon):
            c = d.contact[i]
            if c.dist < 0.0 and {int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])} & self._robot_bodies:
                return True
        return False

    def path_clear(self, q_from: np.ndarray, q_to: np.ndarray, qpos: np.ndarray) -> bool:
        """Is the straight joint-space path from ``q_from`` to ``q_to`` free of contacts (in the scene ``qpos``)?"""
        return not any(self._touches(q_from + s * (q_to - q_from), qpos) for s in np.linspace(0, 1, PATH_SAMPLES)[1:])
