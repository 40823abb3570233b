"""Which obstacles an intent's fingers may touch, chosen by geometry, never by names.

An intent that names no allowed contacts (a learned planner knows no object names) may touch
the obstacles reaching into its target region (:func:`clapmpc.world.perceived.target_region`)
and, when placing or reaching with closed fingers (a lift), the obstacle nearest the TCP within
``held_radius`` (what it holds). Large supports (the table: any side over 0.4 m) never are.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from clapmpc.fine.obstacles import Obstacle
from clapmpc.intent import Intent, Primitive
from clapmpc.world.perceived import target_region

CONTACT_PRIMITIVES = (Primitive.GRASP, Primitive.PLACE, Primitive.RELEASE, Primitive.PUSH, Primitive.PULL,
                      Primitive.PRESS)  # fmt: skip
SUPPORT_SIZE = 0.4  # [m] obstacles with a side longer than this are supports, never auto-allowed


def _distance(box: tuple[np.ndarray, np.ndarray], p: np.ndarray) -> float:
    """Distance from a point to a box (lo, hi) [m] (0 inside)."""
    return float(np.linalg.norm(p - np.clip(p, box[0], box[1])))


def contacts_by_geometry(
    intent: Intent, obstacles: Mapping[str, Obstacle], tcp: np.ndarray, holding: bool, held_radius: float
) -> tuple[str, ...]:
    """The obstacle names ``intent`` may touch (see the module docstring); ``tcp``: where the hand is [m]."""
    boxes = {o.name: o.world_box() for o in obstacles.values()}
    movable = {n: b for n, b in boxes.items() if float((b[1] - b[0]).max()) <= SUPPORT_SIZE}
    names: set[str] = set()
    region = target_region(intent)
    if region is not None:
        names = {n for n, (lo, hi) in movable.items() if np.all(lo <= region.hi) and np.all(hi >= region.lo)}
    if holding:
        near = [(_distance(b, tcp), n) for n, b in movable.items()]
        if near and min(near)[0] < held_radius:
            names.add(min(near)[1])
    return tuple(sorted(names))
