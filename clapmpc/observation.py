"""What a coarse planner and a policy may see, with no simulator behind it.

A user driving another simulator or a real arm fills an :class:`Observation` from their own
cameras and joint encoders; nothing from :mod:`clapmpc.sim` is needed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Camera:
    """One calibrated RGB-D view.

    Attributes:
        rgb: (H, W, 3) uint8.
        depth: (H, W) float32 distance along the optical axis [m]; 0 where unknown.
        segmentation: (H, W) int32 ids (MuJoCo geom ids in simulation, −1 background); may be
            all −1 when no segmentation is available (learned planners never need it).
        K: (3, 3) intrinsics [px].
        T_world_cam: (4, 4) camera pose in the world, OpenCV convention (x right, y down, z forward).
    """

    rgb: np.ndarray
    depth: np.ndarray
    segmentation: np.ndarray
    K: np.ndarray
    T_world_cam: np.ndarray


@dataclass
class Observation:
    """Cameras, proprioception and the instruction.

    Attributes:
        q: arm joint positions [rad], in the robot spec's joint order.
        dq: arm joint velocities [rad/s].
        gripper: gripper opening width [m].
        instruction: the task instruction in natural language.
        cameras: the fixed calibrated views by name (may be empty on ticks where nothing is rendered).
        wrist: the wrist camera's view, on ticks where a refiner asked for it (else None).
        time: when the state was measured [s], on any monotonic clock. Given, the policy's clock
            follows it: :meth:`~clapmpc.policy.runtime.CoarseToFinePolicy.act` called at 20 Hz
            advances the fine stage by 50 ms (25 ticks of 2 ms), so timeouts, limits and holds
            keep their meaning at any call rate. None: one control tick per call.
    """

    q: np.ndarray
    dq: np.ndarray
    gripper: float
    instruction: str
    cameras: dict[str, Camera] = field(default_factory=dict)
    wrist: Camera | None = None
    time: float | None = None
