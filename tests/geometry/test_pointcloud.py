"""Back-projection, fusion, cropping and voxel downsampling."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

from clapmpc.errors import ClapmpcError, PerceptionError
from clapmpc.geometry.backprojection import FAR_CLIP, backproject
from clapmpc.geometry.pointcloud import PointCloud, crop, fuse, fuse_cameras, stack_cameras, voxel_downsample
from clapmpc.geometry.workspace import Workspace


def _look_down(height: float) -> np.ndarray:
    """A camera at (0, 0, height) looking straight down (OpenCV: z forward = world −z)."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[2, 3] = height
    return T


K = np.array([[100.0, 0.0, 31.5], [0.0, 100.0, 23.5], [0.0, 0.0, 1.0]])


def test_backproject_synthetic_plane_is_exact() -> None:
    depth = np.full((48, 64), 0.8, dtype=np.float32)
    xyz, valid = backproject(depth, K, _look_down(1.0))
    assert xyz.shape == (48, 64, 3) and bool(valid.all())
    assert torch.allclose(xyz[..., 2], torch.full((48, 64), 0.2), atol=1e-6)
    # pixel (row 23.5, col 31.5) is the principal point: straight below the camera
    v, u = 10, 50
    expected_x = (u - 31.5) / 100.0 * 0.8
    expected_y = -(v - 23.5) / 100.0 * 0.8  # image y (down) is world −y for this camera
    assert xyz[v, u, 0].item() == pytest.approx(expected_x, abs=1e-6)
    assert xyz[v, u, 1].item() == pytest.approx(expected_y, abs=1e-6)


def test_zero_and_far_depth_are_invalid() -> None:
    depth = np.full((4, 4), 0.5, dtype=np.float32)
    depth[0, 0], depth[1, 1], depth[2, 2] = 0.0, FAR_CLIP, np.inf
    _, valid = backproject(depth, K, np.eye(4))
    assert valid.sum().item() == 13
    assert not valid[0, 0] and not valid[1, 1] and not valid[2, 2]


def test_rendered_table_plane_within_2mm(scene_env: Any, scene_cameras: dict[str, Any]) -> None:
    table = scene_env.segments()["table"]
    for name in scene_cameras:
        xyz, _, seg = fuse_cameras({name: scene_cameras[name]}).numpy()
        on_table = np.isin(seg, table)
        assert on_table.sum() > 3000, name
        assert np.abs(xyz[on_table, 2]).max() < 0.002, name  # the table top is the plane z = 0


def test_rendered_box_within_2mm(scene_env: Any, scene_cameras: dict[str, Any]) -> None:
    segments = scene_env.segments()
    for name in ("item", "base", "distractor"):
        obj = scene_env.task.scene.objects[name]
        T = scene_env.object_pose(name)
        half = np.asarray(obj.size) / 2
        xyz, _, seg = fuse_cameras(scene_cameras).numpy()
        local = (xyz[np.isin(seg, segments[f"obj/{name}"])] - T[:3, 3]) @ T[:3, :3]
        assert len(local) > 50, name
        q = np.abs(local) - half  # signed distance to the box's surface
        dist = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
        assert np.abs(dist).max() < 0.002, name
        # and the points cover the box: the top face and the visible extents
        assert local[:, 2].max() == pytest.approx(half[2], abs=0.002)
        assert np.ptp(local[:, 0]) > 2 * half[0] - 0.01 and np.ptp(local[:, 1]) > 2 * half[1] - 0.01


def test_fuse_carries_colour_and_segmentation(scene_env: Any, scene_cameras: dict[str, Any]) -> None:
    cloud = fuse_cameras(scene_cameras)
    assert cloud.num_points == 3 * 128 * 128
    _, rgb, seg = cloud.numpy()
    item = np.isin(seg, scene_env.segments()["obj/item"])
    assert item.any()
    assert rgb[item, 0].mean() > 0.4 and rgb[item, 0].mean() > 2 * rgb[item, 2].mean()  # the item is red
    # camera order is sorted: the first H·W slots are the front camera's pixels, row-major
    front = scene_cameras["front"]
    assert torch.equal(cloud.segmentation[0, : 128 * 128], torch.from_numpy(front.segmentation.reshape(-1)).long())


def test_batched_fuse_matches_single(scene_cameras: dict[str, Any]) -> None:
    one = fuse_cameras(scene_cameras)
    two = fuse_cameras([scene_cameras, scene_cameras])
    assert two.batch_size == 2
    assert torch.equal(two.xyz[1], one.xyz[0]) and torch.equal(two.valid[1], one.valid[0])
    t = stack_cameras(scene_cameras)
    again = fuse(t["rgb"].float() / 255.0, t["depth"], t["K"], t["T_world_cam"], t["segmentation"])
    assert torch.allclose(again.rgb, one.rgb) and torch.equal(again.segmentation, one.segmentation)


def test_stride_subsamples(scene_cameras: dict[str, Any]) -> None:
    full = fuse_cameras(scene_cameras)
    half = fuse_cameras(scene_cameras, stride=2)
    assert half.num_points == 3 * 64 * 64
    assert torch.allclose(half.xyz[0, :64], full.xyz[0, :128:2])


def test_crop_keeps_the_box() -> None:
    cloud = PointCloud.from_points([[0.0, 0.0, 0.0], [0.5, 0.5, 0.5], [2.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    cropped = crop(cloud, Workspace((0, 0, 0), (1, 1, 1)))
    assert cropped.valid[0].tolist() == [True, True, False, True]  # faces are inside
    ws = Workspace((0, 0, 0), (1, 1, 1))
    K2 = np.array([[100.0, 0.0, 0.5], [0.0, 100.0, 0.5], [0.0, 0.0, 1.0]])
    fused = fuse(torch.zeros(1, 1, 3, 2, 2), torch.full((1, 1, 2, 2), 0.5), K2, _look_down(1.0), workspace=ws)
    assert fused.valid[0].tolist() == [False, True, False, False]  # four points around (0, 0) at z = 0.5


def test_voxel_downsample_means() -> None:
    pts = [[0.01, 0.01, 0.01], [0.03, 0.01, 0.01], [0.51, 0.0, 0.0], [0.52, 0.02, 0.0]]
    rgb = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]
    cloud = PointCloud.from_points(pts, rgb, [7, 8, 9, 9])
    down = voxel_downsample(cloud, 0.1)
    assert down.valid[0].tolist() == [True, False, True, False]
    assert torch.allclose(down.xyz[0, 0], torch.tensor([0.02, 0.01, 0.01]))
    assert torch.allclose(down.rgb[0, 0], torch.tensor([0.5, 0.5, 0.0]))
    assert down.segmentation[0, 0].item() == 7  # the first point's id
    with pytest.raises(PerceptionError, match="voxel"):
        voxel_downsample(cloud, 0.0)


def test_voxel_downsample_scene(scene_cameras: dict[str, Any]) -> None:
    cloud = fuse_cameras(scene_cameras)
    down = voxel_downsample(cloud, 0.01)
    n = down.counts().item()
    assert 0 < n < cloud.counts().item()
    xyz = down.xyz[0][down.valid[0]]
    cells = torch.unique(torch.floor(xyz / 0.01).long(), dim=0)
    assert len(cells) >= 0.98 * n  # (means can cross into a neighbouring voxel only at its border)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"depth": np.full((1, 1, 4, 4), np.nan, dtype=np.float32)}, "NaN"),
        ({"depth": np.full((1, 1, 4, 4), -1.0, dtype=np.float32)}, "negative"),
        ({"depth": np.ones((4, 4), dtype=np.float32)}, r"\(B, V, H, W\)"),
        ({"rgb": np.zeros((1, 1, 4, 4, 3), dtype=np.float32)}, "channels first"),
        ({"K": np.eye(4)}, "K must be"),
        ({"segmentation": np.zeros((1, 1, 3, 3))}, "segmentation"),
    ],
)
def test_bad_input_raises(change: dict[str, Any], message: str) -> None:
    args: dict[str, Any] = {
        "rgb": np.zeros((1, 1, 3, 4, 4), dtype=np.float32),
        "depth": np.ones((1, 1, 4, 4), dtype=np.float32),
        "K": K[None, None],
        "T_world_cam": np.eye(4)[None, None],
        "segmentation": None,
    }
    args.update(change)
    with pytest.raises(PerceptionError, match=message):
        fuse(**args)


def test_empty_cloud_and_bad_records_raise() -> None:
    with pytest.raises(ClapmpcError, match="empty"):
        PointCloud.from_points(np.zeros((0, 3)))
    with pytest.raises(PerceptionError, match="finite"):
        PointCloud.from_points([[0.0, np.nan, 0.0]])
    with pytest.raises(PerceptionError, match="no camera"):
        stack_cameras({})
    with pytest.raises(PerceptionError, match="'depth'"):
        stack_cameras({"a": {"rgb": np.zeros((2, 2, 3), np.uint8)}})


def test_depth_edges_drop_silhouettes_not_planes(scene_cameras: dict[str, Any]) -> None:
    from clapmpc.geometry.backprojection import depth_edges

    step = torch.ones(5, 6)
    step[:, 3:] = 1.2  # a 20 % jump between columns 2 and 3
    assert depth_edges(step).any(dim=0).tolist() == [False, False, True, True, False, False]
    slope = 1.0 + 0.01 * torch.arange(6.0).expand(5, 6)  # 1 % per pixel: a grazing plane
    assert not depth_edges(slope).any()
    # on a real scene: fewer points, none of them lost on the table's interior
    raw = fuse_cameras(scene_cameras)
    clean = fuse_cameras(scene_cameras, edge_threshold=0.03)
    assert 0.9 * raw.counts().item() < clean.counts().item() < raw.counts().item()
    assert bool((clean.valid <= raw.valid).all())


def test_camera_points_are_the_valid_backprojected_points(scene_cameras: dict[str, Any]) -> None:
    """The NumPy path of the perceived world: the same points as :func:`backproject`, cropped to a box."""
    from clapmpc.geometry.backprojection import camera_points

    for cam in scene_cameras.values():
        depth = np.asarray(cam.depth, dtype=np.float32).copy()
        depth[:3] = 0.0  # no return
        depth[-3:] = FAR_CLIP + 1.0
        xyz, valid = backproject(torch.from_numpy(depth), torch.from_numpy(cam.K), torch.from_numpy(cam.T_world_cam))
        expected = xyz.numpy()[valid.numpy()].astype(float)
        got = camera_points(depth, cam.K, cam.T_world_cam)
        assert got.shape == expected.shape
        np.testing.assert_allclose(got, expected, atol=1e-5)  # same pixel order
        box = (np.array([0.3, -0.2, -0.01], dtype=np.float32), np.array([0.7, 0.2, 0.3], dtype=np.float32))
        inside = camera_points(depth, cam.K, cam.T_world_cam, box=box)
        keep = np.all((expected >= box[0]) & (expected <= box[1]), axis=1)
        assert abs(len(inside) - int(keep.sum())) <= 2 and np.all((inside >= box[0] - 1e-6) & (inside <= box[1] + 1e-6))
    bad = depth.copy()
    bad[5, 5] = np.nan
    with pytest.raises(PerceptionError, match="NaN"):
        camera_points(bad, cam.K, cam.T_world_cam)
    bad[5, 5] = -1.0
    with pytest.raises(PerceptionError, match="negative"):
        camera_points(bad, cam.K, cam.T_world_cam)
