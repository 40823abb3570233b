"""Coarse training labels derived from recorded demonstrations (no simulator needed).

For a key frame (a :class:`~clapmpc.data.reader.KeyframeDataset` item) :class:`LabelMaker` fuses the
cameras, renders the canonical views and derives, under the batch keys of :mod:`clapmpc.schema.batch`:

* keypoints (CLAP, :mod:`clapmpc.data.keypoint_labels`): a Gaussian heatmap per view around the
  projection of the intent's target point (the TCP position of ``T_world_tcp``), the target's
  pixels, the grasp yaw bin, the object's width across the fingers and whether the gripper is
  closed after the step;
* masks and grasp maps (LGGD, :mod:`clapmpc.data.grasp_labels`): the referred entity's mask in the
  top view (through the segmentation ids carried by the fused cloud) and in every camera image,
  and planar grasp maps over the top view from the grasp the oracle executed and its symmetric
  alternatives;
* macro tokens (Libra-VLA, :mod:`clapmpc.data.token_labels`): TCP displacements over a horizon from
  the 50 Hz proprio trajectory, quantized by a :class:`~clapmpc.tokens.MacroTokenCodec` fitted on
  the dataset; they are labelled per demonstration file, not per item.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from clapmpc.data.grasp_labels import (
    MAX_WIDTH,
    camera_masks,
    entity_ids,
    grasp_candidates,
    grasp_maps,
    grasp_width,
    is_square_footprint,
    object_points,
    view_masks,
)
from clapmpc.data.keypoint_labels import (
    grasp_yaw,
    gripper_closed_after,
    is_top_down,
    target_heatmaps,
    target_pixels,
    yaw_bin,
)
from clapmpc.errors import DatasetError
from clapmpc.geometry.pointcloud import PointCloud, fuse
from clapmpc.geometry.projection import DEFAULT_SIZE
from clapmpc.geometry.views import render_views
from clapmpc.geometry.workspace import DEFAULT_WORKSPACE, Workspace
from clapmpc.schema import batch as K

CAMERA_MASKS = "camera_masks"  # extra item key: (V, H, W) bool, the referred entity in every camera
TARGET = "target"  # extra item key: (3,) the target point [m]
PRIMITIVES_WITH_GRASP = ("grasp",)  # top-down grasps: the ones with planar grasp maps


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
        try:
            T = np.asarray(item["T_world_tcp"], dtype=float)
        except KeyError:
            raise DatasetError("key frame item has no 'T_world_tcp' (a KeyframeDataset item expected)") from None
        target = torch.as_tensor(T[:3, 3], dtype=torch.float32)
        ids = entity_ids(item.get("segments", {}), str(item.get("referred", "")))
        mask = view_masks(views, ids)[0, 0]
        primitive = str(item.get("primitive", ""))
        S = self.size
        grasp, weight = torch.zeros(4, S, S), torch.zeros(S, S)
        yaw_class, width = K.IGNORE_INDEX, math.nan
        if primitive in PRIMITIVES_WITH_GRASP and ids and is_top_down(T):
            points = object_points(cloud, ids)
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
