"""Robot-agnostic proprioception of the token model: where the TCP is in the workspace, how open the gripper."""

from __future__ import annotations

import numpy as np

from clapmpc.geometry.workspace import DEFAULT_WORKSPACE

PROPRIO_DIM = 4  # TCP x, y, z normalized to the workspace and the gripper width / 0.08 m


def tcp_proprio(T_world_tcp: np.ndarray, gripper: float) -> np.ndarray:
    """Robot-agnostic proprioception: the TCP position normalized to the workspace box, the opening."""
    lo, hi = DEFAULT_WORKSPACE.lo.numpy(), DEFAULT_WORKSPACE.hi.numpy()
    p = 2.0 * (np.asarray(T_world_tcp)[:3, 3] - lo) / (hi - lo) - 1.0
    return np.array([*p, gripper / 0.08], dtype=np.float32)
