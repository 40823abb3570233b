"""The workspace box and the canonical orthographic views of a fused cloud (batched, pure PyTorch).

Three views look at the workspace box from outside, each from the middle of one face, as an
orthographic camera standing on that side would (images are not mirrored):

    view    viewer stands at     image columns (u, →)   image rows (v, ↓)          looks along
    top     +z (above)           +y, lo → hi            +x, lo → hi (robot at top)  −z
    front   +x (as cam/front)    +y, lo → hi            z, hi → lo (up is up)       −x
    left    +y (as cam/left)     x, hi → lo             z, hi → lo                  −y

Top and front share their columns (third-angle drawing). Every view is S×S pixels spanning its
face of the box, so pixels are square only where the face is. Continuous pixel coordinates put the
centre of pixel (row i, column j) at (u, v) = (j, i).

Each pixel carries :data:`CHANNELS` in this order: RGB in [0, 1] (3), the depth along the view axis
normalized by the box's extent on that axis, 0 at the viewer's face and 1 at the far face (1), and
the world XYZ of the point seen [m] (3). The nearest point to the viewer wins (z-buffer; ties go to
the lowest point index, so rendering is deterministic). An empty pixel has RGB 0, depth 1 and the
XYZ of its ray's far end on the box, and ``valid`` False. One pass of hole filling gives an empty
pixel with at least ``min_neighbors`` valid 8-neighbours the values of the nearest one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from clapmpc.errors import PerceptionError
from clapmpc.geometry.pointcloud import PointCloud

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

_DEPTH_LEVELS = 1 << 20  # z-buffer depth quantization (a micrometre over a metre)


def view_index(view: int | str) -> int:
    """Index of a view in :data:`VIEWS` from its name or index."""
    if isinstance(view, str):
        if view not in VIEWS:
            raise PerceptionError(f"unknown view {view!r}; views: {', '.join(VIEWS)}")
        return VIEWS.index(view)
    if not 0 <= int(view) < len(VIEWS):
        raise PerceptionError(f"view index {view} out of range 0..{len(VIEWS) - 1}")
    return int(view)


class Workspace:
    """An axis-aligned box in the world frame [m]: one box, or one per batch element.

    Args:
        lo: (3,) or (B, 3) lower corner [m].
        hi: same shape, upper corner [m]; ``hi > lo`` on every axis.
        device: where the bounds live (default CPU, or the tensors' device).

    Raises:
        PerceptionError: shapes that differ or are not (3,) / (B, 3), non-finite bounds, lo ≥ hi.
    """

    __slots__ = ("_scalars", "hi", "lo")
    lo: Tensor
    hi: Tensor
    _scalars: tuple[float, ...] | None

    def __init__(self, lo: Any, hi: Any, device: torch.device | str | None = None):
        lo_t = _float_tensor(lo, "Workspace.lo", device)
        hi_t = _float_tensor(hi, "Workspace.hi", lo_t.device)
        if lo_t.shape != hi_t.shape or lo_t.shape[-1:] != (3,) or lo_t.ndim not in (1, 2):
            raise PerceptionError(
                f"Workspace: lo and hi must both be (3,) or (B, 3), got {tuple(lo_t.shape)} and {tuple(hi_t.shape)}"
            )
        if not bool(torch.isfinite(lo_t).all() and torch.isfinite(hi_t).all()):
            raise PerceptionError("Workspace: bounds must be finite")
        if not bool((hi_t > lo_t).all()):
            bad = (hi_t <= lo_t).nonzero()[0].tolist()
            raise PerceptionError(
                f"Workspace: lo must be < hi on every axis; got lo {lo_t.tolist()}, hi {hi_t.tolist()} (at {bad})"
            )
        object.__setattr__(self, "lo", lo_t)
        object.__setattr__(self, "hi", hi_t)
        object.__setattr__(self, "_scalars", tuple(lo_t.tolist() + hi_t.tolist()) if lo_t.ndim == 1 else None)

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("Workspace is immutable")

    @classmethod
    def around(cls, center: Any, half_extent: Any) -> Workspace:
        """The box ``center ± half_extent`` (both (3,) / (B, 3) or scalars for the half extent) [m]."""
        c = _float_tensor(center, "center", None)
        h = _float_tensor(half_extent, "half_extent", c.device)
        if not bool((h > 0).all()):
            raise PerceptionError(f"half_extent: expected > 0 m, got {h.tolist()}")
        return cls(c - h, c + h)

    @classmethod
    def from_roi(cls, roi: Any) -> Workspace:
        """From an intent's ROI: (2, 3) or (B, 2, 3) rows lo, hi [m]."""
        r = _float_tensor(roi, "roi", None)
        if r.shape[-2:] != (2, 3):
            raise PerceptionError(f"roi: expected shape (2, 3) or (B, 2, 3), got {tuple(r.shape)}")
        return cls(r[..., 0, :], r[..., 1, :])

    @property
    def batch_size(self) -> int | None:
        """B for a batch of boxes, None for one box shared by any batch."""
        return int(self.lo.shape[0]) if self.lo.ndim == 2 else None

    @property
    def device(self) -> torch.device:
        return self.lo.device

    @property
    def center(self) -> Tensor:
        return (self.lo + self.hi) / 2

    @property
    def extent(self) -> Tensor:
        """Side lengths [m]."""
        return self.hi - self.lo

    def bounds(self, batch: int, device: torch.device | str | None = None) -> tuple[Tensor, Tensor]:
        """(B, 3) lo and hi for a batch of ``batch`` elements (a single box is repeated)."""
        lo, hi = self.lo, self.hi
        if device is not None:
            lo, hi = lo.to(device), hi.to(device)
        if lo.ndim == 1:
            return lo.expand(batch, 3), hi.expand(batch, 3)
        if lo.shape[0] != batch:
            raise PerceptionError(f"Workspace holds {lo.shape[0]} boxes but the batch has {batch} elements")
        return lo, hi

    def _lo_hi_for(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """lo, hi shaped to broadcast against ``points`` (..., 3) whose first dim is the batch."""
        lo, hi = self.lo.to(points.device), self.hi.to(points.device)
        if lo.ndim == 2:
            if points.ndim < 2 or points.shape[0] != lo.shape[0]:
                raise PerceptionError(
                    f"points {tuple(points.shape)}: a batch of {lo.shape[0]} boxes needs (B, ..., 3) points"
                )
            shape = (lo.shape[0],) + (1,) * (points.ndim - 2) + (3,)
            lo, hi = lo.reshape(shape), hi.reshape(shape)
        return lo, hi

    def normalize(self, points: Tensor) -> Tensor:
        """Box coordinates of world points (..., 3): 0 at ``lo``, 1 at ``hi``."""
        lo, hi = self._lo_hi_for(points)
        return (points - lo) / (hi - lo)

    def denormalize(self, s: Tensor) -> Tensor:
        """World points [m] of box coordinates (..., 3)."""
        lo, hi = self._lo_hi_for(s)
        return lo + s * (hi - lo)

    def contains(self, points: Tensor) -> Tensor:
        """(...,) bool: which points (..., 3) lie in the box (faces included)."""
        if self._scalars is not None:  # one box: six comparisons against numbers (twice as fast)
            x0, y0, z0, x1, y1, z1 = self._scalars
            x, y, z = points.unbind(dim=-1)
            return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1) & (z >= z0) & (z <= z1)
        lo, hi = self._lo_hi_for(points)
        return ((points >= lo) & (points <= hi)).all(dim=-1)

    def scaled(self, scale: float | Sequence[float] | Tensor, center: Any | None = None) -> Workspace:
        """A box ``scale`` times this one's extent (one factor or per axis), centred on ``center``.

        ``center`` (3,) or (B, 3) defaults to this box's centre; a batch of centres gives a batch of
        boxes. This is the zoom of a coarse-to-fine stage.
        """
        k = _float_tensor(scale, "scale", self.device)
        if not bool((k > 0).all()):
            raise PerceptionError(f"scale: expected > 0, got {k.tolist()}")
        c = self.center if center is None else _float_tensor(center, "center", self.device)
        half = self.extent * k / 2
        return Workspace(c - half, c + half)

    def select(self, b: int) -> Workspace:
        """The box of batch element ``b`` (a single box is returned as is)."""
        return self if self.lo.ndim == 1 else Workspace(self.lo[b], self.hi[b])

    def to(self, device: torch.device | str) -> Workspace:
        """This box on ``device`` (itself if it is there already)."""
        if self.lo.device == torch.device(device):
            return self
        return Workspace(self.lo.to(device), self.hi.to(device))

    def __repr__(self) -> str:
        def fmt(t: Tensor) -> str:
            return "(" + ", ".join(f"{v:.3f}" for v in t.tolist()) + ")"

        if self.lo.ndim == 1:
            return f"Workspace(lo={fmt(self.lo)}, hi={fmt(self.hi)})"
        return f"Workspace(batch={self.lo.shape[0]}, lo[0]={fmt(self.lo[0])}, hi[0]={fmt(self.hi[0])})"


def _float_tensor(x: Any, name: str, device: torch.device | str | None) -> Tensor:
    try:
        t = x if isinstance(x, Tensor) else torch.as_tensor(np.asarray(x, dtype=np.float32))
    except (TypeError, ValueError) as exc:
        raise PerceptionError(f"{name}: not a numeric array ({exc})") from None
    return t.to(device=device if device is not None else t.device, dtype=torch.float32)


# Holds everything the tasks' planners must see: objects and bins (x 0.32…1.0, y −0.37…0.29 m),
# the cabinets (up to 0.48 m tall, drawers pulled out to x 0.51 m), lifted objects, and the TCP
# targets (the Panda's home at z 0.49 m). The table top (z = 0) is inside, the robot's base is not.
DEFAULT_WORKSPACE = Workspace((0.12, -0.48, -0.02), (1.08, 0.48, 0.54))


@dataclass(frozen=True, eq=False)
class Views:
    """Canonical views of a batch.

    Attributes:
        images: (B, 3, 7, S, S) float32; views in :data:`VIEWS` order, channels :data:`CHANNELS`.
        valid: (B, 3, S, S) bool, pixels that see a point (after hole filling).
        segmentation: (B, 3, S, S) int64 segmentation id of the point seen, -1 where empty.
        workspace: the box the views were rendered from.
    """

    images: Tensor
    valid: Tensor
    segmentation: Tensor
    workspace: Workspace

    @property
    def batch_size(self) -> int:
        return int(self.images.shape[0])

    @property
    def size(self) -> int:
        return int(self.images.shape[-1])

    @property
    def rgb(self) -> Tensor:
        """(B, 3, 3, S, S) colour in [0, 1]."""
        return self.images[:, :, RGB]

    @property
    def depth(self) -> Tensor:
        """(B, 3, S, S) normalized depth along each view's axis, 0 at the viewer's face, 1 at the far face."""
        return self.images[:, :, DEPTH]

    @property
    def xyz(self) -> Tensor:
        """(B, 3, 3, S, S) world coordinates [m]."""
        return self.images[:, :, XYZ]

    def normalized(self) -> Tensor:
        """(B, 3, 7, S, S) images with XYZ mapped to [−1, 1] in the workspace box (network input)."""
        out = self.images.clone()
        out[:, :, XYZ] = 2 * _normalize_channels(self.xyz, self.workspace, dim=2) - 1
        return out

    def to(self, device: torch.device | str) -> Views:
        return Views(
            self.images.to(device), self.valid.to(device), self.segmentation.to(device), self.workspace.to(device)
        )

    def __repr__(self) -> str:
        return f"Views(batch={self.batch_size}, size={self.size}, views={VIEWS}, {self.workspace})"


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
    p = _float_tensor(points, "points", None)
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
    uv = _float_tensor(uv, "uv", None)
    d = _float_tensor(depth, "depth", uv.device)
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


def render_views(
    cloud: PointCloud,
    workspace: Workspace | None = None,
    size: int = DEFAULT_SIZE,
    fill_holes: bool = True,
    min_neighbors: int = 5,
    splat: int = 0,
    allow_empty: bool = False,
) -> Views:
    """Orthographic top, front and left views of the cloud's points inside the workspace box.

    Args:
        cloud: the fused clouds (B elements).
        workspace: the box (one, or one per element); default :data:`DEFAULT_WORKSPACE`.
        size: S [px].
        fill_holes: fill empty pixels surrounded by valid ones (see the module docstring).
        min_neighbors: valid 8-neighbours an empty pixel needs to be filled.
        splat: each point also covers the pixels within this many pixels of its own (a square),
            with its depth: for views finer than the cloud's point spacing (a zoomed box). Costs
            (2·splat + 1)² times the z-buffer work.
        allow_empty: if False, a batch element with no valid point inside its box is an error.

    Returns:
        :class:`Views` on the cloud's device.

    Raises:
        PerceptionError: an element without points in its box (unless ``allow_empty``), a bad size.
    """
    ws = DEFAULT_WORKSPACE if workspace is None else workspace
    if size < 1 or splat < 0:
        raise PerceptionError(f"size must be ≥ 1 px and splat ≥ 0 px; got {size}, {splat}")
    B, N = cloud.valid.shape
    dev = cloud.device
    V, S = len(VIEWS), size
    inside = cloud.valid & ws.contains(cloud.xyz)
    if not allow_empty:
        empty = (inside.sum(dim=1) == 0).nonzero().flatten().tolist()
        if empty:
            raise PerceptionError(f"render_views: batch elements {empty} have no valid point inside {ws}")
    total = B * V * S * S
    idx = inside.reshape(-1).nonzero().squeeze(1)  # the points inside, compacted: (M,) flat indices
    M = int(idx.numel())
    never = torch.iinfo(torch.int64).max
    zbuf = torch.full((total + 1,), never, dtype=torch.int64, device=dev)  # + a slot for splats off the image
    if M:
        element = torch.div(idx, N, rounding_mode="floor")
        lo, hi = ws.bounds(B, dev)
        inv = 1.0 / (hi - lo)
        xyz = cloud.xyz.reshape(B * N, 3).index_select(0, idx)
        if ws.batch_size is None:
            s = (xyz - lo[0]) * inv[0]  # (M, 3) box coordinates
        else:
            s = (xyz - lo.index_select(0, element)) * inv.index_select(0, element)
        cell = (s * S).long().clamp_(max=S - 1)  # (M, 3) pixel index along x, y, z (truncation: floor here)
        flipped = (S - 1) - cell
        level = torch.mul(s, -_DEPTH_LEVELS).add_(_DEPTH_LEVELS).long()  # depth 1 − s, quantized
        image0 = element * (V * S * S)
        order = torch.arange(M, device=dev)
        for k in range(V):  # nearest point wins, then the lowest index
            rows = (flipped if V_REVERSED[k] else cell)[:, V_AXIS[k]]
            cols = (flipped if U_REVERSED[k] else cell)[:, U_AXIS[k]]
            key = level[:, DEPTH_AXIS[k]] * M + order
            if splat == 0:
                zbuf.scatter_reduce_(0, image0 + (k * S * S) + rows * S + cols, key, "amin")
                continue
            for dy in range(-splat, splat + 1):
                for dx in range(-splat, splat + 1):
                    r, c = rows + dy, cols + dx
                    pixel = image0 + (k * S * S) + r * S + c
                    pixel = torch.where((r >= 0) & (r < S) & (c >= 0) & (c < S), pixel, total)  # off the image
                    zbuf.scatter_reduce_(0, pixel, key, "amin")
    zbuf = zbuf[:total]
    hit = zbuf != never
    images = empty_images(ws, B, S, dev).clone()  # (B, V, 7, S, S): black, depth 1, XYZ at the far face
    seg = torch.full((B * V, S * S), -1, dtype=torch.int64, device=dev)
    hits = hit.nonzero().squeeze(1)
    if M and hits.numel():
        key = zbuf.index_select(0, hits)
        level = torch.div(key, M, rounding_mode="floor")
        winner = idx.index_select(0, key - level * M)  # flat point index
        values = torch.cat(
            [
                cloud.rgb.reshape(B * N, 3).index_select(0, winner),
                (level.float() / _DEPTH_LEVELS)[:, None],  # depth, quantized to 2^-20 of the box
                cloud.xyz.reshape(B * N, 3).index_select(0, winner),
            ],
            dim=1,
        )
        image, pixel = torch.div(hits, S * S, rounding_mode="floor"), hits % (S * S)
        images.view(B * V, NUM_CHANNELS, S * S)[image, :, pixel] = values
        seg[image, pixel] = cloud.segmentation.reshape(B * N).index_select(0, winner)
    seg = seg.view(B, V, S, S)
    valid = hit.view(B, V, S, S)
    if fill_holes:
        images, valid, seg = _fill_holes(images, valid, seg, min_neighbors)
    return Views(images, valid, seg, ws)


_NEIGHBOURS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


def _fill_holes(images: Tensor, valid: Tensor, seg: Tensor, min_neighbors: int) -> tuple[Tensor, Tensor, Tensor]:
    """One pass: an empty pixel with ≥ ``min_neighbors`` valid 8-neighbours takes the nearest one's values.

    Works in place on ``images`` and ``seg`` (fresh tensors of :func:`render_views`).
    """
    B, V, C, S, _ = images.shape
    n = B * V
    ok = valid.reshape(n, 1, S, S)
    padded = F.pad(ok.to(torch.uint8), (1, 1, 1, 1))[:, 0]
    across = padded[:, :, :-2] + padded[:, :, 1:-1] + padded[:, :, 2:]  # 3×3 box sum, separably
    count = (across[:, :-2] + across[:, 1:-1] + across[:, 2:])[:, None]
    holes = (~ok & (count >= min_neighbors)).reshape(-1).nonzero().squeeze(1)
    if holes.numel() == 0:
        return images, valid, seg
    image = torch.div(holes, S * S, rounding_mode="floor")
    pixel = holes - image * (S * S)
    r, c = torch.div(pixel, S, rounding_mode="floor"), pixel % S
    dy = torch.tensor([d[0] for d in _NEIGHBOURS], device=images.device)
    dx = torch.tensor([d[1] for d in _NEIGHBOURS], device=images.device)
    rr, cc = r[:, None] + dy, c[:, None] + dx  # (K, 8)
    inb = (rr >= 0) & (rr < S) & (cc >= 0) & (cc < S)
    neighbour = rr.clamp(0, S - 1) * S + cc.clamp(0, S - 1)
    flat = images.view(n, C, S * S)
    depth = flat[:, DEPTH][image[:, None], neighbour]
    usable = inb & ok.view(n, S * S)[image[:, None], neighbour]
    best = torch.where(usable, depth, math.inf).argmin(dim=1)  # nearest; the first of equals
    source = neighbour.gather(1, best[:, None])[:, 0]
    flat[image, :, pixel] = flat[image, :, source]
    seg_flat = seg.view(n, S * S)
    seg_flat[image, pixel] = seg_flat[image, source]
    filled = valid.clone()
    filled.view(n, S * S)[image, pixel] = True
    return images, filled, seg


def _normalize_channels(xyz: Tensor, workspace: Workspace, dim: int) -> Tensor:
    """Box coordinates in [0, 1] of XYZ stored along dimension ``dim`` (first dim is the batch)."""
    moved = xyz.movedim(dim, -1)
    return workspace.normalize(moved).movedim(-1, dim)


def position_embedding(
    xyz: Tensor, workspace: Workspace, num_freqs: int = 6, dim: int = -3, include_input: bool = True
) -> Tensor:
    """Sinusoidal 3D position features of world XYZ channels (e.g. ``views.xyz``).

    The coordinates are first mapped to p ∈ [−1, 1]³ in the box; the features, along ``dim``, are
    ``[p (3, if include_input), sin(2^0 π p) (3), cos(2^0 π p) (3), …, sin(2^{F−1} π p), cos(2^{F−1} π p)]``,
    so ``3 · (include_input + 2·num_freqs)`` channels.

    Args:
        xyz: world coordinates [m] with the 3 coordinates along ``dim`` (default: channels of images
            (..., 3, H, W)); with a batch of boxes the first dim is the batch.
        workspace: the box that normalizes them.
        num_freqs: F, the number of octaves.
        dim: the coordinate dimension.
        include_input: prepend p itself.
    """
    if num_freqs < 0:
        raise PerceptionError(f"num_freqs: expected ≥ 0, got {num_freqs}")
    if xyz.shape[dim] != 3:
        raise PerceptionError(f"xyz: dimension {dim} must hold the 3 coordinates, shape is {tuple(xyz.shape)}")
    p = 2 * _normalize_channels(xyz, workspace, dim) - 1
    parts = [p] if include_input else []
    for k in range(num_freqs):
        w = (2.0**k) * math.pi
        parts += [torch.sin(w * p), torch.cos(w * p)]
    if not parts:
        raise PerceptionError("position_embedding: no features (num_freqs = 0 and include_input False)")
    return torch.cat(parts, dim=dim)
