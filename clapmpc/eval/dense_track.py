"""Dense tracks of a demonstration (the layout: :mod:`clapmpc.schema.demo`, format 3).

At :data:`~clapmpc.schema.demo.PROPRIO_HZ`: the arm's joints and velocities, the gripper width, the
TCP pose, the key frame whose intent is active and the waypoint being tracked. At
:data:`~clapmpc.schema.demo.WRIST_HZ`, during the approach segments a refiner works on
(:data:`clapmpc.fine.refiner.APPROACH_LABELS`): the wrist camera's RGB-D.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from clapmpc.fine.refiner import refined_labels
from clapmpc.schema import demo as S
from clapmpc.sim.env import TaskEnv

KEYFRAME = "keyframe"
"""The metadata key of an intent's key frame index (set when key frames are recorded)."""


class DenseTrack:
    """Samples an episode's dense tracks (see the module docstring); off when ``hz`` is 0."""

    def __init__(self, env: TaskEnv, hz: float, wrist_hz: float = 0.0):
        self.env = env
        self.every = max(1, round(1.0 / (hz * env.dt))) if hz else 0
        self.wrist_every = max(1, round(1.0 / (wrist_hz * env.dt))) if hz and wrist_hz else 0
        keys = (*S.PROPRIO_KEYS, "t", *S.DENSE_KEYS)
        self.track: dict[str, list[Any]] = {k: [] for k in keys}
        self.wrist: dict[str, list[Any]] = {k: [] for k in S.WRIST_KEYS}
        self.labels: list[str] = []

    def tick(self, ticks: int, action: Any) -> None:
        if not self.every or ticks % self.every:
            return
        env, tr = self.env, self.track
        tr["t"].append(env.time)
        tr["q"].append(env.sim.q_arm)
        tr["dq"].append(env.sim.data.qvel[env.robot.arm.mj_dof].copy())
        tr["gripper"].append(env.gripper_width())
        tr["T_world_tcp"].append(env.sim.tcp_pose())
        intent = action.intent
        tr["keyframe"].append(int(intent.metadata.get(KEYFRAME, -1)) if intent is not None else -1)
        label = action.label if intent is not None else ""
        if label and label not in self.labels:
            self.labels.append(label)
        tr["waypoint"].append(self.labels.index(label) if label else -1)
        due = self.wrist_every and ticks % self.wrist_every == 0 and env.has_wrist_camera
        if due and intent is not None and label in refined_labels(intent):
            self._wrist(len(tr["t"]) - 1)

    def _wrist(self, sample: int) -> None:
        cam = self.env.observe(wrist=True).wrist
        assert cam is not None
        w = self.wrist
        w["t"].append(self.env.time)
        w["sample"].append(sample)
        w["rgb"].append(cam.rgb)
        w["depth"].append(cam.depth.astype(np.float32))
        w["K"].append(cam.K)
        w["T_world_cam"].append(cam.T_world_cam)

    def arrays(self) -> dict[str, np.ndarray]:
        """The dense track (empty when off); key ``waypoints``: the label list the indices point into."""
        if not self.every:
            return {}
        out = {k: np.asarray(v, dtype=float) for k, v in self.track.items() if k in ("t", *S.PROPRIO_KEYS)}
        out["T_world_tcp"] = np.asarray(self.track["T_world_tcp"], dtype=float).reshape(-1, 4, 4)
        out["keyframe"] = np.asarray(self.track["keyframe"], dtype=np.int32)
        out["waypoint"] = np.asarray(self.track["waypoint"], dtype=np.int16)
        return out

    def wrist_arrays(self) -> dict[str, np.ndarray]:
        """The wrist frames (empty when none were taken)."""
        w = self.wrist
        if not w["t"]:
            return {}
        return {
            "t": np.asarray(w["t"], dtype=float),
            "sample": np.asarray(w["sample"], dtype=np.int32),
            "rgb": np.stack(w["rgb"]).astype(np.uint8),
            "depth": np.stack(w["depth"]).astype(np.float32),
            "K": np.asarray(w["K"][0], dtype=float),
            "T_world_cam": np.stack(w["T_world_cam"]).astype(float),
        }
