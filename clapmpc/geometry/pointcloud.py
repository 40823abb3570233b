"""Multi-camera fusion into one coloured, segmented point cloud (batched torch), cropping and downsampling.

Depth pixels become world points in :mod:`clapmpc.geometry.backprojection` (camera conventions there).

A :class:`PointCloud` is padded, not ragged: every batch element has the same ``N`` slots (one per
camera pixel) and a ``valid`` mask, so fusion, cropping and rendering never synchronise or copy per
element. Points are ordered camera by camera, each camera row-major.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from clapmpc.errors import PerceptionError
from clapmpc.geometry.backprojection import FAR_CLIP, backproject
from clapmpc.geometry.tensors import as_tensor

if TYPE_CHECKING:
    from clapmpc.geometry.workspace import Workspace

CAMERA_FIELDS = ("rgb", "depth", "segmentation", "K", "T_world_cam")


@dataclass(frozen=True, eq=False)
class PointCloud:
    """A batch of fused point clouds in the world frame.

    Attributes:
        xyz: (B, N, 3) float32 world coordinates [m].
        rgb: (B, N, 3) float32 colour in [0, 1].
        segmentation: (B, N) int64 segmentation id (MuJoCo geom id), -1 for none.
        valid: (B, N) bool; only valid points exist (the others are padding).
    """

    xyz: Tensor
    rgb: Tensor
    segmentation: Tensor
    valid: Tensor

    def __post_init__(self) -> None:
        if self.xyz.ndim != 3 or self.xyz.shape[-1] != 3:
            raise PerceptionError(f"PointCloud.xyz: expected shape (B, N, 3), got {tuple(self.xyz.shape)}")
        B, N = self.xyz.shape[:2]
        if N == 0:
            raise PerceptionError("PointCloud: the cloud is empty (N = 0 points)")
        for name, t, shape in (
            ("rgb", self.rgb, (B, N, 3)),
            ("segmentation", self.segmentation, (B, N)),
            ("valid", self.valid, (B, N)),
        ):
            if tuple(t.shape) != shape:
                raise PerceptionError(f"PointCloud.{name}: expected shape {shape}, got {tuple(t.shape)}")

    @classmethod
    def from_points(
        cls,
        xyz: Any,
        rgb: Any | None = None,
        segmentation: Any | None = None,
        device: torch.device | str | None = None,
    ) -> PointCloud:
        """A cloud from explicit points: ``xyz`` (N, 3) or (B, N, 3) [m], ``rgb`` in [0, 1], ids.

        Raises:
            PerceptionError: no points, wrong shapes or non-finite coordinates.
        """
        p = as_tensor(xyz, "points", device).float()
        if p.ndim == 2:
            p = p[None]
        if p.ndim != 3 or p.shape[-1] != 3:
            raise PerceptionError(f"points: expected shape (N, 3) or (B, N, 3), got {tuple(p.shape)}")
        if p.shape[1] == 0:
            raise PerceptionError("points: the cloud is empty (0 points)")
        if not bool(torch.isfinite(p).all()):
            raise PerceptionError("points: coordinates must be finite")
        B, N = p.shape[:2]
        c = torch.full((B, N, 3), 0.5) if rgb is None else as_tensor(rgb, "rgb", p.device).float()
        s = torch.full((B, N), -1) if segmentation is None else as_tensor(segmentation, "segmentation", p.device)
        if c.numel() != B * N * 3:
            raise PerceptionError(f"rgb: expected shape {(B, N, 3)}, got {tuple(c.shape)}")
        if s.numel() != B * N:
            raise PerceptionError(f"segmentation: expected shape {(B, N)}, got {tuple(s.shape)}")
        c, s = c.to(p.device).reshape(B, N, 3), s.to(p.device).long().reshape(B, N)
        return cls(p, c, s, torch.ones(B, N, dtype=torch.bool, device=p.device))

    @property
    def batch_size(self) -> int:
        return int(self.xyz.shape[0])

    @property
    def num_points(self) -> int:
        """Slots per batch element (valid or not)."""
        return int(self.xyz.shape[1])

    @property
    def device(self) -> torch.device:
        return self.xyz.device

    def counts(self) -> Tensor:
        """(B,) number of valid points of each batch element."""
        return self.valid.sum(dim=1)

    def masked(self, keep: Tensor) -> PointCloud:
        """The same cloud with ``valid &= keep`` ((B, N) bool)."""
        return PointCloud(self.xyz, self.rgb, self.segmentation, self.valid & keep)

    def to(self, device: torch.device | str) -> PointCloud:
        return PointCloud(self.xyz.to(device), self.rgb.to(device), self.segmentation.to(device), self.valid.to(device))

    def numpy(self, b: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The valid points of batch element ``b``: xyz (M, 3) [m], rgb (M, 3), segmentation (M,)."""
        v = self.valid[b]
        return (
            self.xyz[b][v].cpu().numpy(),
            self.rgb[b][v].cpu().numpy(),
            self.segmentation[b][v].cpu().numpy(),
        )

    def __repr__(self) -> str:
        counts = self.counts().tolist()
        return f"PointCloud(batch={self.batch_size}, slots={self.num_points}, valid={counts}, device={self.device})"


def fuse(
    rgb: Any,
    depth: Any,
    K: Any,
    T_world_cam: Any,
    segmentation: Any | None = None,
    workspace: Workspace | None = None,
    far: float = FAR_CLIP,
    stride: int = 1,
    edge_threshold: float | None = None,
    device: torch.device | str | None = None,
) -> PointCloud:
    """Fuse V cameras of a batch into one cloud per batch element.

    Args:
        rgb: (B, V, 3, H, W) colours, float in [0, 1] or uint8 (the layout of ``KeyframeDataset``).
        depth: (B, V, H, W) [m].
        K: (B, V, 3, 3) intrinsics [px].
        T_world_cam: (B, V, 4, 4) camera poses (OpenCV convention).
        segmentation: (B, V, H, W) integer ids (-1 background), or None.
        workspace: if given, points outside this box are marked invalid (see :func:`crop`).
        far: depth at or beyond this [m] is no return.
        stride: keep every ``stride``-th pixel row and column (a cheap uniform subsampling).
        edge_threshold: drop pixels at depth discontinuities (see :func:`.depth_edges`); None keeps all.
        device: where the cloud lives (default: ``depth``'s device).

    Returns:
        A :class:`PointCloud` with N = V·H'·W' slots per element.

    Raises:
        PerceptionError: bad depth values or shapes.
    """
    d = as_tensor(depth, "depth", device)
    if d.ndim != 4:
        raise PerceptionError(f"depth: expected shape (B, V, H, W), got {tuple(d.shape)}")
    B, V, H, W = d.shape
    c = as_tensor(rgb, "rgb", d.device)
    if tuple(c.shape) != (B, V, 3, H, W):
        raise PerceptionError(f"rgb: expected shape {(B, V, 3, H, W)} (channels first), got {tuple(c.shape)}")
    xyz, valid = backproject(d, K, T_world_cam, far=far, stride=stride, edge_threshold=edge_threshold)
    c = c[..., ::stride, ::stride]
    colours = c.float() / 255.0 if c.dtype == torch.uint8 else c.float()
    n = V * xyz.shape[2] * xyz.shape[3]
    colours = colours.permute(0, 1, 3, 4, 2).reshape(B, n, 3)
    if segmentation is None:
        seg = torch.full((B, n), -1, dtype=torch.int64, device=d.device)
    else:
        s = as_tensor(segmentation, "segmentation", d.device)
        if tuple(s.shape) != (B, V, H, W):
            raise PerceptionError(f"segmentation: expected shape {(B, V, H, W)}, got {tuple(s.shape)}")
        seg = s[..., ::stride, ::stride].reshape(B, n).long()
    cloud = PointCloud(xyz.reshape(B, n, 3), colours, seg, valid.reshape(B, n))
    return crop(cloud, workspace) if workspace is not None else cloud


def stack_cameras(
    cameras: Mapping[str, Any] | Sequence[Mapping[str, Any]],
    names: Sequence[str] | None = None,
    device: torch.device | str | None = None,
) -> dict[str, Tensor]:
    """Tensors for :func:`fuse` from camera records (``Observation.cameras``: name → Camera).

    Each camera needs ``rgb`` (H, W, 3) uint8, ``depth`` (H, W), ``segmentation`` (H, W), ``K`` and
    ``T_world_cam``, as attributes or mapping keys. One mapping gives B = 1; a sequence of mappings
    (same camera names) gives a batch. Cameras are taken in ``names`` order (default: sorted, like
    ``KeyframeDataset``).

    Returns:
        ``rgb`` (B, V, 3, H, W) uint8, ``depth`` (B, V, H, W) float32, ``segmentation`` (B, V, H, W)
        int64, ``K`` (B, V, 3, 3) and ``T_world_cam`` (B, V, 4, 4) float64.
    """
    batch = [cameras] if isinstance(cameras, Mapping) else list(cameras)
    if not batch or not batch[0]:
        raise PerceptionError("cameras: no camera given")
    order = list(names) if names is not None else sorted(batch[0])
    out: dict[str, list[np.ndarray]] = {k: [] for k in CAMERA_FIELDS}
    for obs in batch:
        missing = [n for n in order if n not in obs]
        if missing:
            raise PerceptionError(f"cameras: no camera {missing[0]!r}; available: {', '.join(sorted(obs))}")
        for field in CAMERA_FIELDS:
            try:
                out[field].append(np.stack([_field(obs[n], field) for n in order]))
            except ValueError as exc:
                raise PerceptionError(f"cameras: field {field!r} has different shapes across cameras ({exc})") from None
    try:
        arrays = {k: np.stack(v) for k, v in out.items()}
    except ValueError as exc:
        raise PerceptionError(f"cameras: batch elements differ in shape ({exc})") from None
    if arrays["rgb"].ndim != 5 or arrays["rgb"].shape[-1] != 3:
        raise PerceptionError(f"cameras: rgb must be (H, W, 3) per camera, got {arrays['rgb'].shape[2:]}")
    return {
        "rgb": torch.from_numpy(np.ascontiguousarray(arrays["rgb"])).permute(0, 1, 4, 2, 3).to(device),
        "depth": torch.from_numpy(arrays["depth"].astype(np.float32, copy=False)).to(device),
        "segmentation": torch.from_numpy(arrays["segmentation"].astype(np.int64, copy=False)).to(device),
        "K": torch.from_numpy(arrays["K"].astype(np.float64, copy=False)).to(device),
        "T_world_cam": torch.from_numpy(arrays["T_world_cam"].astype(np.float64, copy=False)).to(device),
    }


def _field(camera: Any, name: str) -> np.ndarray:
    value = camera.get(name) if isinstance(camera, Mapping) else getattr(camera, name, None)
    if value is None:
        raise PerceptionError(f"camera record has no field {name!r} (expected {', '.join(CAMERA_FIELDS)})")
    return np.asarray(value)


def fuse_cameras(
    cameras: Mapping[str, Any] | Sequence[Mapping[str, Any]],
    workspace: Workspace | None = None,
    names: Sequence[str] | None = None,
    far: float = FAR_CLIP,
    stride: int = 1,
    edge_threshold: float | None = None,
    device: torch.device | str | None = None,
) -> PointCloud:
    """:func:`fuse` of camera records (one observation's cameras, or a list of them)."""
    t = stack_cameras(cameras, names, device)
    return fuse(
        t["rgb"],
        t["depth"],
        t["K"],
        t["T_world_cam"],
        t["segmentation"],
        workspace=workspace,
        far=far,
        stride=stride,
        edge_threshold=edge_threshold,
    )


def crop(cloud: PointCloud, workspace: Workspace) -> PointCloud:
    """The cloud with points outside the box marked invalid (the box's faces are inside)."""
    return cloud.masked(workspace.contains(cloud.xyz))


def voxel_downsample(cloud: PointCloud, voxel: float) -> PointCloud:
    """One point per occupied voxel of side ``voxel`` [m]: the mean position and colour of its points.

    The result keeps the N slots: each voxel's value is written into the slot of its first point
    (lowest index, whose segmentation id it keeps) and the voxel's other points become invalid.
    On a GPU the float sums may differ in the last bits between runs (atomic adds).

    Raises:
        PerceptionError: a voxel size that is not positive.
    """
    if not voxel > 0:
        raise PerceptionError(f"voxel: expected a size > 0 m, got {voxel}")
    B, N = cloud.valid.shape
    flat_valid = cloud.valid.reshape(-1)
    if not bool(flat_valid.any()):
        return cloud
    xyz = cloud.xyz.reshape(-1, 3)
    ijk = torch.floor(xyz / voxel).long()
    ijk = ijk - ijk[flat_valid].min(dim=0).values
    ijk = torch.where(flat_valid[:, None], ijk, 0)
    dims = ijk[flat_valid].max(dim=0).values + 1
    batch = torch.arange(B, device=cloud.device).repeat_interleave(N)
    key = ((batch * dims[0] + ijk[:, 0]) * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    key = torch.where(flat_valid, key, -1)  # all invalid points share one key, dropped below
    _, inverse = torch.unique(key, return_inverse=True)
    m = int(inverse.max()) + 1
    counts = torch.zeros(m, device=cloud.device).index_add_(0, inverse, torch.ones_like(key, dtype=torch.float32))
    mean_xyz = torch.zeros(m, 3, device=cloud.device).index_add_(0, inverse, xyz) / counts[:, None]
    mean_rgb = torch.zeros(m, 3, device=cloud.device).index_add_(0, inverse, cloud.rgb.reshape(-1, 3))
    mean_rgb = mean_rgb / counts[:, None]
    index = torch.arange(B * N, device=cloud.device)
    first = torch.full((m,), B * N, dtype=torch.int64, device=cloud.device)
    first.scatter_reduce_(0, inverse, index, "amin")
    keep = (first[inverse] == index) & flat_valid
    new_xyz = torch.where(keep[:, None], mean_xyz[inverse], xyz).reshape(B, N, 3)
    new_rgb = torch.where(keep[:, None], mean_rgb[inverse], cloud.rgb.reshape(-1, 3)).reshape(B, N, 3)
    return PointCloud(new_xyz, new_rgb, cloud.segmentation, keep.reshape(B, N))
