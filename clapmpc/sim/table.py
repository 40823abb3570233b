"""The tabletop every scene shares, and the palette its entities are coloured from.

Kept apart from the scene builder so that reading a task file needs neither MuJoCo nor a robot.
"""

from __future__ import annotations

TABLE_SIZE = (1.6, 1.4)  # [m] x, y
TABLE_CENTER_X = 0.45  # [m]
TABLE_X = (TABLE_CENTER_X - TABLE_SIZE[0] / 2, TABLE_CENTER_X + TABLE_SIZE[0] / 2)  # [m] the top's extent in x
TABLE_Y = (-TABLE_SIZE[1] / 2, TABLE_SIZE[1] / 2)  # [m] and in y

PALETTE: dict[str, tuple[float, float, float]] = {
    "red": (0.85, 0.12, 0.10), "green": (0.15, 0.65, 0.20), "blue": (0.12, 0.30, 0.85),
    "yellow": (0.95, 0.85, 0.10), "orange": (0.95, 0.50, 0.05), "purple": (0.55, 0.20, 0.70),
    "cyan": (0.10, 0.75, 0.80), "pink": (0.95, 0.45, 0.70), "white": (0.92, 0.92, 0.92),
    "black": (0.08, 0.08, 0.08), "brown": (0.50, 0.30, 0.12), "gray": (0.50, 0.50, 0.50),
}  # fmt: skip
