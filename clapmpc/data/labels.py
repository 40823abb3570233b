"""Coarse training labels derived from recorded demonstrations (no simulator needed).

For a key frame (a :class:`~clapmpc.data.reader.KeyframeDataset` item) :class:`LabelMaker` fuses the
cameras, renders the canonical views and derives, under the batch keys of :mod:`clapmpc.schema.batch`:

* keypoints (CLAP): a Gaussian heatmap per view around the projection of the intent's target point
  (the TCP position of ``T_world_tcp``), the target's pixels, the grasp yaw bin, the object's width
  across the fingers and whether the gripper is closed after the step;
* masks and grasp maps (LGGD): the referred entity's mask in the top view (through the segmentation
  ids carried by the fused cloud) and in every camera image, and planar grasp maps over the top view
  (:data:`GRASP_CHANNELS`) from the grasp the oracle executed and its symmetric alternatives;
* macro tokens (Libra-VLA): TCP displacements over a horizon from the 50 Hz proprio trajectory,
  quantized by a :class:`~clapmpc.tokens.MacroTokenCodec` fitted on the dataset (see
  :func:`fit_token_codec` and :func:`keyframe_tokens`).

Grasp angles are TCP yaws: a top-down grasp at yaw θ has ``T_world_tcp[:3, :3] = Rz(θ) · diag(1, −1, −1)``,
its fingers close along the TCP's y axis (sin θ, −cos θ, 0) and its pads lie along (cos θ, sin θ, 0).
θ and θ + π are the same grasp, which the double-angle maps (cos 2θ, sin 2θ) and yaw bins over
[0, π) encode; a square or round footprint also admits θ + π/2.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from torch import Tensor

from clapmpc.data.reader import demo_names, open_demos
from clapmpc.errors import DatasetError, PerceptionError
from clapmpc.geometry.pointcloud import PointCloud, fuse
from clapmpc.geometry.views import (
    DEFAULT_SIZE,
    DEFAULT_WORKSPACE,
    Views,
    Workspace,
    pixel_centers,
    pixel_to_world,
    render_views,
    world_to_pixel,
)
from clapmpc.schema import batch as K
from clapmpc.schema import demo as S
from clapmpc.tokens import MacroTokenCodec

GRASP_CHANNELS = ("quality", "cos2", "sin2", "width")
MAX_WIDTH = 0.08  # [m] normalizes the width map (the Panda's and the UR5 gripper's opening)
CLOSED_BELOW = 0.01  # [m] a commanded width under this closes the gripper
CAMERA_MASKS = "camera_masks"  # extra item key: (V, H, W) bool, the referred entity in every camera
TARGET = "target"  # extra item key: (3,) the target point [m]
PRIMITIVES_WITH_GRASP = ("grasp",)  # top-down grasps: the ones with planar grasp maps


# -- keypoints --------------------------------------------------------------------------------
def target_heatmaps(
    target: Any,
    workspace: Workspace = DEFAULT_WORKSPACE,
    size: int = DEFAULT_SIZE,
    sigma: float = 2.0,
    normalize: str = "sum",
) -> Tensor:
    """Gaussian heatmaps (B, 3, S, S) around the projections of target points in every view.

    Args:
        target: (3,) or (B, 3) world points [m].
        workspace: the views' box.
        size: S [px].
        sigma: standard deviation [px].
        normalize: ``"sum"`` (each view sums to 1; a view the target falls outside of is all zeros)
            or ``"peak"`` (the value at the target is 1).

    Raises:
        PerceptionError: a non-positive sigma, an unknown normalization, a non-finite target.
    """
    if not sigma > 0 or normalize not in ("sum", "peak"):
        raise PerceptionError(f"sigma must be > 0 px and normalize 'sum' or 'peak'; got {sigma}, {normalize!r}")
    p = torch.as_tensor(np.asarray(target, dtype=np.float32) if not isinstance(target, Tensor) else target).float()
    p = p.reshape(-1, 3)
    if not bool(torch.isfinite(p).all()):
        raise PerceptionError(f"target: must be finite, got {p.tolist()}")
    uv, _ = world_to_pixel(p, workspace, size)  # (B, 3, 2)
    d2 = ((pixel_centers(size, p.device)[None, None] - uv[:, :, None, None, :]) ** 2).sum(dim=-1)
    h = torch.exp(-d2 / (2 * sigma**2))
    if normalize == "peak":
        return h
    total = h.sum(dim=(-1, -2), keepdim=True)
    return torch.where(total > 1e-12, h / total.clamp_min(1e-12), 0.0)


def target_pixels(target: Any, workspace: Workspace = DEFAULT_WORKSPACE, size: int = DEFAULT_SIZE) -> Tensor:
    """(B, 3, 2) continuous (row, col) [px] of target points in every view (``schema.batch.TARGET_PIXELS``)."""
    p = torch.as_tensor(np.asarray(target, dtype=np.float32) if not isinstance(target, Tensor) else target)
    uv, _ = world_to_pixel(p.float().reshape(-1, 3), workspace, size)
    return uv.flip(-1)


def grasp_yaw(T_world_tcp: Any) -> float:
    """TCP yaw [rad] of a top-down grasp pose (the angle of its x axis in the world xy plane)."""
    T = np.asarray(T_world_tcp, dtype=float)
    return float(math.atan2(T[1, 0], T[0, 0]))


def yaw_bin(yaw: float, bins: int) -> int:
    """The class of a grasp yaw among ``bins`` equal bins over [0, π) (yaw and yaw + π are one grasp)."""
    return min(int((yaw % math.pi) / (math.pi / bins)), bins - 1)


def is_top_down(T_world_tcp: Any, tolerance: float = 0.1) -> bool:
    """True if the TCP's z axis points down within ``tolerance`` [rad]."""
    z = np.asarray(T_world_tcp, dtype=float)[:3, 2]
    return bool(z[2] < -math.cos(tolerance))


def gripper_closed_after(primitive: str, gripper_width: float, closed_below: float = CLOSED_BELOW) -> float:
    """1.0 if the gripper is closed once the step is done, 0.0 if open, NaN if the step leaves it as it was.

    Follows the fine stage's expansion of each primitive: grasp and press close; place, push, pull and
    release end open (unless a place or push commands a width); reach sets a width only if given.
    """
    w = float(gripper_width)
    given = math.isfinite(w)
    if primitive in ("grasp", "press"):
        return 1.0 if not given or w < closed_below else 0.0
    if primitive in ("pull", "release"):
        return 0.0
    if primitive in ("place", "push"):
        return 0.0 if not given else float(w < closed_below)
    return float(w < closed_below) if given else math.nan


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
def _object_points(cloud: PointCloud, ids: Sequence[int], b: int = 0) -> np.ndarray:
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


# -- one key frame ----------------------------------------------------------------------------
@dataclass(frozen=True)
class LabelMaker:
    """Derives the coarse labels of one key frame (a ``KeyframeDataset`` item); use it as a transform.

    Attributes:
        workspace: the views' box.
        size: S, the views' side [px].
        sigma: heatmap standard deviation [px].
        yaw_bins: classes of the grasp yaw over [0, π).
        max_width: normalizes the width map [m].
        grasp_sigma_along, grasp_sigma_across: grasp map Gaussians [px] (see :func:`grasp_maps`).
        square: force (True/False) or infer (None) the extra π/2 symmetry of the grasped object.
        splat: passed to :func:`~clapmpc.geometry.views.render_views`.
    """

    workspace: Workspace = DEFAULT_WORKSPACE
    size: int = DEFAULT_SIZE
    sigma: float = 2.0
    yaw_bins: int = 12
    max_width: float = MAX_WIDTH
    grasp_sigma_along: float = 3.0
    grasp_sigma_across: float = 1.0
    square: bool | None = None
    splat: int = 0

    def cloud(self, item: Mapping[str, Any]) -> PointCloud:
        """The fused cloud (B = 1) of an item's cameras."""
        try:
            return fuse(
                item["rgb"][None],
                item["depth"][None],
                item["K"][None],
                item["T_world_cam"][None],
                item["segmentation"][None],
                workspace=self.workspace,
            )
        except KeyError as exc:
            raise DatasetError(f"key frame item has no {exc.args[0]!r} (a KeyframeDataset item expected)") from None

    def __call__(self, item: Mapping[str, Any]) -> dict[str, Any]:
        """Labels of one item, without a batch dimension.

        Returns:
            ``schema.batch`` keys: VIEWS (3, 7, S, S) normalized, VALID (3, S, S), HEATMAPS (3, S, S),
            TARGET_PIXELS (3, 2), YAW_BIN (), WIDTH (), GRIPPER_CLOSED (), MASK (S, S), GRASP (4, S, S),
            GRASP_WEIGHT (S, S); and :data:`TARGET` (3,) [m], :data:`CAMERA_MASKS` (V, H, W).
        """
        cloud = self.cloud(item)
        views = render_views(cloud, self.workspace, self.size, splat=self.splat, allow_empty=True)
        T = np.asarray(item["T_world_tcp"], dtype=float)
        target = torch.as_tensor(T[:3, 3], dtype=torch.float32)
        ids = entity_ids(item.get("segments", {}), str(item.get("referred", "")))
        mask = view_masks(views, ids)[0, 0]
        primitive = str(item.get("primitive", ""))
        S = self.size
        grasp, weight = torch.zeros(4, S, S), torch.zeros(S, S)
        yaw_class, width = K.IGNORE_INDEX, math.nan
        if primitive in PRIMITIVES_WITH_GRASP and ids and is_top_down(T):
            points = _object_points(cloud, ids)
            yaw = grasp_yaw(T)
            square = self.square if self.square is not None else is_square_footprint(points)
            yaws = grasp_candidates(yaw, square)
            widths = [grasp_width(points, T[:3, 3], y) for y in yaws]
            if bool(mask.any()):
                grasp, weight = grasp_maps(
                    mask, T[:3, 3], yaws, widths, self.workspace, self.grasp_sigma_along, self.grasp_sigma_across,
                    self.max_width,
                )  # fmt: skip
            yaw_class, width = yaw_bin(yaw, self.yaw_bins), widths[0]
        return {
            K.VIEWS: views.normalized()[0],
            K.VALID: views.valid[0],
            K.HEATMAPS: target_heatmaps(target, self.workspace, S, self.sigma)[0],
            K.TARGET_PIXELS: target_pixels(target, self.workspace, S)[0],
            K.YAW_BIN: torch.tensor(yaw_class, dtype=torch.int64),
            K.WIDTH: torch.tensor(width, dtype=torch.float32),
            K.GRIPPER_CLOSED: torch.tensor(
                gripper_closed_after(primitive, float(item.get("gripper_width", math.nan))), dtype=torch.float32
            ),
            K.MASK: mask.float(),
            K.GRASP: grasp,
            K.GRASP_WEIGHT: weight,
            TARGET: target,
            CAMERA_MASKS: camera_masks(item["segmentation"], ids),
        }


# -- macro tokens -----------------------------------------------------------------------------
_ROBOTS: dict[str, Any] = {}


def tcp_trajectory(f: h5py.File, demo: str, robot: Any | None = None) -> dict[str, np.ndarray]:
    """The TCP trajectory of a demonstration from its proprio joints (at ``schema.PROPRIO_HZ``).

    Args:
        f: an open demonstration file.
        demo: the demonstration's group name (``"demo_3"``).
        robot: a :class:`~clapmpc.robot.model.RobotModel`; default: the file's robot, by name.

    Returns:
        ``t`` (T,) [s], ``q`` (T, n) [rad], ``T_world_tcp`` (T, 4, 4), ``gripper`` (T,) [m].

    Raises:
        DatasetError: no such demonstration or no proprio trajectory in it.
    """
    from clapmpc.robot.model import RobotModel

    try:
        p = f[S.DATA][demo][S.PROPRIO]
        t, q, gripper = p["t"][()], p["q"][()], p["gripper"][()]
    except KeyError:
        raise DatasetError(f"{f.filename}: {demo} has no {S.PROPRIO} trajectory (t, q, gripper)") from None
    if robot is None:
        name = str(f[S.DATA].attrs["robot"])
        if name not in _ROBOTS:
            _ROBOTS[name] = RobotModel.from_name(name)
        robot = _ROBOTS[name]
    T = np.stack([np.array(robot.tcp_pose(qi), dtype=float) for qi in q]) if len(q) else np.zeros((0, 4, 4))
    return {"t": np.asarray(t, dtype=float), "q": np.asarray(q), "T_world_tcp": T, "gripper": np.asarray(gripper)}


def tcp_features(T_world_tcp: np.ndarray, gripper: np.ndarray | None = None, yaw: bool = False) -> np.ndarray:
    """(T, A) per-sample action features: TCP x, y, z [m], optionally the unwrapped yaw [rad], then the gripper [m]."""
    T = np.asarray(T_world_tcp, dtype=float)
    cols = [T[:, :3, 3]]
    if yaw:
        cols.append(np.unwrap(np.arctan2(T[:, 1, 0], T[:, 0, 0]))[:, None])
    if gripper is not None:
        cols.append(np.asarray(gripper, dtype=float).reshape(-1, 1))
    return np.concatenate(cols, axis=1)


def feature_names(yaw: bool = False, gripper: bool = True) -> tuple[str, ...]:
    """Names of the displacement dimensions of :func:`tcp_features`."""
    return ("dx", "dy", "dz") + (("dyaw",) if yaw else ()) + (("dgripper",) if gripper else ())


def macro_displacements(
    features: np.ndarray, chunk: int, horizon: int, starts: Sequence[int] | np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Displacements of the features over ``horizon`` consecutive chunks of ``chunk`` samples.

    Token h of start t is ``features[t + (h + 1)·chunk] − features[t + h·chunk]``.

    Args:
        features: (T, A) from :func:`tcp_features`.
        chunk: samples per token (at 50 Hz, 10 samples = 0.2 s).
        horizon: H, tokens per start.
        starts: sample indices to start from (default: every sample).

    Returns:
        values (M, H, A) (NaN past the end of the trajectory) and valid (M, H) bool.

    Raises:
        DatasetError: a chunk or horizon < 1, or a start outside the trajectory.
    """
    if chunk < 1 or horizon < 1:
        raise DatasetError(f"chunk and horizon must be ≥ 1; got {chunk}, {horizon}")
    x = np.asarray(features, dtype=float)
    n = len(x)
    s = np.arange(n) if starts is None else np.asarray(starts, dtype=int).reshape(-1)
    if len(s) and (s.min() < 0 or s.max() >= n):
        raise DatasetError(f"starts must lie in [0, {n}); got {s.min()}…{s.max()}")
    a = s[:, None] + chunk * np.arange(horizon)[None]  # (M, H) chunk starts
    b = a + chunk
    valid = b < n
    values = np.full((len(s), horizon, x.shape[1]), np.nan)
    values[valid] = x[b[valid]] - x[a[valid]]
    return values, valid


def keyframe_steps(proprio_q: np.ndarray, keyframe_q: np.ndarray) -> np.ndarray:
    """The proprio sample of each key frame: the first sample nearest its joints, in order.

    Key frames are not time-stamped; each is matched to the sample whose joints are nearest to the
    key frame's (searching forward from the previous key frame's sample, so repeated poses keep
    their order).
    """
    q = np.asarray(proprio_q, dtype=float)
    out = np.zeros(len(keyframe_q), dtype=int)
    start = 0
    for i, kq in enumerate(np.asarray(keyframe_q, dtype=float)):
        if start >= len(q):
            out[i] = len(q) - 1
            continue
        d = np.linalg.norm(q[start:] - kq, axis=1)
        out[i] = start + int(np.argmin(d))
        start = out[i]
    return out


def fit_token_codec(
    paths: Path | str | Sequence[Path | str],
    bins: int,
    chunk: int,
    horizon: int = 1,
    percentiles: tuple[float, float] = (1.0, 99.0),
    yaw: bool = False,
    gripper: bool = True,
    stride: int = 1,
    successes_only: bool = True,
    symmetric: bool = False,
) -> MacroTokenCodec:
    """A codec fitted on the displacements of every demonstration (every ``stride``-th start, every token).

    Raises:
        DatasetError: unreadable files, or no displacement at all (trajectories shorter than a chunk).
    """
    files = [paths] if isinstance(paths, str | Path) else list(paths)
    chunks: list[np.ndarray] = []
    for path in files:
        with open_demos(path) as f:
            for name in demo_names(f):
                if successes_only and not bool(f[S.DATA][name].attrs.get("success", False)):
                    continue
                tr = tcp_trajectory(f, name)
                feats = tcp_features(tr["T_world_tcp"], tr["gripper"] if gripper else None, yaw)
                if len(feats) <= chunk:
                    continue
                values, valid = macro_displacements(feats, chunk, horizon, np.arange(0, len(feats), stride))
                chunks.append(values[valid])
    if not chunks or not sum(len(c) for c in chunks):
        raise DatasetError(f"{', '.join(map(str, files))}: no trajectory longer than a chunk of {chunk} samples")
    return MacroTokenCodec.fit(
        np.concatenate(chunks), bins, percentiles, symmetric=symmetric, names=feature_names(yaw, gripper)
    )


def token_labels(values: np.ndarray, valid: np.ndarray, codec: MacroTokenCodec) -> np.ndarray:
    """Token ids (M, H, A) of displacements, ``schema.batch.IGNORE_INDEX`` where not valid."""
    out = np.full(values.shape, K.IGNORE_INDEX, dtype=np.int64)
    if valid.any():
        out[valid] = codec.encode(values[valid])
    return out


def keyframe_tokens(
    path: Path | str,
    codec: MacroTokenCodec,
    chunk: int,
    horizon: int,
    yaw: bool = False,
    gripper: bool = True,
    successes_only: bool = True,
) -> dict[tuple[str, str], np.ndarray]:
    """Token labels (H, A) starting at every key frame, keyed like ``KeyframeDataset.index`` (demo, key frame).

    Raises:
        DatasetError: the codec's dimensions do not match the features asked for.
    """
    dims = 3 + int(yaw) + int(gripper)
    if codec.dims != dims:
        raise DatasetError(f"the codec has {codec.dims} dimensions, the features (yaw={yaw}, gripper={gripper}) {dims}")
    out: dict[tuple[str, str], np.ndarray] = {}
    with open_demos(path) as f:
        for name in demo_names(f):
            demo = f[S.DATA][name]
            if successes_only and not bool(demo.attrs.get("success", False)):
                continue
            tr = tcp_trajectory(f, name)
            feats = tcp_features(tr["T_world_tcp"], tr["gripper"] if gripper else None, yaw)
            keys = sorted(demo[S.KEYFRAMES], key=int)
            kq = np.stack([demo[S.KEYFRAMES][k][S.OBS]["q"][()] for k in keys])
            steps = keyframe_steps(tr["q"], kq)
            values, valid = macro_displacements(feats, chunk, horizon, steps)
            labels = token_labels(values, valid, codec)
            for k, lab in zip(keys, labels, strict=True):
                out[(name, k)] = lab
    return out
