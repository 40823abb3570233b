"""Where `robot place` stands an arm: in the middle of the bases that reach the whole task area."""

from __future__ import annotations

import numpy as np
import pytest

from clapmpc.robot import reach
from clapmpc.robot.reach import TaskArea, propose_base


class _FakeReacher:
    """Reaches every point from a base x in [lo, hi], half of them elsewhere."""

    lo, hi = 0.0, 0.0

    def __init__(self, robot: object, T_world_base: np.ndarray, starts: int = 0, seed: int = 0):
        self.x = float(T_world_base[0, 3])

    def reached(self, points: list[np.ndarray]) -> list[bool]:
        inside = self.lo - 1e-9 <= self.x <= self.hi + 1e-9
        return [inside or i % 2 == 0 for i in range(len(points))]


@pytest.mark.parametrize(("lo", "hi", "expected"), [(0.02, 0.17, 0.095), (0.22, 0.22, 0.22), (0.3, 0.4, 0.27)])
def test_the_base_is_the_middle_of_those_that_reach_everything(
    monkeypatch: pytest.MonkeyPatch, lo: float, hi: float, expected: float
) -> None:
    monkeypatch.setattr(reach, "Reacher", type("R", (_FakeReacher,), {"lo": lo, "hi": hi}))
    area = TaskArea(x=(0.35, 0.6), y=(-0.36, 0.22), z=(0.03, 0.2))
    xyz, _yaw, fraction = propose_base(None, area)  # type: ignore[arg-type]
    assert xyz[0] == pytest.approx(expected, abs=1e-6) and xyz[1] == pytest.approx(-0.07)
    assert fraction == (1.0 if lo <= 0.27 else 0.5)  # none from 0.27 m back reaches it all: the best partial one
