"""Where a place in a container aims the held object's centre: an open drawer, or a bin's free quarter."""

from __future__ import annotations

import numpy as np

from clapmpc.sim.cabinets import CabinetSpec
from clapmpc.sim.entities import ContainerSpec

DROP_HEIGHT = 0.03  # [m] the held object's bottom is released this far above the floor it goes on


def drawer_place_center(cab: CabinetSpec, k: int, bottom: np.ndarray, half: float) -> np.ndarray:
    """The centre [m] of an object of half height ``half`` put in drawer ``k``, whose bottom panel is at ``bottom``.

    It aims at the middle of the part of the drawer that is out of the cabinet.
    """
    front = cab.position[0] - (max(d.depth for d in cab.drawers) + 0.02) / 2  # the cabinet's open face
    drawer_front = bottom[0] - cab.drawers[k].depth / 2
    x = min(bottom[0], (front + drawer_front) / 2)  # the middle of the part that is out
    return np.array([x, bottom[1], bottom[2] + half + DROP_HEIGHT])


def bin_place_center(c: ContainerSpec, half: float, others: list[np.ndarray]) -> np.ndarray:
    """The centre [m] of an object of half height ``half`` put in the bin ``c``.

    The bin's middle, or, if some of ``others`` (the other objects' positions [m]) are in it, the
    quarter of the bin farthest from them.
    """
    center = np.array([c.position[0], c.position[1], 0.008 + half + DROP_HEIGHT])
    inside = [
        p for p in others if abs(p[0] - c.position[0]) < c.size[0] / 2 and abs(p[1] - c.position[1]) < c.size[1] / 2
    ]
    if inside:  # the free quarter of the bin farthest from what is already in it
        q = min(c.size[0], c.size[1]) / 4
        spots = [center + np.array([sx * q, sy * q, 0.0]) for sx in (-1, 1) for sy in (-1, 1)]
        center = max(spots, key=lambda s: min(np.linalg.norm(s[:2] - p[:2]) for p in inside))
    return center
