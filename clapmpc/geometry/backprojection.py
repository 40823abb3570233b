"""Depth images back to world points: back-projection through the intrinsics, and depth edges.

Camera convention (OpenCV, as :mod:`clapmpc.sim.cameras` renders): ``T_world_cam`` maps camera-frame
points (x right, y down, z forward) to the world; ``K`` is the 3×3 intrinsic matrix [px]; depth is
the distance along the optical axis [m]. A depth of 0, ``inf`` or at least ``far`` is a pixel with no
return (invalid); a NaN or negative depth is bad input.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

from clapmpc.errors import PerceptionError
from clapmpc.geometry.tensors import as_tensor

FAR_CLIP = 10.0  # [m] depth at or beyond this is "no return" (MuJoCo renders its far plane, ~100 m here)


_PIXELS: dict[tuple[int, int, int, str], Tensor] = {}


def _pixels(h: int, w: int, stride: int, device: torch.device) -> Tensor:
    """Homogeneous pixel coordinates (h', w', 3) of the sampled pixels (pixel centres at integers)."""
    key = (h, w, stride, str(device))
    if key not in _PIXELS:
        v, u = torch.meshgrid(
            torch.arange(0, h, stride, dtype=torch.float32, device=device),
            torch.arange(0, w, stride, dtype=torch.float32, device=device),
            indexing="ij",
        )
        _PIXELS[key] = torch.stack([u, v, torch.ones_like(u)], dim=-1)
    return _PIXELS[key]


def backproject(
    depth: Any,
    K: Any,
    T_world_cam: Any,
    far: float = FAR_CLIP,
    stride: int = 1,
    edge_threshold: float | None = None,
    device: torch.device | str | None = None,
) -> tuple[Tensor, Tensor]:
    """World points of every depth pixel.

    Args:
        depth: (..., H, W) depth along the optical axis [m].
        K: (..., 3, 3) intrinsics [px], leading dims as ``depth``'s (or broadcastable).
        T_world_cam: (..., 4, 4) camera poses (OpenCV convention).
        far: depth at or beyond this [m] (and 0) marks a pixel invalid.
        stride: keep every ``stride``-th row and column.
        edge_threshold: if given, pixels at depth discontinuities are invalid (see :func:`depth_edges`):
            rendered and real RGB-D alike blend colours there, which paints halos on the background.
        device: where to compute (default: ``depth``'s device, CPU for numpy).

    Returns:
        xyz (..., H', W', 3) float32 world points [m] and valid (..., H', W') bool.

    Raises:
        PerceptionError: NaN or negative depth, or shapes that do not fit.
    """
    d = as_tensor(depth, "depth", device).float()
    dev = d.device
    Kt = as_tensor(K, "K", dev).double()
    T = as_tensor(T_world_cam, "T_world_cam", dev).double()
    if d.ndim < 2:
        raise PerceptionError(f"depth: expected shape (..., H, W), got {tuple(d.shape)}")
    if Kt.shape[-2:] != (3, 3) or T.shape[-2:] != (4, 4):
        raise PerceptionError(
            f"K must be (..., 3, 3) and T_world_cam (..., 4, 4); got {tuple(Kt.shape)}, {tuple(T.shape)}"
        )
    lead = d.shape[:-2]
    try:
        Kt = Kt.expand(*lead, 3, 3)
        T = T.expand(*lead, 4, 4)
    except RuntimeError:
        raise PerceptionError(
            f"depth {tuple(d.shape)}, K {tuple(Kt.shape)} and T_world_cam {tuple(T.shape)}: leading dims differ"
        ) from None
    if stride < 1:
        raise PerceptionError(f"stride: expected an integer ≥ 1, got {stride}")
    if bool(torch.isnan(d).any()):
        raise PerceptionError("depth: contains NaN (expected 0 or ≥ far for pixels without a return)")
    if bool((d < 0).any()):
        raise PerceptionError(f"depth: contains negative values (min {float(d.min()):.4g} m)")
    try:
        M = (T[..., :3, :3] @ torch.linalg.inv(Kt)).float()  # pixel → world ray, per camera
    except RuntimeError:
        raise PerceptionError("K: not invertible") from None
    t = T[..., :3, 3].float()
    h, w = d.shape[-2:]
    d = d[..., ::stride, ::stride]
    pix = _pixels(h, w, stride, dev)  # (h', w', 3)
    rays = torch.einsum("...ij,hwj->...hwi", M, pix)
    xyz = rays * d[..., None] + t[..., None, None, :]
    valid = (d > 0) & (d < far)
    if edge_threshold is not None:
        valid = valid & ~depth_edges(d, edge_threshold, far)
    return xyz, valid


def depth_edges(depth: Tensor, threshold: float = 0.03, far: float = FAR_CLIP) -> Tensor:
    """(..., H, W) bool: pixels on either side of a depth discontinuity.

    A pixel is an edge if its depth and a 4-neighbour's differ by more than ``threshold`` times the
    nearer of the two (a relative jump: 0.03 keeps a table seen at a grazing 25° at 1.5 m, about
    1.3 % per pixel, and catches an object's silhouette against the table behind it), or if that
    neighbour has no return.
    """
    d = depth
    ok = (d > 0) & (d < far)
    edge = torch.zeros_like(ok)
    for dim in (-1, -2):
        n = d.shape[dim]
        if n < 2:
            continue
        a, b = d.narrow(dim, 0, n - 1), d.narrow(dim, 1, n - 1)
        both = ok.narrow(dim, 0, n - 1) & ok.narrow(dim, 1, n - 1)
        jump = ~both | ((a - b).abs() > threshold * torch.minimum(a, b))
        edge.narrow(dim, 0, n - 1).logical_or_(jump)
        edge.narrow(dim, 1, n - 1).logical_or_(jump)
    return edge & ok


_RAYS: dict[tuple[tuple[int, int], bytes, bytes], tuple[np.ndarray, np.ndarray]] = {}
_RAYS_KEPT = 16  # cameras whose rays are kept (fixed cameras repeat their K and pose every call)


def camera_points(
    depth: np.ndarray,
    K: np.ndarray,
    T_world_cam: np.ndarray,
    far: float = FAR_CLIP,
    box: tuple[np.ndarray, np.ndarray] | None = None,
    cache: bool = True,
) -> np.ndarray:
    """World points [m] (N×3 float64) of one camera's pixels with a return, as :func:`backproject` gives them
    (only those inside ``box``, (lo, hi), if given).

    The NumPy path for a cloud that needs neither colours nor batches (the perceived world's): the
    rays of a camera are computed once per intrinsics and pose (kept unless ``cache`` is false: a
    camera that moves, the wrist's), and only pixels with a return are scaled.

    Raises:
        PerceptionError: NaN or negative depth, or a K that is not invertible.
    """
    d = np.asarray(depth, dtype=np.float32)
    if d.ndim != 2:
        raise PerceptionError(f"depth: expected shape (H, W), got {d.shape}")
    if np.isnan(d).any():
        raise PerceptionError("depth: contains NaN (expected 0 or ≥ far for pixels without a return)")
    if (d < 0).any():
        raise PerceptionError(f"depth: contains negative values (min {float(d.min()):.4g} m)")
    K = np.asarray(K, dtype=np.float64)
    T = np.asarray(T_world_cam, dtype=np.float64)
    if not cache:
        rays, t = _rays(d.shape, K, T)
    else:
        key = (d.shape, K.tobytes(), T.tobytes())
        if key not in _RAYS:
            if len(_RAYS) >= _RAYS_KEPT:
                _RAYS.clear()
            _RAYS[key] = _rays(d.shape, K, T)
        rays, t = _RAYS[key]
    flat = d.ravel()
    hit = np.flatnonzero((flat > 0) & (flat < far))
    z = flat[hit]
    xyz = [rays[k, hit] * z + t[k] for k in range(3)]
    if box is not None:
        keep = np.ones(len(hit), dtype=bool)
        for k in range(3):
            keep &= (xyz[k] >= box[0][k]) & (xyz[k] <= box[1][k])
        xyz = [c[keep] for c in xyz]
    return np.stack(xyz, axis=1).astype(np.float64)


def _rays(shape: tuple[int, ...], K: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3, H·W) world direction per pixel, scaled to unit depth, and the camera's position (float32)."""
    try:
        M = T[:3, :3] @ np.linalg.inv(K)
    except np.linalg.LinAlgError:
        raise PerceptionError("K: not invertible") from None
    v, u = np.mgrid[0 : shape[0], 0 : shape[1]]
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
    return np.ascontiguousarray((pix @ M.T).T, dtype=np.float32), T[:3, 3].astype(np.float32)
