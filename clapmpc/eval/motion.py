"""What the evaluator measures of the motion itself (privileged, for scoring only).

* ``jerk_rms``: RMS of the TCP's jerk [m/s³], from its position sampled at :data:`SAMPLE_HZ`;
* ``min_clearance_mm``: the smallest distance the fine stage saw between the robot and anything it
  was not allowed to touch [mm] (``None`` when nothing came within its influence distance);
* ``penetrations_over_1mm``: how many times a robot geom started to penetrate a scene geom other
  than the intent's allowed contacts by more than 1 mm (MuJoCo's contacts).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from clapmpc.sim.env import TaskEnv

SAMPLE_HZ = 50.0
PENETRATION = 0.001  # [m]


class MotionWatch:
    """Samples the TCP and the robot's contacts while an episode runs (see the module docstring)."""

    def __init__(self, env: TaskEnv):
        self.env = env
        self.every = max(1, round(1.0 / (SAMPLE_HZ * env.dt)))
        self.tcp: list[np.ndarray] = []
        self.clearance = float("inf")
        self.penetrations = 0
        self._robot = np.zeros(env.model.ngeom, dtype=bool)
        self._robot[env.segments().get("robot", [])] = True
        self._touching: set[tuple[int, int]] = set()
        self._names = [env.model.geom(g).name for g in range(env.model.ngeom)]

    def tick(self, ticks: int, action: Any) -> None:
        self.clearance = min(self.clearance, float(action.min_distance))
        if ticks % self.every:
            return
        self.tcp.append(self.env.sim.tcp_pose()[:3, 3].copy())
        contact = self.env.sim.data.contact  # the arrays of this tick's ncon contacts
        geom, deep = contact.geom, contact.dist < -PENETRATION
        robot = self._robot[geom]
        pairs = geom[deep & (robot[:, 0] != robot[:, 1])]
        now: set[tuple[int, int]] = set()
        if len(pairs):
            allowed = set(action.intent.allowed_contacts) if action.intent is not None else set()
            for a, b in pairs.tolist():
                other = b if self._robot[a] else a
                if self._names[other] not in allowed:
                    now.add((min(a, b), max(a, b)))
        self.penetrations += len(now - self._touching)
        self._touching = now

    def metrics(self) -> dict[str, Any]:
        p = np.asarray(self.tcp, dtype=float)
        dt = self.every * self.env.dt
        jerk = np.diff(p, n=3, axis=0) / dt**3 if len(p) > 3 else np.zeros((0, 3))
        return {
            "jerk_rms": round(float(np.sqrt(np.mean(np.sum(jerk**2, axis=1)))), 3) if len(jerk) else 0.0,
            "min_clearance_mm": round(1e3 * self.clearance, 2) if np.isfinite(self.clearance) else None,
            "penetrations_over_1mm": self.penetrations,
        }

    def path(self) -> np.ndarray:
        """(T, 3) TCP positions at :data:`SAMPLE_HZ` [m]."""
        return np.asarray(self.tcp, dtype=float).reshape(-1, 3)
