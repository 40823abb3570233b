"""From 2D predictions on the canonical views back to 3D: lifting, the zoom stage and the ROI gate.

* :func:`world_to_pixel` / :func:`pixel_to_world` (from :mod:`clapmpc.geometry.projection`): where a world
  point falls in each view, and the world point of a pixel at a depth.
* :func:`lift_heatmaps`: per-view heatmaps (B, 3, S, S) → one 3D point, by scoring every point of a
  3D grid over the box with the heatmap values at its projections in all views (as RVT-2 does),
  then optionally a soft-argmax around the best cell for sub-cell precision.
* :func:`zoom_workspace`: the second stage's smaller box around a first estimate; render the cloud
  again in it (:func:`~clapmpc.geometry.views.render_views`) and predict again.
* The ROI gate (CLAP): :func:`roi_box` around a keypoint, :func:`gate_cloud`, :func:`gate_views`
  (pixels seeing points outside the box become empty) and :func:`crop_views` (the box's part of
  each view, resampled: a cheap stand-in for re-rendering the cloud in the box).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import torch
import torch.nn.functional as F
from torch import Tensor

from clapmpc.errors import PerceptionError
from clapmpc.geometry import projection as P
from clapmpc.geometry.pointcloud import PointCloud, crop
from clapmpc.geometry.projection import (
    DEPTH,
    NUM_CHANNELS,
    VIEWS,
    XYZ,
    empty_images,
    pixel_centers,
    pixel_to_world,
    world_to_pixel,
)
from clapmpc.geometry.views import Views
from clapmpc.geometry.workspace import Workspace

__all__ = [
    "ROI_HALF_EXTENT",
    "Lifted",
    "crop_views",
    "gate_cloud",
    "gate_views",
    "grid_centers",
    "lift_heatmaps",
    "pixel_to_world",
    "roi_box",
    "world_to_pixel",
    "zoom_workspace",
]

ROI_HALF_EXTENT = 0.08  # [m] half side of the ROI box around a keypoint (every planner's intents)
Reduce = Literal["log", "sum"]


@dataclass(frozen=True, eq=False)
class Lifted:
    """A lifted 3D point per batch element.

    Attributes:
        point: (B, 3) world point [m] (refined, if asked).
        cell: (B, 3) int64 index (x, y, z) of the best grid cell.
        score: (B,) the best cell's summed score.
        grid: cells per axis (x, y, z).
    """

    point: Tensor
    cell: Tensor
    score: Tensor
    grid: tuple[int, int, int]


def _grid_shape(grid: int | Sequence[int] | None, size: int) -> tuple[int, int, int]:
    if grid is None:
        return (size, size, size)
    g = (int(grid),) * 3 if isinstance(grid, int) else tuple(int(x) for x in grid)
    if len(g) != 3 or min(g) < 1:
        raise PerceptionError(f"grid: expected an int ≥ 1 or three of them, got {grid}")
    return (g[0], g[1], g[2])


def grid_centers(workspace: Workspace, grid: int | Sequence[int], batch: int = 1) -> list[Tensor]:
    """World coordinates [m] of the cell centres along x, y and z: three (B, G_axis) tensors."""
    g = _grid_shape(grid, 1)
    lo, hi = workspace.bounds(batch)
    out = []
    for axis in range(3):
        s = (torch.arange(g[axis], dtype=torch.float32, device=lo.device) + 0.5) / g[axis]
        out.append(lo[:, axis : axis + 1] + s * (hi - lo)[:, axis : axis + 1])
    return out


def _view_maps(heatmaps: Tensor, g: tuple[int, int, int], reduce: Reduce, eps: float) -> list[Tensor]:
    """Each view's heatmap at the grid's projections: view k → (B, G[U_k], G[V_k]).

    Bilinear at the cell centres; for a grid coarser than the heatmap, of the heatmap averaged over
    each cell's footprint (so a sharp peak is not missed between cell centres).
    """
    B = heatmaps.shape[0]
    dev = heatmaps.device
    maps = []
    S = heatmaps.shape[-1]
    for k in range(len(VIEWS)):
        a, b = P.U_AXIS[k], P.V_AXIS[k]
        h = heatmaps[:, k : k + 1]
        if g[a] < S or g[b] < S:  # a coarser grid: each cell gets the mean over its footprint first
            h = F.adaptive_avg_pool2d(h, (min(S, g[b]), min(S, g[a])))
        su = (torch.arange(g[a], dtype=torch.float32, device=dev) + 0.5) / g[a]
        sv = (torch.arange(g[b], dtype=torch.float32, device=dev) + 0.5) / g[b]
        au = 1.0 - su if P.U_REVERSED[k] else su
        av = 1.0 - sv if P.V_REVERSED[k] else sv
        x, y = torch.meshgrid(2 * au - 1, 2 * av - 1, indexing="ij")
        sample_at = torch.stack([x, y], dim=-1).expand(B, g[a], g[b], 2)
        m = F.grid_sample(h, sample_at, mode="bilinear", padding_mode="border", align_corners=False)
        m = m[:, 0]
        maps.append(torch.log(m.clamp_min(0) + eps) if reduce == "log" else m)
    return maps


def _volume(maps: list[Tensor]) -> Tensor:
    """(B, Gx, Gy, Gz) score of every grid point: the sum over views of its projections' values."""
    vol: Tensor | None = None
    for k, m in enumerate(maps):
        a, b = P.U_AXIS[k], P.V_AXIS[k]
        m = m if a < b else m.transpose(1, 2)  # indexed by (smaller axis, larger axis)
        m = m.unsqueeze(1 + (3 - a - b))  # the axis this view does not see
        vol = m if vol is None else vol + m
    assert vol is not None
    return vol


def _score_at(maps: list[Tensor], idx: Tensor) -> Tensor:
    """Scores of grid cells idx (B, M, 3) from the per-view maps."""
    bidx = torch.arange(idx.shape[0], device=idx.device)[:, None]
    total = torch.zeros(idx.shape[:2], device=idx.device)
    for k, m in enumerate(maps):
        total = total + m[bidx, idx[..., P.U_AXIS[k]], idx[..., P.V_AXIS[k]]]
    return total


def lift_heatmaps(
    heatmaps: Tensor,
    workspace: Workspace,
    grid: int | Sequence[int] | None = None,
    reduce: Reduce = "log",
    refine: bool = True,
    window: int = 2,
    temperature: float = 1.0,
    eps: float = 1e-6,
    max_elements: int = 1 << 24,
) -> Lifted:
    """The 3D point that best explains per-view heatmaps (RVT-2's voting over a 3D grid).

    Every cell centre of a ``grid`` over the box is projected into the three views; its score is
    the sum over views of ``log(h + eps)`` (``reduce="log"``: the heatmaps are probabilities,
    e.g. softmax outputs, and the score is the log of their product) or of the raw values
    (``reduce="sum"``: pass log-probabilities or logits to get the same vote without the log).
    The best cell wins (first one on ties). With ``refine``, the point is the weighted mean of the
    cell centres within ``window`` cells of it: weights ∝ exp(score / temperature) for ``"log"``,
    ∝ max(score, 0) for ``"sum"``.

    Args:
        heatmaps: (B, 3, S, S) per view, in :data:`~clapmpc.geometry.projection.VIEWS` order.
        workspace: the box the views show.
        grid: cells per axis (one int or three); default S.
        reduce: ``"log"`` or ``"sum"`` (see above).
        refine: soft-argmax around the best cell.
        window: half size of the refinement window [cells].
        temperature: of the ``"log"`` refinement weights.
        eps: added inside the log.
        max_elements: batch chunks are sized so a score volume holds at most this many cells.

    Returns:
        :class:`Lifted`.

    Raises:
        PerceptionError: a wrong shape, non-finite values, negative values with ``"log"``, bad options.
    """
    h = _checked_heatmaps(heatmaps, reduce, window, temperature)
    B, _, S, _ = h.shape
    g = _grid_shape(grid, S)
    lo, hi = workspace.bounds(B, h.device)
    cells = g[0] * g[1] * g[2]
    chunk = max(1, max_elements // cells)
    points, best_cells, scores = [], [], []
    for start in range(0, B, chunk):
        sl = slice(start, min(B, start + chunk))
        maps = _view_maps(h[sl], g, reduce, eps)
        vol = _volume(maps).reshape(sl.stop - sl.start, -1)
        score, flat = vol.max(dim=1)
        cell = torch.stack([flat // (g[1] * g[2]), (flat // g[2]) % g[1], flat % g[2]], dim=1)
        gsize = torch.tensor(g, device=h.device)
        if refine and window > 0:
            frac = _refined(maps, cell, gsize, reduce, window, temperature)
        else:
            frac = (cell.float() + 0.5) / gsize
        points.append(lo[sl] + frac * (hi - lo)[sl])
        best_cells.append(cell)
        scores.append(score)
    return Lifted(torch.cat(points), torch.cat(best_cells), torch.cat(scores), g)


def _checked_heatmaps(heatmaps: Tensor, reduce: Reduce, window: int, temperature: float) -> Tensor:
    """The heatmaps as float32, after checking them and the lifting options (see :func:`lift_heatmaps`)."""
    h = heatmaps
    if not isinstance(h, Tensor) or h.ndim != 4 or h.shape[1] != len(VIEWS) or h.shape[2] != h.shape[3]:
        shape = tuple(h.shape) if isinstance(h, Tensor) else type(h).__name__
        raise PerceptionError(f"heatmaps: expected a (B, 3, S, S) tensor, got {shape}")
    if reduce not in ("log", "sum"):
        raise PerceptionError(f"reduce: expected 'log' or 'sum', got {reduce!r}")
    if window < 0 or not temperature > 0:
        raise PerceptionError(f"window must be ≥ 0 and temperature > 0; got {window}, {temperature}")
    h = h.float()
    if not bool(torch.isfinite(h).all()):
        raise PerceptionError("heatmaps: contain NaN or infinite values")
    if reduce == "log" and bool((h < 0).any()):
        raise PerceptionError("heatmaps: negative values with reduce='log' (pass probabilities, or use reduce='sum')")
    return h


def _refined(
    maps: list[Tensor], cell: Tensor, gsize: Tensor, reduce: Reduce, window: int, temperature: float
) -> Tensor:
    """(B, 3) box coordinates of the soft-argmax over the cells within ``window`` of the best ``cell``."""
    r = torch.arange(-window, window + 1, device=cell.device)
    offsets = torch.stack(torch.meshgrid(r, r, r, indexing="ij"), dim=-1).reshape(-1, 3)
    idx = cell[:, None, :] + offsets
    inside = ((idx >= 0) & (idx < gsize)).all(dim=-1)
    idx = torch.minimum(idx.clamp_min(0), gsize - 1)
    s = _score_at(maps, idx)
    if reduce == "log":
        w = torch.softmax(torch.where(inside, s / temperature, -torch.inf), dim=1)
    else:
        w = torch.where(inside, s.clamp_min(0), 0.0)
        total = w.sum(dim=1, keepdim=True)
        one_hot = (offsets == 0).all(dim=-1).float().expand_as(w)
        w = torch.where(total > 0, w / total.clamp_min(1e-30), one_hot)
    return (w[..., None] * (idx.float() + 0.5)).sum(dim=1) / gsize


def zoom_workspace(workspace: Workspace, center: Any, scale: float | Sequence[float] = 0.25) -> Workspace:
    """The second stage's box: ``scale`` times ``workspace``'s extent, centred on a first estimate.

    Args:
        workspace: the first stage's box.
        center: (3,) or (B, 3) first estimates [m] (a batch gives one box per element).
        scale: one factor or one per axis (0.25 of a 0.96 m box is a 0.24 m box).
    """
    return workspace.scaled(scale, center)


def roi_box(center: Any, half_extent: float | Sequence[float] = ROI_HALF_EXTENT) -> Workspace:
    """CLAP's ROI: the box ``center ± half_extent`` around a keypoint ((3,) or (B, 3)) [m]."""
    return Workspace.around(center, half_extent)


def gate_cloud(cloud: PointCloud, box: Workspace) -> PointCloud:
    """The cloud with only the points inside ``box`` valid (CLAP's gate on the point cloud)."""
    return crop(cloud, box)


def _empty_like(views: Views, keep: Tensor, workspace: Workspace) -> Views:
    """``views`` with the pixels not in ``keep`` (B, 3, S, S) made empty (background of ``workspace``)."""
    empty = empty_images(workspace, views.batch_size, views.size, views.images.device)
    images = torch.where(keep[:, :, None], views.images, empty)
    return Views(images, views.valid & keep, torch.where(keep, views.segmentation, -1), workspace)


def gate_views(views: Views, box: Workspace) -> Views:
    """CLAP's gate on the views: pixels whose point lies outside ``box`` become empty.

    The views keep their geometry (same workspace and pixels); only the content is masked.
    """
    inside = box.contains(views.xyz.movedim(2, -1))  # (B, 3, S, S)
    return _empty_like(views, inside & views.valid, views.workspace)


def crop_views(views: Views, box: Workspace, size: int | None = None) -> Views:
    """The part of every view that shows ``box``, resampled (nearest) to ``size`` × ``size``.

    The result is laid out as views of ``box`` (its :attr:`Views.workspace` is ``box``, depth is
    renormalized to it) and shows only points inside the box. It cannot show what the original
    views had hidden behind points outside the box; :func:`~clapmpc.geometry.views.render_views`
    of the cloud in ``box`` can.

    Raises:
        PerceptionError: ``box`` and the views hold different batch sizes, or a bad size.
    """
    S = views.size
    out = S if size is None else int(size)
    if out < 1:
        raise PerceptionError(f"size: expected ≥ 1 px, got {size}")
    B = views.batch_size
    dev = views.images.device
    box = box.to(dev)
    box.bounds(B)  # checks the batch size
    centres = pixel_centers(out, dev).expand(B, out, out, 2)
    crops, valids, segs = [], [], []
    for k in range(len(VIEWS)):
        world = pixel_to_world(centres, torch.full((B, out, out), 0.5, device=dev), k, box, out)
        uv, _ = world_to_pixel(world, views.workspace, S)
        col = torch.floor(uv[..., k, 0] + 0.5).long()
        row = torch.floor(uv[..., k, 1] + 0.5).long()
        seen = (col >= 0) & (col < S) & (row >= 0) & (row < S)
        flat = (row.clamp(0, S - 1) * S + col.clamp(0, S - 1)).reshape(B, 1, out * out)
        img = views.images[:, k].reshape(B, NUM_CHANNELS, S * S).gather(2, flat.expand(B, NUM_CHANNELS, out * out))
        crops.append(img.reshape(B, NUM_CHANNELS, out, out))
        valids.append(views.valid[:, k].reshape(B, S * S).gather(1, flat[:, 0]).reshape(B, out, out) & seen)
        segs.append(views.segmentation[:, k].reshape(B, S * S).gather(1, flat[:, 0]).reshape(B, out, out))
    images = torch.stack(crops, dim=1)
    valid = torch.stack(valids, dim=1)
    xyz = images[:, :, XYZ].movedim(2, -1)  # (B, 3, out, out, 3)
    s = box.normalize(xyz)
    for k in range(len(VIEWS)):
        images[:, k, DEPTH] = 1.0 - s[:, k, ..., P.DEPTH_AXIS[k]]
    keep = valid & box.contains(xyz)
    cropped = Views(images, valid, torch.stack(segs, dim=1), box)
    return _empty_like(cropped, keep, box)
