"""Canonical views: hand-computed pixels, z-buffer order, hole filling, batching, embeddings, errors."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

from clapmpc.errors import PerceptionError
from clapmpc.geometry.pointcloud import PointCloud, fuse_cameras
from clapmpc.geometry.position_embedding import position_embedding
from clapmpc.geometry.projection import CHANNELS, DEPTH, RGB, VIEWS, XYZ, pixel_to_world, world_to_pixel
from clapmpc.geometry.views import render_views
from clapmpc.geometry.workspace import DEFAULT_WORKSPACE, Workspace

UNIT = Workspace((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
RED, GREEN, BLUE = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)


def _three_points() -> PointCloud:
    # A and B share their top-view pixel (B is higher); A and C share their left-view pixel (A is nearer +y)
    a, b, c = (0.1, 0.6, 0.3), (0.15, 0.55, 0.9), (0.12, 0.3, 0.3)
    return PointCloud.from_points([a, b, c], [RED, GREEN, BLUE], [1, 2, 3])


def test_constants() -> None:
    assert VIEWS == ("top", "front", "left")
    assert CHANNELS == ("r", "g", "b", "depth", "x", "y", "z")
    assert (RGB.start, RGB.stop, DEPTH, XYZ.start, XYZ.stop) == (0, 3, 3, 4, 7)


def test_hand_computed_pixels_and_zbuffer() -> None:
    views = render_views(_three_points(), UNIT, size=4, fill_holes=False)
    assert views.images.shape == (1, 3, 7, 4, 4)
    seg = views.segmentation[0]
    # top: row = floor(4x), column = floor(4y); A and B both at (0, 2): B (z 0.9) is nearer the viewer above
    assert seg[0, 0, 2] == 2 and seg[0, 0, 1] == 3 and views.valid[0, 0].sum() == 2
    assert views.depth[0, 0, 0, 2].item() == pytest.approx(1 - 0.9, abs=1e-5)
    # front: column = floor(4y), row = floor(4(1 − z)); all three apart
    assert seg[1, 2, 2] == 1 and seg[1, 0, 2] == 2 and seg[1, 2, 1] == 3
    assert views.depth[0, 1, 2, 2].item() == pytest.approx(1 - 0.1, abs=1e-5)  # depth along −x: 1 − x
    # left: column = floor(4(1 − x)), row = floor(4(1 − z)); A (y 0.6) hides C (y 0.3) at (2, 3)
    assert seg[2, 2, 3] == 1 and seg[2, 0, 3] == 2 and views.valid[0, 2].sum() == 2
    assert views.depth[0, 2, 2, 3].item() == pytest.approx(1 - 0.6, abs=1e-5)
    # every channel of a hit pixel is its point's
    top_b = views.images[0, 0, :, 0, 2]
    assert torch.allclose(top_b[RGB], torch.tensor(GREEN))
    assert torch.allclose(top_b[XYZ], torch.tensor([0.15, 0.55, 0.9]))
    # an empty pixel: black, depth 1, XYZ at the far end of its ray (top view: z = lo)
    empty = views.images[0, 0, :, 3, 3]
    assert torch.allclose(empty[RGB], torch.zeros(3)) and empty[DEPTH] == 1.0
    assert torch.allclose(empty[XYZ], torch.tensor([0.875, 0.875, 0.0]))
    assert views.segmentation[0, 0, 3, 3] == -1 and not views.valid[0, 0, 3, 3]


def test_ties_go_to_the_lowest_index() -> None:
    cloud = PointCloud.from_points([[0.5, 0.5, 0.5], [0.5, 0.5, 0.5]], segmentation=[10, 20])
    views = render_views(cloud, UNIT, size=4, fill_holes=False)
    assert set(views.segmentation[views.valid].tolist()) == {10}


def test_pixels_agree_with_world_to_pixel() -> None:
    torch.manual_seed(0)
    pts = torch.rand(200, 3) * 0.9 + 0.05
    views = render_views(PointCloud.from_points(pts, segmentation=torch.arange(200)), UNIT, size=64, fill_holes=False)
    uv, depth = world_to_pixel(pts, UNIT, 64)  # (200, 3, 2), (200, 3)
    for k in range(3):
        cols, rows = torch.floor(uv[:, k, 0] + 0.5).long(), torch.floor(uv[:, k, 1] + 0.5).long()
        winners = views.segmentation[0, k, rows, cols]
        # each point's pixel is hit, by it or by a point nearer the viewer
        nearer = depth[winners, k] <= depth[torch.arange(200), k] + 1e-6
        assert bool(nearer.all()), VIEWS[k]


def test_world_pixel_round_trip() -> None:
    torch.manual_seed(1)
    ws = Workspace((0.1, -0.3, 0.0), (0.9, 0.5, 0.4))
    pts = ws.lo + torch.rand(50, 3) * ws.extent
    uv, depth = world_to_pixel(pts, ws, 96)
    for k, name in enumerate(VIEWS):
        back = pixel_to_world(uv[:, k], depth[:, k], name, ws, 96)
        assert torch.allclose(back, pts, atol=1e-5)


def test_hole_filling() -> None:
    # a 0.1 m grid plane at z = 0.2 seen from the top, with one pixel missing and one point alone
    xs = (torch.arange(10) + 0.5) / 10
    x, y = torch.meshgrid(xs, xs, indexing="ij")
    plane = torch.stack([x.flatten(), y.flatten(), torch.full((100,), 0.2)], dim=1)
    keep = ~((x.flatten() - 0.55).abs() < 0.01) | ~((y.flatten() - 0.35).abs() < 0.01)
    cloud = PointCloud.from_points(plane[keep], segmentation=torch.arange(100)[keep])
    raw = render_views(cloud, UNIT, size=10, fill_holes=False)
    filled = render_views(cloud, UNIT, size=10)
    assert not raw.valid[0, 0, 5, 3] and filled.valid[0, 0, 5, 3]
    assert filled.images[0, 0, DEPTH, 5, 3] == raw.images[0, 0, DEPTH, 4, 2]  # from the first nearest neighbour
    # the front view sees the plane edge-on as one row: its empty neighbours have < 5 valid neighbours
    assert torch.equal(filled.valid[0, 1], raw.valid[0, 1])


def test_batch_matches_single_and_is_deterministic(scene_cameras: Any) -> None:
    a = fuse_cameras(scene_cameras)
    b = PointCloud.from_points([[0.5, 0.0, 0.1]], segmentation=[5])
    both = PointCloud(
        torch.cat([a.xyz, b.xyz.expand(1, a.num_points, 3)]),
        torch.cat([a.rgb, b.rgb.expand(1, a.num_points, 3)]),
        torch.cat([a.segmentation, b.segmentation.expand(1, a.num_points)]),
        torch.cat([a.valid, torch.arange(a.num_points)[None] == 0]),
    )
    batch = render_views(both)
    single = render_views(a)
    assert torch.equal(batch.images[0], single.images[0]) and torch.equal(batch.valid[0], single.valid[0])
    assert batch.valid[1].sum() == 3  # the lone point, once per view
    again = render_views(both)
    assert torch.equal(again.images, batch.images) and torch.equal(again.segmentation, batch.segmentation)


def test_batched_workspaces() -> None:
    cloud = PointCloud.from_points(torch.tensor([[[0.25, 0.25, 0.25]], [[0.25, 0.25, 0.25]]]))
    ws = Workspace([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], [[1.0, 1.0, 1.0], [0.5, 0.5, 0.5]])
    views = render_views(cloud, ws, size=4, fill_holes=False)
    assert views.valid[0, 0, 1, 1] and views.valid[1, 0, 2, 2]  # the same point in a box half the size


def test_real_scene_top_view_sees_the_objects(scene_env: Any, scene_cameras: Any) -> None:
    views = render_views(fuse_cameras(scene_cameras))
    assert views.valid[0, 0].float().mean() > 0.85  # the table fills the top view
    segments = scene_env.segments()
    for name in ("item", "base", "distractor"):
        centre = torch.as_tensor(scene_env.object_pose(name)[:3, 3], dtype=torch.float32)
        top = centre + torch.tensor([0.0, 0.0, scene_env.task.scene.objects[name].height / 2])
        uv, _ = world_to_pixel(top, DEFAULT_WORKSPACE, 96)
        col, row = (int(torch.floor(uv[0, i] + 0.5)) for i in range(2))
        assert views.segmentation[0, 0, row, col].item() in segments[f"obj/{name}"], name
        xyz = views.xyz[0, 0, :, row, col]
        assert torch.allclose(xyz, top, atol=0.012)  # within a pixel of the top face's centre


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu(scene_cameras: Any) -> None:
    cloud = fuse_cameras(scene_cameras)
    cpu = render_views(cloud)
    gpu = render_views(cloud.to("cuda"))
    assert torch.equal(gpu.segmentation.cpu(), cpu.segmentation) and torch.equal(gpu.valid.cpu(), cpu.valid)
    assert torch.allclose(gpu.images.cpu(), cpu.images, atol=1e-6)


def test_position_embedding() -> None:
    xyz = torch.tensor([0.5, 0.5, 0.5, 1.0, 0.0, 0.25]).reshape(1, 2, 3).transpose(1, 2)  # (1, 3, 2): channels first
    emb = position_embedding(xyz, UNIT, num_freqs=2, dim=1)
    assert emb.shape == (1, 3 * (1 + 4), 2)
    assert torch.allclose(emb[0, :3, 0], torch.zeros(3))  # the centre is p = 0
    assert torch.allclose(emb[0, :3, 1], torch.tensor([1.0, -1.0, -0.5]))
    assert torch.allclose(emb[0, 3:6, 1], torch.sin(torch.pi * torch.tensor([1.0, -1.0, -0.5])), atol=1e-6)
    assert torch.allclose(emb[0, 6:9, 1], torch.cos(torch.pi * torch.tensor([1.0, -1.0, -0.5])), atol=1e-6)
    assert torch.allclose(emb[0, 12:15, 1], torch.cos(2 * torch.pi * torch.tensor([1.0, -1.0, -0.5])), atol=1e-6)
    views = render_views(_three_points(), UNIT, size=4)
    assert position_embedding(views.xyz, UNIT).shape == (1, 3, 39, 4, 4)
    normalized = views.normalized()
    assert normalized[:, :, XYZ].abs().max() <= 1.0 + 1e-6


@pytest.mark.parametrize(
    ("lo", "hi", "message"),
    [
        ((0, 0, 0), (1, 0, 1), "lo must be < hi"),
        ((0, 0, 1), (1, 1, 0.5), "lo must be < hi"),
        ((0, 0), (1, 1), r"\(3,\) or \(B, 3\)"),
        ((0, 0, np.nan), (1, 1, 1), "finite"),
    ],
)
def test_bad_workspace_raises(lo: Any, hi: Any, message: str) -> None:
    with pytest.raises(PerceptionError, match=message):
        Workspace(lo, hi)


def test_render_errors() -> None:
    far = PointCloud.from_points([[5.0, 5.0, 5.0]])
    with pytest.raises(PerceptionError, match="no valid point"):
        render_views(far, UNIT)
    assert not render_views(far, UNIT, size=8, allow_empty=True).valid.any()
    with pytest.raises(PerceptionError, match="size"):
        render_views(_three_points(), UNIT, size=0)
    with pytest.raises(PerceptionError, match="2 boxes"):
        render_views(_three_points(), Workspace([[0, 0, 0]] * 2, [[1, 1, 1]] * 2))
    with pytest.raises(PerceptionError, match="unknown view"):
        pixel_to_world(torch.zeros(2), torch.zeros(()), "back", UNIT)


def test_workspace_helpers() -> None:
    ws = Workspace.around((0.5, 0.0, 0.2), 0.1)
    assert torch.allclose(ws.extent, torch.full((3,), 0.2)) and "Workspace(lo=(0.400" in repr(ws)
    zoomed = DEFAULT_WORKSPACE.scaled(0.5, torch.tensor([[0.5, 0.0, 0.2], [0.6, 0.1, 0.1]]))
    assert zoomed.batch_size == 2 and torch.allclose(zoomed.extent[1], DEFAULT_WORKSPACE.extent * 0.5)
    roi = Workspace.from_roi(np.array([[0.4, -0.1, 0.0], [0.6, 0.1, 0.2]]))
    assert roi.contains(torch.tensor([[0.5, 0.0, 0.1], [0.7, 0.0, 0.1]])).tolist() == [True, False]
    assert roi.select(0) is roi


def test_splat_covers_the_neighbours() -> None:
    cloud = PointCloud.from_points([[0.5, 0.5, 0.5], [0.05, 0.05, 0.95]], segmentation=[1, 2])
    views = render_views(cloud, UNIT, size=10, splat=1, fill_holes=False)
    top = views.segmentation[0, 0]
    assert (top[4:7, 4:7] == 1).all() and (top[0:2, 0:2] == 2).all()  # the corner point is clipped, not wrapped
    assert views.valid[0, 0].sum() == 9 + 4
    assert views.depth[0, 0, 4, 4].item() == pytest.approx(0.5, abs=1e-5)


def test_preview_png_and_bench(tmp_path: Any) -> None:
    from PIL import Image

    from clapmpc.eval.bench_perception import run_bench
    from clapmpc.eval.views_preview import write_views_png

    png = write_views_png("put_on", "panda", 0, tmp_path / "views.png")
    assert Image.open(png).size == (1200, 860)
    result = run_bench(tmp_path / "bench.json", repeats=2)
    for key in ("fuse_ms_median", "views_ms_median", "lift_ms_median", "fuse_views_ms_median"):
        assert result[key] > 0
    assert result["lift_error_m"] < 0.01 and (tmp_path / "bench.json").is_file()
