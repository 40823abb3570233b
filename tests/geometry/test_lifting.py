"""Lifting heatmaps to 3D, the zoom stage and the ROI gate."""

from __future__ import annotations

from typing import Any

import pytest
import torch

from clapmpc.errors import PerceptionError
from clapmpc.geometry.lifting import (
    crop_views,
    gate_cloud,
    gate_views,
    grid_centers,
    lift_heatmaps,
    roi_box,
    world_to_pixel,
    zoom_workspace,
)
from clapmpc.geometry.pointcloud import PointCloud, fuse_cameras
from clapmpc.geometry.projection import DEPTH, XYZ, pixel_centers
from clapmpc.geometry.views import render_views
from clapmpc.geometry.workspace import DEFAULT_WORKSPACE, Workspace


def _gaussians(points: torch.Tensor, ws: Workspace, size: int, sigma: float = 2.0) -> torch.Tensor:
    uv, _ = world_to_pixel(points, ws, size)  # (B, 3, 2)
    d2 = ((pixel_centers(size)[None, None] - uv[:, :, None, None, :]) ** 2).sum(-1)
    h = torch.exp(-d2 / (2 * sigma**2))
    return h / h.sum(dim=(-1, -2), keepdim=True)


def _one_hot(points: torch.Tensor, ws: Workspace, size: int) -> torch.Tensor:
    uv, _ = world_to_pixel(points, ws, size)
    idx = torch.floor(uv + 0.5).long().clamp(0, size - 1)
    h = torch.zeros(len(points), 3, size, size)
    for b in range(len(points)):
        for k in range(3):
            h[b, k, idx[b, k, 1], idx[b, k, 0]] = 1.0
    return h


@pytest.mark.parametrize("grid", [None, 48, (40, 50, 30)])
def test_projected_point_lifts_back_within_a_cell(grid: Any) -> None:
    torch.manual_seed(0)
    ws = DEFAULT_WORKSPACE
    points = ws.lo + (0.05 + 0.9 * torch.rand(16, 3)) * ws.extent
    g = torch.tensor([96] * 3 if grid is None else [grid] * 3 if isinstance(grid, int) else list(grid))
    cell = ws.extent / g
    for heat in (_gaussians(points, ws, 96), _one_hot(points, ws, 96)):  # a coarser grid averages cells
        coarse = lift_heatmaps(heat, ws, grid=grid, refine=False)
        assert bool(((coarse.point - points).abs() <= cell).all())
        fine = lift_heatmaps(heat, ws, grid=grid)
        assert bool(((fine.point - points).abs() <= cell).all())
    fine = lift_heatmaps(_gaussians(points, ws, 96), ws)
    assert bool(((fine.point - points).abs() <= 0.25 * ws.extent / 96).all())  # soft-argmax: sub-cell


def test_sum_of_logits_and_cell_index() -> None:
    ws = Workspace((0, 0, 0), (1, 1, 1))
    p = torch.tensor([[0.30, 0.62, 0.41]])
    uv, _ = world_to_pixel(p, ws, 32)
    logits = -((pixel_centers(32)[None, None] - uv[:, :, None, None, :]) ** 2).sum(-1) / 8.0
    lifted = lift_heatmaps(logits, ws, reduce="sum", refine=False)
    assert lifted.cell.tolist() == [[9, 19, 13]] and lifted.grid == (32, 32, 32)
    centres = grid_centers(ws, 32)
    assert centres[0][0, 9].item() == pytest.approx(9.5 / 32)


def test_lift_errors() -> None:
    ws = DEFAULT_WORKSPACE
    with pytest.raises(PerceptionError, match=r"\(B, 3, S, S\)"):
        lift_heatmaps(torch.zeros(1, 2, 8, 8), ws)
    with pytest.raises(PerceptionError, match="negative"):
        lift_heatmaps(-torch.ones(1, 3, 8, 8), ws)
    with pytest.raises(PerceptionError, match="NaN"):
        lift_heatmaps(torch.full((1, 3, 8, 8), torch.nan), ws)
    with pytest.raises(PerceptionError, match="reduce"):
        lift_heatmaps(torch.ones(1, 3, 8, 8), ws, reduce="max")  # type: ignore[arg-type]


def test_zoom_stage_refines(scene_env: Any, scene_cameras: Any) -> None:
    """First estimate from coarse heatmaps, zoom, render again, predict again: closer."""
    cloud = fuse_cameras(scene_cameras)
    target = torch.as_tensor(scene_env.object_pose("item")[:3, 3], dtype=torch.float32)[None]
    first = lift_heatmaps(_gaussians(target, DEFAULT_WORKSPACE, 96, sigma=4.0) ** 0.5, DEFAULT_WORKSPACE, refine=False)
    zoom = zoom_workspace(DEFAULT_WORKSPACE, first.point, 0.25)
    assert zoom.batch_size == 1 and torch.allclose(zoom.center, first.point)
    assert torch.allclose(zoom.extent, DEFAULT_WORKSPACE.extent * 0.25)
    views = render_views(cloud, zoom, size=32)
    assert views.valid[0, 0].float().mean() > 0.95  # the table and the item fill the zoomed top view
    sparse = render_views(cloud, zoom)  # 2.5 mm pixels: finer than the cloud (about 6 mm between points)
    splatted = render_views(cloud, zoom, splat=1)
    assert sparse.valid[0, 0].float().mean() < 0.5 < 0.95 < splatted.valid[0, 0].float().mean()
    second = lift_heatmaps(_gaussians(target, zoom, 96), zoom)
    assert (second.point - target).norm() < 0.25 * (first.point - target).norm() + 1e-3
    assert (second.point - target).norm() < 0.002


def test_roi_gate_and_crop(scene_env: Any, scene_cameras: Any) -> None:
    cloud = fuse_cameras(scene_cameras)
    centre = torch.as_tensor(scene_env.object_pose("item")[:3, 3], dtype=torch.float32)
    box = roi_box(centre, 0.08)
    gated = gate_cloud(cloud, box)
    assert 0 < gated.counts().item() < cloud.counts().item()
    assert bool(box.contains(gated.xyz[gated.valid]).all())
    views = render_views(cloud)
    inside = gate_views(views, box)
    assert inside.workspace is views.workspace
    seen = inside.xyz.movedim(2, -1)[inside.valid]
    assert len(seen) > 100 and bool(box.contains(seen).all())
    assert bool((inside.images[:, :, DEPTH][~inside.valid] == 1.0).all())
    # the crop of the views is (almost) the views of the box rendered from the cloud
    crop = crop_views(views, box, size=32)
    direct = render_views(cloud, box, size=32)
    assert crop.workspace is box and crop.images.shape == (1, 3, 7, 32, 32)
    both = crop.valid[0, 0] & direct.valid[0, 0]
    assert both.float().mean() > 0.6
    same = (crop.segmentation[0, 0] == direct.segmentation[0, 0])[both].float().mean()
    assert same > 0.95
    distance = (crop.xyz[0, 0][:, both] - direct.xyz[0, 0][:, both]).norm(dim=0)
    assert distance.quantile(0.9) < 0.015  # nearest resampling of 1 cm pixels (worse at object edges)
    assert bool(((crop.images[:, :, DEPTH] >= 0) & (crop.images[:, :, DEPTH] <= 1)).all())
    # and its XYZ channels stay inside the box
    assert bool(box.contains(crop.images[:, :, XYZ].movedim(2, -1)).all())


def test_crop_views_geometry() -> None:
    ws = Workspace((0, 0, 0), (1, 1, 1))
    cloud = PointCloud.from_points([[0.6, 0.6, 0.6], [0.1, 0.1, 0.1]], segmentation=[1, 2])
    views = render_views(cloud, ws, size=8, fill_holes=False)
    box = Workspace((0.5, 0.5, 0.5), (1.0, 1.0, 1.0))
    crop = crop_views(views, box, size=4)
    # (0.6, 0.6, 0.6) in the box: top view row floor(4·0.2) = 0, column 0
    assert crop.segmentation[0, 0, 0, 0] == 1 and crop.valid.sum() == 3
    assert crop.images[0, 0, DEPTH, 0, 0].item() == pytest.approx(1 - 0.2, abs=1e-5)
    with pytest.raises(PerceptionError, match="boxes"):
        crop_views(views, Workspace([[0, 0, 0]] * 2, [[1, 1, 1]] * 2))
