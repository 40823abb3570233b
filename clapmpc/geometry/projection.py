"""The canonical views' layout (views, channels, axes) and the orthographic projection to their pixels.

The views' axes (which box axis runs along image columns and rows, and which is depth) follow the
table in :mod:`clapmpc.geometry.views`; :func:`world_to_pixel` and :func:`pixel_to_world` map
points both ways, and :func:`empty_images` is what a view that sees nothing holds.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from clapmpc.errors import PerceptionError
from clapmpc.geometry.tensors import float_tensor
from clapmpc.geometry.workspace import Workspace

VIEWS = ("top", "front", "left")
CHANNELS = ("r", "g", "b", "depth", "x", "y", "z")
NUM_CHANNELS = len(CHANNELS)
RGB = slice(0, 3)  # channel slices of a view image
DEPTH = 3
XYZ = slice(4, 7)
DEFAULT_SIZE = 96  # [px] side of a canonical view

# per view (in VIEWS order): the box axis along image columns and rows, whether it runs hi → lo,
# and the depth axis (the viewer always stands on the hi side, so depth = 1 − box coordinate)
U_AXIS = (1, 1, 0)
U_REVERSED = (False, False, True)
V_AXIS = (0, 2, 2)
V_REVERSED = (False, True, True)
DEPTH_AXIS = (2, 0, 1)


def view_index(view: int | str) -> int:
    """Index of a view in :data:`VIEWS` from its name or index."""
    if isinstance(view, str):
        if view not in VIEWS:
            raise PerceptionError(f"unknown view {view!r}; views: {', '.join(VIEWS)}")
        return VIEWS.index(view)
    if not 0 <= int(view) < len(VIEWS):
        raise PerceptionError(f"view index {view} out of range 0..{len(VIEWS) - 1}")
    return int(view)


_SELECT: dict[str, tuple[Tensor, Tensor]] = {}


def _selection(device: torch.device) -> tuple[Tensor, Tensor]:
    """The view geometry as one affine map of box coordinates: (u, v, depth) of view k = s @ M[:, 3k:3k+3] + b.

    u and v are in [0, 1] across the view (multiply by S for pixels), depth is 1 − s on the depth axis.
    """
    key = str(device)
    if key not in _SELECT:
        M = torch.zeros(3, 3 * len(VIEWS))
        b = torch.zeros(3 * len(VIEWS))
        for k in range(len(VIEWS)):
            for j, (axis, reversed_) in enumerate(
                ((U_AXIS[k], U_REVERSED[k]), (V_AXIS[k], V_REVERSED[k]), (DEPTH_AXIS[k], True))
            ):
                M[axis, 3 * k + j] = -1.0 if reversed_ else 1.0
                b[3 * k + j] = 1.0 if reversed_ else 0.0
        _SELECT[key] = (M.to(device), b.to(device))
    return _SELECT[key]


def _view_coords(s: Tensor) -> Tensor:
    """(..., 3 views, 3): normalized (u, v, depth) in [0, 1] of box coordinates s (..., 3)."""
    M, b = _selection(s.device)
    return (s @ M + b).reshape(*s.shape[:-1], len(VIEWS), 3)


def world_to_pixel(points: Tensor, workspace: Workspace, size: int = DEFAULT_SIZE) -> tuple[Tensor, Tensor]:
    """Where world points fall in every canonical view.

    Args:
        points: (..., 3) world points [m]; with a batch of boxes the first dim is the batch.
        workspace: the box of the views.
        size: S, the views' side [px].

    Returns:
        uv (..., 3, 2) continuous pixel coordinates (column, row; pixel centres at integers) and
        depth (..., 3) normalized depth along each view axis (0 at the viewer's face).
    """
    p = float_tensor(points, "points", None)
    c = _view_coords(workspace.normalize(p))
    return c[..., :2] * size - 0.5, c[..., 2]


def pixel_to_world(
    uv: Tensor, depth: Tensor, view: int | str, workspace: Workspace, size: int = DEFAULT_SIZE
) -> Tensor:
    """World points [m] of pixels of one view at a normalized depth (the inverse of :func:`world_to_pixel`).

    Args:
        uv: (..., 2) continuous pixel coordinates (column, row).
        depth: (...) normalized depth along the view axis (0 at the viewer's face, 1 at the far face).
        view: a name in :data:`VIEWS` or its index.
        workspace: the box of the views (a batch of boxes needs uv's first dim to be the batch).
        size: S [px].
    """
    k = view_index(view)
    uv = float_tensor(uv, "uv", None)
    d = float_tensor(depth, "depth", uv.device)
    au = (uv[..., 0] + 0.5) / size
    av = (uv[..., 1] + 0.5) / size
    s = torch.empty((*uv.shape[:-1], 3), device=uv.device)
    s[..., U_AXIS[k]] = 1.0 - au if U_REVERSED[k] else au
    s[..., V_AXIS[k]] = 1.0 - av if V_REVERSED[k] else av
    s[..., DEPTH_AXIS[k]] = 1.0 - d
    return workspace.denormalize(s)


def pixel_centers(size: int, device: torch.device | str | None = None) -> Tensor:
    """(S, S, 2) continuous (u, v) coordinates of every pixel centre, indexed [row, column]."""
    r = torch.arange(size, dtype=torch.float32, device=device)
    v, u = torch.meshgrid(r, r, indexing="ij")
    return torch.stack([u, v], dim=-1)


_BACKGROUND: dict[tuple[Any, ...], Tensor] = {}


def background_xyz(workspace: Workspace, batch: int, size: int, device: torch.device | str | None = None) -> Tensor:
    """(B, 3, S, S, 3) world XYZ of each pixel ray's far end on the box (the value of empty pixels)."""
    if workspace.batch_size is None:  # one box: cached (a few boxes are used over and over)
        dev = torch.device(device) if device is not None else workspace.device
        key = (tuple(workspace.lo.tolist()), tuple(workspace.hi.tolist()), size, str(dev))
        if key not in _BACKGROUND:
            if len(_BACKGROUND) > 16:
                _BACKGROUND.clear()
            _BACKGROUND[key] = _background(workspace, 1, size, dev)
        return _BACKGROUND[key].expand(batch, -1, -1, -1, -1)
    return _background(workspace, batch, size, device)


_EMPTY: dict[tuple[Any, ...], Tensor] = {}


def empty_images(workspace: Workspace, batch: int, size: int, device: torch.device | str | None = None) -> Tensor:
    """(B, 3, 7, S, S) views that see nothing: RGB 0, depth 1, XYZ at each ray's far end (read-only for one box)."""
    dev = torch.device(device) if device is not None else workspace.device
    key = (tuple(workspace.lo.tolist()), tuple(workspace.hi.tolist()), size, str(dev))
    if workspace.batch_size is None and key in _EMPTY:
        return _EMPTY[key].expand(batch, -1, -1, -1, -1)
    b = 1 if workspace.batch_size is None else batch
    out = torch.zeros(b, len(VIEWS), NUM_CHANNELS, size, size, device=dev)
    out[:, :, DEPTH] = 1.0
    out[:, :, XYZ] = background_xyz(workspace, b, size, dev).permute(0, 1, 4, 2, 3)
    if workspace.batch_size is None:
        if len(_EMPTY) > 16:
            _EMPTY.clear()
        _EMPTY[key] = out
        return out.expand(batch, -1, -1, -1, -1)
    return out


def _background(workspace: Workspace, batch: int, size: int, device: torch.device | str | None) -> Tensor:
    lo, hi = workspace.bounds(batch, device)
    uv = pixel_centers(size, lo.device)
    a = (uv + 0.5) / size  # (S, S, 2)
    out = torch.empty(batch, len(VIEWS), size, size, 3, device=lo.device)
    for k in range(len(VIEWS)):
        s = torch.empty(size, size, 3, device=lo.device)
        s[..., U_AXIS[k]] = 1.0 - a[..., 0] if U_REVERSED[k] else a[..., 0]
        s[..., V_AXIS[k]] = 1.0 - a[..., 1] if V_REVERSED[k] else a[..., 1]
        s[..., DEPTH_AXIS[k]] = 0.0  # depth 1 ⇔ box coordinate 0 on the depth axis
        out[:, k] = lo[:, None, None] + s * (hi - lo)[:, None, None]
    return out
