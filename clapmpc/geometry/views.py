"""The canonical orthographic views of a fused cloud: :class:`Views` and its z-buffer renderer (batched, PyTorch).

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

Beside this module: the box (:mod:`~clapmpc.geometry.workspace`), the views' layout and the
world ↔ pixel maps (:mod:`~clapmpc.geometry.projection`), hole filling
(:mod:`~clapmpc.geometry.hole_filling`) and position features (:mod:`~clapmpc.geometry.position_embedding`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from clapmpc.errors import PerceptionError
from clapmpc.geometry import hole_filling
from clapmpc.geometry.pointcloud import PointCloud
from clapmpc.geometry.position_embedding import normalize_channels
from clapmpc.geometry.projection import (
    DEFAULT_SIZE,
    DEPTH,
    DEPTH_AXIS,
    NUM_CHANNELS,
    RGB,
    U_AXIS,
    U_REVERSED,
    V_AXIS,
    V_REVERSED,
    VIEWS,
    XYZ,
    empty_images,
)
from clapmpc.geometry.workspace import DEFAULT_WORKSPACE, Workspace

_DEPTH_LEVELS = 1 << 20  # z-buffer depth quantization (a micrometre over a metre)
_NEVER = torch.iinfo(torch.int64).max  # the z-buffer key of a pixel that sees no point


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
        out[:, :, XYZ] = 2 * normalize_channels(self.xyz, self.workspace, dim=2) - 1
        return out

    def to(self, device: torch.device | str) -> Views:
        return Views(
            self.images.to(device), self.valid.to(device), self.segmentation.to(device), self.workspace.to(device)
        )

    def __repr__(self) -> str:
        return f"Views(batch={self.batch_size}, size={self.size}, views={VIEWS}, {self.workspace})"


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
    inside = cloud.valid & ws.contains(cloud.xyz)
    if not allow_empty:
        empty = (inside.sum(dim=1) == 0).nonzero().flatten().tolist()
        if empty:
            raise PerceptionError(f"render_views: batch elements {empty} have no valid point inside {ws}")
    idx = inside.reshape(-1).nonzero().squeeze(1)  # the points inside, compacted: (M,) flat indices
    zbuf = _zbuffer(cloud, ws, idx, size, splat)
    images, valid, seg = _paint(cloud, ws, idx, zbuf, size)
    if fill_holes:
        images, valid, seg = hole_filling.fill_holes(images, valid, seg, min_neighbors)
    return Views(images, valid, seg, ws)


def _zbuffer(cloud: PointCloud, ws: Workspace, idx: Tensor, size: int, splat: int) -> Tensor:
    """(B·3·S·S,) z-buffer of the points ``idx`` (flat indices of the cloud's points inside the box).

    Each pixel holds the key ``level · M + order`` of the point it sees (the quantized depth, then
    the point's rank among the M inside: the nearest point wins, then the lowest index), or
    :data:`_NEVER` where it sees none.
    """
    B, N = cloud.valid.shape
    dev = cloud.device
    V, S = len(VIEWS), size
    total = B * V * S * S
    M = int(idx.numel())
    zbuf = torch.full((total + 1,), _NEVER, dtype=torch.int64, device=dev)  # + a slot for splats off the image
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
    return zbuf[:total]


def _paint(cloud: PointCloud, ws: Workspace, idx: Tensor, zbuf: Tensor, size: int) -> tuple[Tensor, Tensor, Tensor]:
    """The views' images, valid pixels and segmentation from the z-buffer's winning points."""
    B, N = cloud.valid.shape
    dev = cloud.device
    V, S = len(VIEWS), size
    M = int(idx.numel())
    hit = zbuf != _NEVER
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
    return images, hit.view(B, V, S, S), seg.view(B, V, S, S)
