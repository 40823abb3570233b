"""Keypoint labels (CLAP): the target point's heatmaps and pixels in every view, the grasp yaw and its
bin, and whether the gripper is closed once the step is done.

The target point is the TCP position of the intent's ``T_world_tcp``; grasp yaws follow the
convention of :mod:`clapmpc.data.grasp_labels`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import Tensor

from clapmpc.errors import PerceptionError
from clapmpc.geometry.projection import DEFAULT_SIZE, pixel_centers, world_to_pixel
from clapmpc.geometry.workspace import DEFAULT_WORKSPACE, Workspace

CLOSED_BELOW = 0.01  # [m] a commanded width under this closes the gripper


def target_heatmaps(
    target: Any,
    workspace: Workspace = DEFAULT_WORKSPACE,
    size: int = DEFAULT_SIZE,
    sigma: float = 2.0,
    normalize: str = "sum",
) -> Tensor:
    """Gaussian heatmaps (B, 3, S, S) around the projections of target points in every view.

    Args:
        target: (3,) or (B, 3) world points [m].
        workspace: the views' box.
        size: S [px].
        sigma: standard deviation [px].
        normalize: ``"sum"`` (each view sums to 1; a view the target falls outside of is all zeros)
            or ``"peak"`` (the value at the target is 1).

    Raises:
        PerceptionError: a non-positive sigma, an unknown normalization, a non-finite target.
    """
    if not sigma > 0 or normalize not in ("sum", "peak"):
        raise PerceptionError(f"sigma must be > 0 px and normalize 'sum' or 'peak'; got {sigma}, {normalize!r}")
    p = torch.as_tensor(np.asarray(target, dtype=np.float32) if not isinstance(target, Tensor) else target).float()
    p = p.reshape(-1, 3)
    if not bool(torch.isfinite(p).all()):
        raise PerceptionError(f"target: must be finite, got {p.tolist()}")
    uv, _ = world_to_pixel(p, workspace, size)  # (B, 3, 2)
    d2 = ((pixel_centers(size, p.device)[None, None] - uv[:, :, None, None, :]) ** 2).sum(dim=-1)
    h = torch.exp(-d2 / (2 * sigma**2))
    if normalize == "peak":
        return h
    total = h.sum(dim=(-1, -2), keepdim=True)
    return torch.where(total > 1e-12, h / total.clamp_min(1e-12), 0.0)


def target_pixels(target: Any, workspace: Workspace = DEFAULT_WORKSPACE, size: int = DEFAULT_SIZE) -> Tensor:
    """(B, 3, 2) continuous (row, col) [px] of target points in every view (``schema.batch.TARGET_PIXELS``)."""
    p = torch.as_tensor(np.asarray(target, dtype=np.float32) if not isinstance(target, Tensor) else target)
    uv, _ = world_to_pixel(p.float().reshape(-1, 3), workspace, size)
    return uv.flip(-1)


def grasp_yaw(T_world_tcp: Any) -> float:
    """TCP yaw [rad] of a top-down grasp pose (the angle of its x axis in the world xy plane)."""
    T = np.asarray(T_world_tcp, dtype=float)
    return float(math.atan2(T[1, 0], T[0, 0]))


def yaw_bin(yaw: float, bins: int) -> int:
    """The class of a grasp yaw among ``bins`` equal bins over [0, π) (yaw and yaw + π are one grasp)."""
    return min(int((yaw % math.pi) / (math.pi / bins)), bins - 1)


def is_top_down(T_world_tcp: Any, tolerance: float = 0.1) -> bool:
    """True if the TCP's z axis points down within ``tolerance`` [rad]."""
    z = np.asarray(T_world_tcp, dtype=float)[:3, 2]
    return bool(z[2] < -math.cos(tolerance))


def gripper_closed_after(primitive: str, gripper_width: float, closed_below: float = CLOSED_BELOW) -> float:
    """1.0 if the gripper is closed once the step is done, 0.0 if open, NaN if the step leaves it as it was.

    Follows the fine stage's expansion of each primitive: grasp and press close; place, push, pull and
    release end open (unless a place or push commands a width); reach sets a width only if given.
    """
    w = float(gripper_width)
    given = math.isfinite(w)
    if primitive in ("grasp", "press"):
        return 1.0 if not given or w < closed_below else 0.0
    if primitive in ("pull", "release"):
        return 0.0
    if primitive in ("place", "push"):
        return 0.0 if not given else float(w < closed_below)
    return float(w < closed_below) if given else math.nan
