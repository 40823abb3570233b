"""What the learned refiners read, computed by one function for training and at run time.

:func:`refiner_features` turns what a robot has near the target into two arrays:

* a **local map** (:data:`MAP_CHANNELS` × :data:`MAP_SIZE` × :data:`MAP_SIZE`): the fixed cameras'
  cloud around the target plus the wrist camera's depth back-projected into the world, with the
  gripper's own points removed geometrically (:func:`self_filter`: boxes around the fingers and the
  hand in the TCP frame, from the TCP pose and the opening; no segmentation), rendered top-down
  over a :data:`MAP_EXTENT` square centred at the *input target* (rows along world x, columns
  along world y, as the canonical top view): the top point's height over the target's
  (÷ :data:`HEIGHT_SCALE`, −1 where empty), occupancy, and the top point's RGB. An object offset
  from the target shows up offset in the map by as much.
* an **intent vector** (:data:`INTENT_DIM`): the TCP position minus the target's
  (÷ :data:`POSITION_SCALE`), the yaw difference and the target's yaw (sin and cos of twice the
  angle: a parallel gripper is symmetric), the gripper width ÷ 0.08 m, the primitive and waypoint
  one-hots (:data:`REFINED_LABELS`) and whether the tool points down.

The step text is the third input; each network embeds it with its own text encoder.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clapmpc.geometry.backprojection import FAR_CLIP
from clapmpc.observation import Camera

REFINED_LABELS: dict[str, tuple[str, ...]] = {
    "grasp": ("pre-grasp", "grasp"),
    "place": ("above", "place"),
    "press": ("above", "press"),
    "push": ("above", "behind"),
    "pull": ("pre-grasp", "grasp handle"),
}
"""Per primitive, the labels of its refined (approach) waypoints; the last is the key pose's.

The fine stage's table (``clapmpc.fine.refiner.APPROACH_LABELS``) by primitive name; a test holds
the two equal."""
PRIMITIVES = tuple(REFINED_LABELS)
WAYPOINTS = tuple(dict.fromkeys(label for labels in REFINED_LABELS.values() for label in labels))
KEY_PRIMITIVES = ("grasp", "place")
"""The primitives whose key-position error the validation reports."""

MAP_SIZE = 32  # [cells] side of the local map
MAP_EXTENT = 0.16  # [m] side of the square the local map covers
MAP_CHANNELS = 5  # height, occupancy, r, g, b
MAP_BELOW = 0.10  # [m] points lower than this under the target are left out
MAP_ABOVE = 0.10  # [m] … and higher than this above it
HEIGHT_SCALE = 0.10  # [m] height of the map's value 1
POSITION_SCALE = 0.10  # [m] the TCP offset of the intent vector's value 1
WIDTH_SCALE = 0.08  # [m] the gripper width of the intent vector's value 1
INTENT_DIM = 3 + 4 + 1 + len(PRIMITIVES) + len(WAYPOINTS) + 1

# the gripper's volume in the TCP frame (fingers open along y, the tool axis is z): every robot's
# fingers fit these (the Panda's are 18 × 26 mm and reach 10 mm past the TCP, the UR5's 20 × 16 mm)
FINGER_HALF_X = 0.016  # [m] half the fingers' depth along the TCP's x
FINGER_THICKNESS = 0.032  # [m] from the inner face outward, along y
FINGER_INNER = 0.004  # [m] how far inside the inner face points are still the finger's
FINGER_TIP = 0.022  # [m] how far the fingertips reach beyond the TCP along z
FINGER_BASE = 0.08  # [m] how far behind the TCP the fingers start
HAND_HALF = (0.045, 0.115)  # [m] half the hand's extent along the TCP's x and y
HAND_FRONT = 0.03  # [m] the hand (and the camera on it) lies more than this behind the TCP
HAND_BACK = 0.22  # [m] … and less than this


@dataclass
class RefinerFeatures:
    """A refiner's inputs besides the step text.

    Attributes:
        local_map: (MAP_CHANNELS, MAP_SIZE, MAP_SIZE) float32, see the module docstring.
        intent: (INTENT_DIM,) float32, see the module docstring.
    """

    local_map: np.ndarray
    intent: np.ndarray


def _finite(a: np.ndarray | float) -> np.ndarray:
    """``a`` as floats, with 0 where it is not finite."""
    a = np.asarray(a, dtype=float)
    return np.where(np.isfinite(a), a, 0.0)


def yaw_of(T: np.ndarray) -> float:
    """The yaw [rad] of a pose's x axis about the world z."""
    T = np.asarray(T, dtype=float)
    return float(np.arctan2(T[1, 0], T[0, 0]))


def wrap(angle: np.ndarray | float, period: float = 2 * np.pi) -> np.ndarray:
    """``angle`` wrapped into [−period/2, period/2)."""
    return (np.asarray(angle, dtype=float) + period / 2) % period - period / 2


def self_filter(points: np.ndarray, T_world_tcp: np.ndarray, width: float) -> np.ndarray:
    """(N,) bool: True for the points outside the gripper (fingers opened ``width`` [m], and the hand).

    The space between the fingers stays: what is being grasped is kept.
    """
    T = np.asarray(T_world_tcp, dtype=float)
    p = (np.asarray(points, dtype=float).reshape(-1, 3) - T[:3, 3]) @ T[:3, :3]
    x, y, z = np.abs(p[:, 0]), np.abs(p[:, 1]), p[:, 2]
    half = 0.5 * float(np.clip(_finite(width), 0.0, 0.2))
    finger = (
        (x <= FINGER_HALF_X)
        & (y >= half - FINGER_INNER)
        & (y <= half + FINGER_THICKNESS)
        & (z <= FINGER_TIP)
        & (z >= -FINGER_BASE)
    )
    hand = (x <= HAND_HALF[0]) & (y <= HAND_HALF[1]) & (z <= -HAND_FRONT) & (z >= -HAND_BACK)
    return ~(finger | hand)


_PIXELS: dict[tuple[int, int, int], np.ndarray] = {}


def _pixels(h: int, w: int, stride: int) -> np.ndarray:
    """(h'·w', 3) homogeneous pixel coordinates (u, v, 1) of every ``stride``-th pixel, row-major."""
    key = (h, w, stride)
    if key not in _PIXELS:
        v, u = np.mgrid[0:h:stride, 0:w:stride].astype(float)
        _PIXELS[key] = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
    return _PIXELS[key]


def wrist_cloud(camera: Camera | None, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The wrist camera's depth back-projected into world points (M, 3), with their uint8 colours (M, 3).

    The camera convention is :mod:`clapmpc.geometry.backprojection`'s (OpenCV, depth along the
    optical axis, no return at 0 or beyond ``FAR_CLIP``); NaN, infinite or negative pixels give no
    point either, and a camera that cannot be back-projected (bad shapes, a singular K) none at all.
    """
    empty = np.zeros((0, 3)), np.zeros((0, 3), dtype=np.uint8)
    if camera is None:
        return empty
    try:
        depth = np.asarray(camera.depth, dtype=float)[::stride, ::stride]
        K, T = np.asarray(camera.K, dtype=float), np.asarray(camera.T_world_cam, dtype=float)
        rgb = np.asarray(camera.rgb)[::stride, ::stride].reshape(-1, 3)
        M = T[:3, :3] @ np.linalg.inv(K)
        h, w = np.asarray(camera.depth).shape
        d = depth.reshape(-1)
        if rgb.shape[0] != d.shape[0] or not (np.all(np.isfinite(M)) and np.all(np.isfinite(T))):
            return empty
    except (ValueError, TypeError, IndexError, np.linalg.LinAlgError):
        return empty
    with np.errstate(invalid="ignore"):
        keep = np.isfinite(d) & (d > 0) & (d < FAR_CLIP)
    points = (_pixels(h, w, stride)[keep] @ M.T) * d[keep, None] + T[:3, 3]
    return points, rgb[keep].astype(np.uint8)


def _unit_colors(colors: np.ndarray, n: int) -> np.ndarray:
    c = np.asarray(colors)
    if c.shape != (n, 3):
        return np.full((n, 3), 0.5)
    out = c / 255.0 if c.dtype == np.uint8 else np.clip(_finite(c), 0.0, 1.0)
    return np.asarray(out, dtype=float)


def local_map(points: np.ndarray, colors: np.ndarray, center: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """The top-down map (see the module docstring) of ``points`` [m] with ``colors`` around ``center`` (3,).

    Args:
        points: (N, 3) world points; non-finite ones are ignored.
        colors: (N, 3) uint8, or floats in [0, 1].
        center: the input target's position [m].
        out: a (MAP_CHANNELS, MAP_SIZE, MAP_SIZE) float32 array to fill instead of a new one.
    """
    m = np.empty((MAP_CHANNELS, MAP_SIZE, MAP_SIZE), dtype=np.float32) if out is None else out
    m.fill(0.0)
    m[0] = -MAP_BELOW / HEIGHT_SCALE
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    c = _finite(np.asarray(center, dtype=float).reshape(3))
    if not len(p):
        return m
    rel = p - c
    cell = MAP_EXTENT / MAP_SIZE
    with np.errstate(invalid="ignore"):
        inside = (np.abs(rel[:, 0]) < MAP_EXTENT / 2) & (np.abs(rel[:, 1]) < MAP_EXTENT / 2)
        inside &= (rel[:, 2] >= -MAP_BELOW) & (rel[:, 2] <= MAP_ABOVE)
    if not inside.any():
        return m
    rel = rel[inside]
    rows = np.clip(np.floor((rel[:, 0] + MAP_EXTENT / 2) / cell), 0, MAP_SIZE - 1)
    cols = np.clip(np.floor((rel[:, 1] + MAP_EXTENT / 2) / cell), 0, MAP_SIZE - 1)
    flat = (rows * MAP_SIZE + cols).astype(np.int64)
    z = rel[:, 2]
    rgb = _unit_colors(colors, len(p))[inside]
    order = np.lexsort((z, flat))
    flat, z, rgb = flat[order], z[order], rgb[order]
    top = np.flatnonzero(np.r_[flat[1:] != flat[:-1], True])  # the highest point of each cell
    r, col = np.divmod(flat[top], MAP_SIZE)
    m[0, r, col] = z[top] / HEIGHT_SCALE
    m[1, r, col] = 1.0
    m[2:, r, col] = rgb[top].T
    return m


def intent_features(
    T_world_tcp: np.ndarray,
    target: np.ndarray,
    gripper: float,
    primitive: str,
    waypoint: str,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """The intent vector (see the module docstring); unknown primitives and labels have all-zero one-hots."""
    v = np.zeros(INTENT_DIM, dtype=np.float32) if out is None else out
    v.fill(0.0)
    T, G = _finite(T_world_tcp), _finite(target)
    v[0:3] = np.clip((T[:3, 3] - G[:3, 3]) / POSITION_SCALE, -3.0, 3.0)
    yaw_target = yaw_of(G)
    diff = yaw_of(T) - yaw_target
    v[3:7] = (np.sin(2 * diff), np.cos(2 * diff), np.sin(2 * yaw_target), np.cos(2 * yaw_target))
    v[7] = np.clip(_finite(gripper) / WIDTH_SCALE, 0.0, 1.5)
    k = 8
    if primitive in PRIMITIVES:
        v[k + PRIMITIVES.index(primitive)] = 1.0
    k += len(PRIMITIVES)
    if waypoint in WAYPOINTS:
        v[k + WAYPOINTS.index(waypoint)] = 1.0
    v[-1] = float(G[2, 2] < -0.7)
    return v


def local_cloud(
    points: np.ndarray, colors: np.ndarray, wrist: Camera | None, T_world_tcp: np.ndarray, gripper: float
) -> tuple[np.ndarray, np.ndarray]:
    """The fixed cameras' points with the wrist camera's, finite and outside the gripper: (M, 3) [m], (M, 3) uint8."""
    wp, wc = wrist_cloud(wrist)
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    c = np.asarray(colors)
    if c.shape != (len(p), 3):
        c = np.full((len(p), 3), 128, dtype=np.uint8)
    if c.dtype != np.uint8:
        c = (np.clip(_finite(c), 0.0, 1.0) * 255).astype(np.uint8)
    if len(wp):
        p, c = np.concatenate([p, wp]), np.concatenate([c, wc])
    finite = np.all(np.isfinite(p), axis=1)
    keep = finite & self_filter(np.where(finite[:, None], p, 0.0), _finite(T_world_tcp), gripper)
    return p[keep], c[keep]


def features(
    points: np.ndarray,
    colors: np.ndarray,
    T_world_tcp: np.ndarray,
    gripper: float,
    target: np.ndarray,
    primitive: str,
    waypoint: str,
    out: RefinerFeatures | None = None,
) -> RefinerFeatures:
    """The local map of a :func:`local_cloud` around ``target`` and the intent vector (see :func:`refiner_features`)."""
    target = np.asarray(target, dtype=float)
    m = local_map(points, colors, target[:3, 3], None if out is None else out.local_map)
    v = intent_features(T_world_tcp, target, gripper, primitive, waypoint, None if out is None else out.intent)
    return RefinerFeatures(m, v) if out is None else out


def refiner_features(
    points: np.ndarray,
    colors: np.ndarray,
    wrist: Camera | None,
    T_world_tcp: np.ndarray,
    gripper: float,
    target: np.ndarray,
    primitive: str,
    waypoint: str,
    out: RefinerFeatures | None = None,
) -> RefinerFeatures:
    """A refiner's local map and intent vector: :func:`features` of the :func:`local_cloud` (training and run time).

    Args:
        points: (N, 3) the fixed cameras' world points around the target [m] (may be empty).
        colors: (N, 3) their colours (uint8).
        wrist: the wrist camera's RGB-D now, or None.
        T_world_tcp: (4, 4) the TCP pose now.
        gripper: the gripper width now [m].
        target: (4, 4) the input target: the key pose to refine.
        primitive, waypoint: the intent's primitive and the waypoint label being tracked.
        out: arrays to fill instead of new ones.
    """
    cloud = local_cloud(points, colors, wrist, T_world_tcp, gripper)
    return features(*cloud, T_world_tcp, gripper, target, primitive, waypoint, out)
