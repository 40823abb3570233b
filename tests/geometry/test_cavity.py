"""Cavities of height maps: the inside of bins and drawers, and what is not a container."""

from __future__ import annotations

import numpy as np
import pytest

from clapmpc.geometry.cavity import find_cavity, top_height_map
from clapmpc.geometry.pointcloud import PointCloud
from clapmpc.geometry.views import render_views
from clapmpc.geometry.workspace import DEFAULT_WORKSPACE

CELL = 0.01  # [m]
XS = np.arange(0.2, 1.0, CELL) + CELL / 2
YS = np.arange(-0.4, 0.4, CELL) + CELL / 2


def _table() -> np.ndarray:
    return np.zeros((len(XS), len(YS)))


def _box(h: np.ndarray, x: tuple[float, float], y: tuple[float, float], z: float) -> None:
    rows = (x[0] <= XS) & (x[1] > XS)
    cols = (y[0] <= YS) & (y[1] > YS)
    h[np.ix_(rows, cols)] = z


def _bin(h: np.ndarray, x0: float, y0: float, side: float, wall: float = 0.06, floor: float = 0.008) -> None:
    _box(h, (x0, x0 + side), (y0, y0 + side), wall)
    _box(h, (x0 + CELL, x0 + side - CELL), (y0 + CELL, y0 + side - CELL), floor)


def test_a_point_on_a_bin_rim_finds_the_middle_of_its_floor() -> None:
    h = _table()
    _bin(h, 0.4, -0.1, 0.16)
    cavity = find_cavity(h, XS, YS, np.array([0.405, -0.02, 0.06]))  # on the near wall
    assert cavity is not None
    np.testing.assert_allclose(cavity.center, [0.48, -0.02, 0.008], atol=0.006)
    assert cavity.area == pytest.approx(0.14 * 0.14, rel=0.05)
    assert cavity.has_room_at(np.array([0.48, -0.02])) and not cavity.has_room_at(np.array([0.405, -0.02]))


def test_a_table_among_blocks_and_a_bin_open_on_one_side_are_not_cavities() -> None:
    h = _table()
    for x, y in ((0.4, -0.1), (0.55, -0.1), (0.4, 0.05), (0.55, 0.05)):  # four blocks around a square of table
        _box(h, (x, x + 0.05), (y, y + 0.05), 0.05)
    assert find_cavity(h, XS, YS, np.array([0.5, 0.0])) is None
    h = _table()
    _bin(h, 0.4, -0.1, 0.16)
    _box(h, (0.41, 0.55), (0.05, 0.06), 0.008)  # a gap the height of the floor in one wall: water runs out
    assert find_cavity(h, XS, YS, np.array([0.48, -0.02])) is None


def test_a_hollow_too_narrow_to_hold_an_object_is_not_a_container() -> None:
    h = _table()
    _box(h, (0.4, 0.6), (-0.1, 0.1), 0.05)
    _box(h, (0.45, 0.55), (-0.015, 0.015), 0.0)  # a 3 cm slot
    assert find_cavity(h, XS, YS, np.array([0.5, 0.0])) is None
    assert find_cavity(h, XS, YS, np.array([0.5, 0.0]), min_width=0.02) is not None


def test_an_open_drawer_seen_over_the_table_keeps_its_raised_floor() -> None:
    h = _table()
    _box(h, (0.6, 0.8), (-0.15, 0.15), 0.26)  # walls
    _box(h, (0.61, 0.79), (-0.14, 0.14), 0.19)  # a floor 14 cm out and 28 cm wide
    holes = np.ix_((XS > 0.61) & (XS < 0.79), np.arange(len(YS))[(YS > -0.14) & (YS < 0.14)][::2])
    h[holes] = 0.0  # the table seen beneath it through gaps in the cloud
    cavity = find_cavity(h, XS, YS, np.array([0.58, 0.0]))  # in front of its front wall
    assert cavity is not None
    assert cavity.center[2] == pytest.approx(0.19)
    np.testing.assert_allclose(cavity.center[:2], [0.7, 0.0], atol=0.011)


def test_nothing_within_reach_and_unknown_cells() -> None:
    h = _table()
    _bin(h, 0.4, -0.1, 0.16)
    assert find_cavity(h, XS, YS, np.array([0.85, 0.3])) is None  # 30 cm away
    h[(XS > 0.45) & (XS < 0.5)] = np.nan  # a band the cameras did not see: the water runs out through it
    assert find_cavity(h, XS, YS, np.array([0.48, -0.02])) is None


def test_the_top_view_height_map_puts_each_point_in_its_cell() -> None:
    pts = np.array([[0.505, 0.105, 0.12], [0.305, -0.195, 0.03]])  # at pixel centres
    views = render_views(PointCloud.from_points(pts), DEFAULT_WORKSPACE, 96, fill_holes=False)
    for normalized, images in ((False, views.images[0]), (True, views.normalized()[0])):
        height, xs, ys = top_height_map(images, views.valid[0], DEFAULT_WORKSPACE, normalized=normalized)
        assert height.shape == (96, 96) and np.isnan(height).sum() == 96 * 96 - 2
        for p in pts:
            r, c = int(np.argmin(abs(xs - p[0]))), int(np.argmin(abs(ys - p[1])))
            assert height[r, c] == pytest.approx(p[2], abs=1e-5)
