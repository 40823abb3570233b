"""Names of the batch keys every coarse model reads, in one place.

A batch is a plain ``dict[str, Any]`` of tensors (and one list of strings). Shapes use B (batch),
V = 3 canonical views ordered top, front, left, C = 7 channels (rgb in [0, 1], normalized depth,
world xyz normalized to [-1, 1] over the workspace box), S the view side [px], H the token horizon,
A the action dims of a token step, P the proprio size.

Inputs:
    VIEWS: (B, 3, 7, S, S) float, the canonical views.
    VALID: (B, 3, S, S) bool, True where a view pixel saw a point.
    TEXT: list of B strings: the step instruction (keypoint, mask) or the task instruction (tokens).
    PROPRIO: (B, P) float, normalized proprioception (tokens).

Targets:
    HEATMAPS: (B, 3, S, S) float, per-view target heatmaps, each view sums to 1 (keypoint).
    TARGET_PIXELS: (B, 3, 2) float, (row, col) [px] of the keypoint in each view; optional, the
        heatmap argmax otherwise (keypoint).
    YAW_BIN: (B,) long, grasp yaw bin over [0, π); -1 = ignore (keypoint).
    WIDTH: (B,) float, gripper width [m]; NaN = ignore (keypoint).
    GRIPPER_CLOSED: (B,) float, 1 = closed after the step, 0 = open; NaN = ignore (keypoint).
    MASK: (B, S, S) float in {0, 1}, the referred object in the top view (mask).
    GRASP: (B, 4, S, S) float: quality [0, 1], cos 2θ, sin 2θ, width / max_width [0, 1] (mask).
    GRASP_WEIGHT: (B, S, S) float ≥ 0, where the grasp maps are supervised (mask).
    TOKENS: (B, H, A) long, macro token ids in [0, N); -1 = ignore (tokens).

The learned refiners (:mod:`clapmpc.coarse.refiner_inputs`) read a local map and an intent vector:
    LOCAL_MAP: (B, 5, M, M) float, the top-down map around the input target (refiners).
    INTENT: (B, F) float, TCP and key pose relative to each other, primitive and waypoint (refiners).
    RESIDUAL: (B, 5) float, key pose correction dx, dy, dz [m], dyaw [rad], dwidth [m]; a NaN
        dwidth is not supervised (residual).
    CHUNK: (B, H, 5) float, the next H TCP states dx, dy, dz [m], dyaw [rad] from the current TCP
        and the gripper width [m] (diffusion).
"""

from __future__ import annotations

VIEWS = "views"
VALID = "valid"
TEXT = "text"
PROPRIO = "proprio"

HEATMAPS = "heatmaps"
TARGET_PIXELS = "target_pixels"
YAW_BIN = "yaw_bin"
WIDTH = "width"
GRIPPER_CLOSED = "gripper_closed"

MASK = "mask"
GRASP = "grasp"
GRASP_WEIGHT = "grasp_weight"

TOKENS = "tokens"

IGNORE_INDEX = -1
"""Class target that is not supervised (``YAW_BIN``, ``TOKENS``)."""

LOCAL_MAP = "local_map"
INTENT = "intent"
RESIDUAL = "residual"
CHUNK = "chunk"
