"""Cavities in a top-view height map: where "put it in the X" should put things.

A keypoint for "in the bin" or "in the drawer" may land on the container's rim or front wall
(the part of a drawer that a pull grounds its name to). The inside of a container is what a
height map shows as a *cavity*: where rain would stand, because every way out climbs a wall.
:func:`find_cavity` finds the cavity nearest a point and its innermost spot (the cells farthest
from the cavity's edge), so a place can aim at the middle of the floor rather than at the wall.

Cells are the pixels of the top canonical view (:mod:`clapmpc.geometry.views`): rows run along
+x, columns along +y, and a pixel's height is the z of the highest point it sees. Water runs
out through pixels that see nothing, and they are never inside.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import torch

from clapmpc.geometry.projection import VIEWS, XYZ, pixel_to_world
from clapmpc.geometry.workspace import Workspace

DEFAULT_REACH = 0.15  # [m] how far from the point a cavity may start
DEFAULT_RIM = 0.2  # [m] how far beyond that its walls are looked for
DEFAULT_DEPTH = 0.02  # [m] how deep water must stand on a cell for it to be inside
DEFAULT_MIN_WIDTH = 0.05  # [m] narrower hollows (a gap between two blocks, a handle) are not containers


@dataclass(frozen=True)
class Cavity:
    """A cavity of a height map.

    Attributes:
        center: (3,) the innermost spot's x, y [m] and the floor's height [m].
        area: the cavity's area [m²].
        room: (n, 2) x, y [m] of the cells with room around them: a square of the search's
            ``min_width`` centred on one lies inside the cavity.
        spacing: the cells' (row, column) spacing [m].
    """

    center: np.ndarray
    area: float
    room: np.ndarray
    spacing: tuple[float, float]

    def has_room_at(self, point: np.ndarray) -> bool:
        """Whether ``point`` (x, y …) [m] falls on a cell with room around it."""
        d = np.abs(self.room - np.asarray(point)[:2]) <= np.asarray(self.spacing) / 2
        return bool(np.any(d.all(axis=1)))


def find_cavity(
    height: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    near: np.ndarray,
    reach: float = DEFAULT_REACH,
    rim: float = DEFAULT_RIM,
    depth: float = DEFAULT_DEPTH,
    min_width: float = DEFAULT_MIN_WIDTH,
) -> Cavity | None:
    """The cavity of a height map nearest to a point, or None when there is none within reach.

    A cell is inside a cavity when rain would stand on it at least ``depth`` deep: every way
    from it to the edge of the square searched climbs that much (the square is ``near ±
    (reach + rim)``). The floor is the upper quartile of the cavity's heights, so points seen
    below a raised floor (the table under an open drawer, seen from the side) do not lower it.

    Args:
        height: (R, C) height [m] of each cell; NaN where unknown (water runs through).
        xs: (R,) x [m] of each row's cell centres; ys: (C,) y [m] of each column's.
        near: (2,) or (3,) the point [m] (only x, y are used).
        reach: the cavity's nearest cell is at most this far from ``near`` [m].
        rim: how far beyond ``reach`` the walls may stand [m].
        depth: how deep water stands inside [m].
        min_width: the side of the smallest square the cavity must hold [m].
    """
    half = reach + rim
    rows = np.flatnonzero(np.abs(xs - near[0]) <= half)
    cols = np.flatnonzero(np.abs(ys - near[1]) <= half)
    if len(rows) < 3 or len(cols) < 3:
        return None
    r0, c0 = rows[0], cols[0]
    h = height[r0 : rows[-1] + 1, c0 : cols[-1] + 1]
    inside = _water(np.where(np.isnan(h), -np.inf, h)) - h >= depth  # NaN compares False
    spacing = float(abs(xs[1] - xs[0])), float(abs(ys[1] - ys[0]))
    erosions = max(0, int(np.ceil(min_width / (2 * min(spacing)) - 0.5)))  # 2k + 1 cells hold min_width
    target = np.array([near[0], near[1]])

    def xy(cells: np.ndarray) -> np.ndarray:
        return np.stack([xs[cells[:, 0] + r0], ys[cells[:, 1] + c0]], axis=1)

    best: tuple[float, np.ndarray] | None = None
    for comp in _components(inside):
        mask = np.zeros_like(inside)
        mask[comp[:, 0], comp[:, 1]] = True
        if not _eroded(mask, erosions).any():
            continue
        gap = float(np.min(np.linalg.norm(xy(comp) - target, axis=1)))
        if gap <= reach and (best is None or gap < best[0]):
            best = (gap, mask)
    if best is None:
        return None
    mask = best[1]
    cells = np.argwhere(mask)
    floor = float(np.percentile(h[mask], 75))
    center = np.append(xy(_innermost(mask)).mean(axis=0), floor)
    room = xy(np.argwhere(_eroded(mask, erosions)))
    return Cavity(center, len(cells) * spacing[0] * spacing[1], room, spacing)


def top_height_map(
    images: torch.Tensor, valid: torch.Tensor, workspace: Workspace, normalized: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One element's top view as a height map: (height (S, S), xs (S,), ys (S,)) [m].

    Args:
        images: (3, 7, S, S) canonical views of one batch element (:class:`~clapmpc.geometry.views.Views`).
        valid: (3, S, S) their valid pixels.
        workspace: the (single) box they were rendered from.
        normalized: whether the XYZ channels are normalized to [-1, 1] (``Views.normalized()``).
    """
    k = VIEWS.index("top")
    S = int(images.shape[-1])
    z = images[k, XYZ][2].double().numpy().copy()
    lo, hi = (float(workspace.lo[2]), float(workspace.hi[2]))
    if normalized:
        z = lo + (z + 1.0) / 2.0 * (hi - lo)
    z[~valid[k].numpy()] = np.nan
    i = torch.arange(S, dtype=torch.float32)
    world = pixel_to_world(torch.stack([i, i], dim=1), torch.zeros(S), "top", workspace, S).double().numpy()
    return z, world[:, 0], world[:, 1]  # pixel (i, i) is row i (an x) and column i (a y)


def _components(mask: np.ndarray) -> list[np.ndarray]:
    """4-connected components of a boolean grid, each as (n, 2) cell indices."""
    seen = np.zeros_like(mask, dtype=bool)
    out = []
    R, C = mask.shape
    for start in zip(*np.nonzero(mask), strict=True):
        if seen[start]:
            continue
        seen[start] = True
        queue, comp = deque([start]), []
        while queue:
            r, c = queue.popleft()
            comp.append((r, c))
            for rr, cc in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
                if 0 <= rr < R and 0 <= cc < C and mask[rr, cc] and not seen[rr, cc]:
                    seen[rr, cc] = True
                    queue.append((rr, cc))
        out.append(np.asarray(comp))
    return out


def _water(h: np.ndarray) -> np.ndarray:
    """The level rain would stand at on each cell of a height map that drains over its edge.

    Morphological reconstruction by erosion: the level starts at the height on the edge and
    infinitely high inside, and each cell's level falls to the lowest of its 4-neighbours' (but
    not below its own height) until nothing changes.
    """
    level = np.full_like(h, np.inf)
    level[0], level[-1], level[:, 0], level[:, -1] = h[0], h[-1], h[:, 0], h[:, -1]
    while True:
        low = level.copy()
        np.minimum(low[1:], level[:-1], out=low[1:])
        np.minimum(low[:-1], level[1:], out=low[:-1])
        np.minimum(low[:, 1:], level[:, :-1], out=low[:, 1:])
        np.minimum(low[:, :-1], level[:, 1:], out=low[:, :-1])
        low = np.maximum(low, h)
        if np.array_equal(low, level):
            return level
        level = low


def _eroded(mask: np.ndarray, times: int) -> np.ndarray:
    """A boolean grid eroded ``times`` times by the 4-neighbour cross (cells off the grid are False)."""
    for _ in range(times):
        out = mask.copy()
        out[1:] &= mask[:-1]
        out[:-1] &= mask[1:]
        out[:, 1:] &= mask[:, :-1]
        out[:, :-1] &= mask[:, 1:]
        out[0], out[-1], out[:, 0], out[:, -1] = False, False, False, False
        mask = out
    return mask


def _innermost(mask: np.ndarray) -> np.ndarray:
    """(n, 2) cells of a non-empty boolean grid that survive the most erosions (its innermost part)."""
    while True:
        eroded = _eroded(mask, 1)
        if not eroded.any():
            return np.argwhere(mask)
        mask = eroded
