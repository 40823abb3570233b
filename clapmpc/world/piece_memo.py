"""Convex pieces kept across refreshes of the perceived world, reused only where they would come out the same.

Between two planning ticks most of a scene has not moved: a block at rest gives the same
occupied voxels, and its decomposition (:func:`clapmpc.world.pieces.decompose`) would be worked
out again from scratch. A decomposition is a function of three things only: the component's
voxels, the occupancy of the component's bounding box (the empty voxels a hull may cover), and
whether the cameras saw through the voxels it probed. :class:`PieceMemo` keeps each
decomposition with the voxels it probed and what the cameras said of them; it gives it again only
for the same voxels and box occupancy, and only after the current cameras say the same of every
probed voxel. The pieces are therefore exactly those a fresh decomposition would give. The hull
of a piece depends on its voxels alone and is kept too.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import astuple, dataclass
from typing import Any

import numpy as np

from clapmpc.world.pieces import FreeSpace, PieceConfig, VoxelGrid, decompose, hull_vertices


def digest(*arrays: np.ndarray) -> bytes:
    """A short key of arrays' shapes and bytes."""
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        h.update(str(a.shape).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.digest()


@dataclass(frozen=True)
class _Decomposition:
    parts: list[np.ndarray]
    probed: np.ndarray  # (P, 3) voxels whose seen-free state the decomposition asked for
    seen: np.ndarray  # (P,) what the cameras said of them then


class PieceMemo:
    """See the module docstring.

    Args:
        size: decompositions (and as many hulls) kept, the least recently used dropped first.
    """

    def __init__(self, size: int = 256):
        self.size = size
        self._parts: OrderedDict[bytes, _Decomposition] = OrderedDict()
        self._hulls: OrderedDict[bytes, np.ndarray] = OrderedDict()
        self.hits = self.misses = 0

    def __repr__(self) -> str:
        return f"PieceMemo(size={self.size}, kept={len(self._parts)}, hits={self.hits}, misses={self.misses})"

    def clear(self) -> None:
        self._parts.clear()
        self._hulls.clear()

    def parts(self, component: np.ndarray, space: FreeSpace, config: PieceConfig) -> list[np.ndarray]:
        """The convex parts of one component (voxel indices M×3), as :func:`decompose` gives them."""
        comp = component[np.lexsort(component.T[::-1])]
        lo, hi = comp.min(0), comp.max(0) + 1
        box = space.occupied[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
        key = digest(comp, box, np.asarray(astuple(config)))
        found = self._parts.get(key)
        if found is not None and (not len(found.probed) or np.array_equal(space.free(found.probed), found.seen)):
            self._parts.move_to_end(key)
            self.hits += 1
            return found.parts
        self.misses += 1
        space.asked = []
        try:
            parts = decompose(comp, space, config)
            asked = space.asked
        finally:
            space.asked = None
        probed = np.concatenate([a for a, _ in asked]) if asked else np.zeros((0, 3), dtype=np.int64)
        seen = np.concatenate([s for _, s in asked]) if asked else np.zeros(0, dtype=bool)
        self._parts[key] = _Decomposition(parts, probed, seen)
        _trim(self._parts, self.size)
        return parts

    def hull(self, part: np.ndarray, grid: VoxelGrid, grow: float) -> np.ndarray:
        """:func:`hull_vertices` of a part, kept by its voxels (and ``grow``)."""
        key = digest(part, np.asarray([grow, grid.resolution, *grid.lo]))
        found = self._hulls.get(key)
        if found is None:
            found = self._hulls[key] = hull_vertices(part, grid, grow)
            _trim(self._hulls, self.size)
        else:
            self._hulls.move_to_end(key)
        return found


def _trim(kept: OrderedDict[bytes, Any], size: int) -> None:
    while len(kept) > size:
        kept.popitem(last=False)
