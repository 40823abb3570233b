"""Mask and grasp-map labels (LGGD): the referred entity's masks, and planar grasp maps over the top view.

The masks come from the segmentation ids carried by the fused cloud (top view) and from the camera
segmentation images; the grasp maps (:data:`GRASP_CHANNELS`) from the grasp the oracle executed
and its symmetric alternatives.

Grasp angles are TCP yaws: a top-down grasp at yaw θ has ``T_world_tcp[:3, :3] = Rz(θ) · diag(1, −1, −1)``,
its fingers close along the TCP's y axis (sin θ, −cos θ, 0) and its pads lie along (cos θ, sin θ, 0).
θ and θ + π are the same grasp, which the double-angle maps (cos 2θ, sin 2θ) and yaw bins over
[0, π) encode; a square or round footprint also admits θ + π/2.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from clapmpc.errors import PerceptionError
from clapmpc.geometry.pointcloud import PointCloud
from clapmpc.geometry.projection import pixel_centers, pixel_to_world
from clapmpc.geometry.views import Views
from clapmpc.geometry.workspace import DEFAULT_WORKSPACE, Workspace

GRASP_CHANNELS = ("quality", "cos2", "sin2", "width")
MAX_WIDTH = 0.08  # [m] normalizes the width map (the Panda's and the UR5 gripper's opening)


# -- masks ------------------------------------------------------------------------------------
def entity_ids(segments: Mapping[str, Sequence[int]], referred: str) -> list[int]:
    """The segmentation ids of a referred entity (``"obj/item"``); an empty list for ``""`` (a retract).

    Raises:
        PerceptionError: an entity that is not in ``segments``.
    """
    if not referred:
        return []
    if referred not in segments:
        raise PerceptionError(f"referred entity {referred!r} is not in the segments; known: {', '.join(segments)}")
    return [int(i) for i in segments[referred]]


def _ids_tensor(ids: Sequence[int], device: torch.device) -> Tensor:
    return torch.as_tensor(list(ids), dtype=torch.int64, device=device)


def view_masks(views: Views, ids: Sequence[int] | Sequence[Sequence[int]]) -> Tensor:
    """(B, 3, S, S) bool: view pixels that see the entity with these segmentation ids.

    ``ids``: one list for every batch element, or one list per element.
    """
    dev = views.segmentation.device
    if ids and isinstance(ids[0], Sequence):
        if len(ids) != views.batch_size:
            raise PerceptionError(f"ids: {len(ids)} lists for a batch of {views.batch_size}")
        rows = [torch.isin(views.segmentation[b], _ids_tensor(i, dev)) for b, i in enumerate(ids)]  # type: ignore[arg-type]
        return torch.stack(rows) & views.valid
    return torch.isin(views.segmentation, _ids_tensor(ids, dev)) & views.valid  # type: ignore[arg-type]


def camera_masks(segmentation: Any, ids: Sequence[int]) -> Tensor:
    """Bool masks (..., H, W) of the entity with these ids in camera segmentation images."""
    seg = torch.as_tensor(np.asarray(segmentation) if not isinstance(segmentation, Tensor) else segmentation)
    return torch.isin(seg.long(), _ids_tensor(ids, seg.device))


# -- grasp maps -------------------------------------------------------------------------------
def object_points(cloud: PointCloud, ids: Sequence[int], b: int = 0) -> np.ndarray:
    """(M, 3) the valid points of batch element ``b`` whose segmentation id is one of ``ids`` [m]."""
    xyz, _, seg = cloud.numpy(b)
    return xyz[np.isin(seg, list(ids))]


def grasp_width(points: np.ndarray, center: Sequence[float] | np.ndarray, yaw: float, band: float = 0.01) -> float:
    """The object's extent [m] along the closing direction of a grasp, near the line between the fingers.

    Args:
        points: (M, 3) the object's points [m] (from the fused cloud).
        center: the grasp centre (x, y[, z]) [m].
        yaw: TCP yaw [rad]; the fingers close along (sin yaw, −cos yaw).
        band: only points within ``band / 2`` of the closing line (along the pads) count [m].

    Returns:
        The width, or NaN if no point lies in the band.
    """
    if len(points) == 0:
        return math.nan
    d = points[:, :2] - np.asarray(center, dtype=float)[:2]
    closing = np.array([math.sin(yaw), -math.cos(yaw)])
    pads = np.array([math.cos(yaw), math.sin(yaw)])
    near = np.abs(d @ pads) <= band / 2
    if not near.any():
        return math.nan
    s = d[near] @ closing
    return float(s.max() - s.min())


def is_square_footprint(points: np.ndarray, ratio: float = 0.8, top_band: float = 0.005) -> bool:
    """True if the object's top face is about as long as it is wide (a square or a disc).

    Uses the spread (square root of the covariance eigenvalues) of the points within ``top_band`` [m]
    of the object's highest point; square if the smaller spread is at least ``ratio`` of the larger.
    """
    if len(points) < 3:
        return False
    top = points[points[:, 2] >= points[:, 2].max() - top_band][:, :2]
    if len(top) < 3:
        return False
    ev = np.linalg.eigvalsh(np.cov(top.T))
    return bool(math.sqrt(max(ev[0], 0.0) / max(ev[1], 1e-12)) >= ratio)


def grasp_candidates(yaw: float, square: bool) -> list[float]:
    """The executed yaw and its symmetric alternatives not already implied by the double angle (yaw + π)."""
    return [yaw, yaw + math.pi / 2] if square else [yaw]


def grasp_maps(
    mask: Tensor,
    center: Sequence[float] | np.ndarray,
    yaws: Sequence[float],
    widths: Sequence[float],
    workspace: Workspace = DEFAULT_WORKSPACE,
    sigma_along: float = 3.0,
    sigma_across: float = 1.0,
    max_width: float = MAX_WIDTH,
    alternative_quality: float = 0.8,
) -> tuple[Tensor, Tensor]:
    """Planar grasp maps over the top view for one object, from grasps at one centre.

    Each candidate yaw draws an oriented Gaussian at ``center``: ``sigma_along`` [px] along the
    pads (sliding the grasp that way keeps it good), ``sigma_across`` [px] along the closing
    direction; the alternatives' peaks are ``alternative_quality`` (the demonstration chose the
    first one, e.g. to keep the hand clear of neighbours). The quality is the maximum over
    candidates, masked to the object; every object pixel gets the angle (cos 2θ, sin 2θ) and the
    width of the candidate that is strongest there.

    Args:
        mask: (S, S) bool, the object in the top view.
        center: grasp centre (x, y[, z]) [m].
        yaws: candidate TCP yaws [rad] (the executed one first: it wins ties).
        widths: the object's width across each candidate's fingers [m] (NaN: unknown, map 0).
        workspace: the views' box.
        sigma_along, sigma_across: Gaussian widths [px] (the mean top-view pixel size converts them).
        max_width: the width that maps to 1 [m].
        alternative_quality: peak quality of the candidates after the first, in (0, 1].

    Returns:
        maps (4, S, S) in :data:`GRASP_CHANNELS` order, and weight (S, S): 1 on the object (where the
        maps are supervised), 0 elsewhere.
    """
    if len(yaws) == 0 or len(yaws) != len(widths):
        raise PerceptionError(f"grasp_maps: need as many widths as yaws (≥ 1); got {len(yaws)}, {len(widths)}")
    S = int(mask.shape[-1])
    dev = mask.device
    lo, hi = workspace.bounds(1, dev)
    pixel = float(((hi - lo)[0, :2] / S).mean())  # [m] top-view pixel, x and y averaged
    world = pixel_to_world(pixel_centers(S, dev), torch.zeros(S, S, device=dev), "top", workspace.select(0), S)
    d = world[..., :2] - torch.as_tensor(list(center)[:2], dtype=torch.float32, device=dev)
    if not 0 < alternative_quality <= 1:
        raise PerceptionError(f"alternative_quality: expected a value in (0, 1], got {alternative_quality}")
    strength = []
    for i, yaw in enumerate(yaws):
        pads = torch.tensor([math.cos(yaw), math.sin(yaw)], device=dev)
        closing = torch.tensor([math.sin(yaw), -math.cos(yaw)], device=dev)
        a, c = d @ pads / (sigma_along * pixel), d @ closing / (sigma_across * pixel)
        strength.append(torch.exp(-0.5 * (a**2 + c**2)) * (1.0 if i == 0 else alternative_quality))
    g = torch.stack(strength)  # (C, S, S)
    best = g.argmax(dim=0)  # first candidate on ties
    quality = g.max(dim=0).values
    angle = torch.as_tensor([2 * y for y in yaws], dtype=torch.float32, device=dev)[best]
    width = torch.as_tensor([0.0 if not math.isfinite(w) else w / max_width for w in widths], device=dev)
    m = mask.float()
    maps = torch.stack([quality * m, torch.cos(angle) * m, torch.sin(angle) * m, width[best].clamp(0, 1) * m])
    return maps, m


def decode_grasp(maps: Tensor, views: Views | None = None, max_width: float = MAX_WIDTH, b: int = 0) -> dict[str, Any]:
    """The best grasp of top-view grasp maps (4, S, S), in :data:`GRASP_CHANNELS` order.

    Returns:
        ``pixel`` (row, col), ``quality``, ``yaw`` in [0, π) [rad], ``width`` [m] and, given the
        views (element ``b``), ``point``: the world point the top view sees there [m].
    """
    q = maps[0]
    row, col = divmod(int(q.reshape(-1).argmax()), q.shape[-1])
    out: dict[str, Any] = {
        "pixel": (row, col),
        "quality": float(q[row, col]),
        "yaw": (0.5 * math.atan2(float(maps[2, row, col]), float(maps[1, row, col]))) % math.pi,
        "width": float(maps[3, row, col]) * max_width,
    }
    if views is not None:
        out["point"] = views.xyz[b, 0, :, row, col].cpu().numpy()
    return out
