"""The wrist camera between planning ticks: what it shows the perceived world, and when it looks.

The fixed cameras rebuild the world at every planning tick. In between, the wrist camera sees
what they cannot (the inside of a drawer or a bin, the far side of an object, what the arm hid
from them) from close by. :meth:`~clapmpc.world.perceived.PerceivedWorld.update_wrist` adds the
voxels it sees occupied and clears the ones it sees *through*: a voxel is cleared only when every
pixel its cube covers has a return beyond it (:func:`seen_through`), so a thin object between two
pixel rays is never cleared, and only within :attr:`WristConfig.clear_range`, where a pixel is
smaller than a voxel.

How often it looks is the policy's choice (``PolicyConfig.wrist_every``), in control time, so that
an episode replays the same in simulation whatever the machine's speed; each refresh's cost is
measured (``PerceivedWorld.wrist_ms``), and the time budget is that rate times that cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from clapmpc.errors import PerceptionError
from clapmpc.observation import Camera
from clapmpc.world.pieces import pixels_of

MAX_WINDOW = 8  # [px] half width of the widest pixel window a cube is checked over (nearer ones are not cleared)


@dataclass(frozen=True)
class WristConfig:
    """How the wrist camera refreshes the perceived world.

    Attributes:
        see_range: wrist points farther than this from the camera are not added [m].
        near: nor points nearer than this to the TCP [m]: there the wrist sees the object the
            fingers work on, partly hidden by them and moving with them (a grasp closing, a held
            object), which the target region and the held piece already cover. Added, they failed
            11 of 16 learned L1 grasp-and-place episodes.
        clear_range: voxels farther than this from the camera are never cleared [m].
    """

    see_range: float = 0.6
    near: float = 0.08
    clear_range: float = 0.45

    def __post_init__(self) -> None:
        for name in ("see_range", "clear_range", "near"):
            if not getattr(self, name) > 0:
                raise PerceptionError(f"WristConfig.{name} must be > 0 m, got {getattr(self, name)}")


def seen_through(centers: np.ndarray, camera: Camera, resolution: float, max_range: float) -> np.ndarray:
    """Which voxel cubes (centres N×3, side ``resolution``) ``camera`` sees entirely through.

    True where every pixel in the window the cube's bounding sphere projects to has a return more
    than the sphere's radius beyond the centre, and the centre lies within ``max_range`` in front
    of the camera. Unknown depth (0) is never seen through.
    """
    out = np.zeros(len(centers), dtype=bool)
    if not len(centers):
        return out
    K = np.asarray(camera.K, dtype=float)
    depth = np.asarray(camera.depth, dtype=np.float32)  # 0 where unknown: never beyond
    h, w = depth.shape
    radius = 0.5 * math.sqrt(3.0) * resolution
    front, u, v, z = pixels_of(centers, camera, radius)
    half = np.ceil(radius * max(K[0, 0], K[1, 1]) / (z[front] - radius)).astype(int)  # the sphere's window [px]
    inside = (u - half >= 0) & (u + half < w) & (v - half >= 0) & (v + half < h) & (half <= MAX_WINDOW)
    inside &= z[front] <= max_range
    rows = front[inside]
    u, v, half = u[inside], v[inside], half[inside]
    for r in np.unique(half):
        lowest = ndimage.minimum_filter(depth, size=2 * int(r) + 1, mode="constant", cval=0.0)
        sel = half == r
        out[rows[sel]] = lowest[v[sel], u[sel]] > z[rows[sel]] + radius
    return out
