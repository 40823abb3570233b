"""Dense tracks and wrist frames of format-3 demonstrations: read back, and every bad file names file and demo."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest

from clapmpc.data.dense import read_demo, read_dense, read_wrist
from clapmpc.data.reader import open_demos
from clapmpc.errors import DatasetError
from clapmpc.schema import demo as S
from tests.coarse.dense_demos import LABELS, write_dense_demos


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dense_demos(tmp_path_factory.mktemp("dense") / "dense.h5", demos=2)


def test_read_back(demos: Path) -> None:
    track, wrist = read_demo(demos, "demo_1")
    n = len(track)
    assert track.T_world_tcp.shape == (n, 4, 4) and track.q.shape == (n, 7) and track.waypoints == tuple(LABELS)
    assert track.label(0) == "" and track.label(n - 1) == "retreat"
    grasp = track.samples(0, ["grasp"])
    assert len(grasp) == 40 and np.all(np.diff(grasp) == 1) and track.label(int(grasp[0])) == "grasp"
    assert len(track.samples(1, ["grasp"])) == 0  # the grasp label belongs to key frame 0
    assert len(wrist) > 10 and wrist.rgb.shape[1:] == (32, 32, 3) and wrist.K.shape == (3, 3)
    j = wrist.nearest(int(grasp[3]))
    assert j is not None and abs(int(wrist.sample[j]) - int(grasp[3])) <= 2
    cam = wrist.camera(j)
    assert cam.depth.shape == (32, 32) and np.all(cam.segmentation == -1)


def test_no_wrist_group_means_no_frames(tmp_path: Path) -> None:
    path = write_dense_demos(tmp_path / "nowrist.h5", demos=1, wrist=False)
    track, wrist = read_demo(path, "demo_0")
    assert len(track) > 0 and len(wrist) == 0 and wrist.nearest(5) is None


def _broken(demos: Path, tmp_path: Path, edit: Callable[[h5py.Group], None]) -> Path:
    path = tmp_path / "broken.h5"
    shutil.copy(demos, path)
    with h5py.File(path, "a") as f:
        edit(f[S.DATA]["demo_1"])
    return path


def _replace(group: h5py.Group, key: str, value: np.ndarray) -> None:
    del group[key]
    group[key] = value


CASES: dict[str, tuple[Callable[[h5py.Group], None], str]] = {
    "missing key": (lambda g: g[S.PROPRIO].__delitem__("T_world_tcp"), r"lacks \['T_world_tcp'\]"),
    "no labels": (lambda g: g[S.PROPRIO].attrs.__delitem__(S.WAYPOINTS_ATTR), "no 'waypoints' attribute"),
    "bad labels": (lambda g: g[S.PROPRIO].attrs.__setitem__(S.WAYPOINTS_ATTR, json.dumps({"a": 1})), "JSON list"),
    "short track": (lambda g: _replace(g[S.PROPRIO], "gripper", np.zeros(3)), r"proprio/gripper has shape \(3,\)"),
    "label index": (
        lambda g: _replace(g[S.PROPRIO], "waypoint", np.full(len(g[S.PROPRIO]["t"]), 9, np.int16)),
        r"proprio/waypoint holds 9, expected values in \[-1, 6\)",
    ),
    "key frame index": (
        lambda g: _replace(g[S.PROPRIO], "keyframe", np.full(len(g[S.PROPRIO]["t"]), 5)),
        r"proprio/keyframe holds 5",
    ),
    "nan pose": (lambda g: g[S.PROPRIO]["T_world_tcp"].__setitem__((0, 0, 0), np.nan), "not finite"),
    "no track": (lambda g: g.__delitem__(S.PROPRIO), "no proprio group"),
    "wrist key": (lambda g: g[S.WRIST].__delitem__("K"), r"lacks \['K'\]"),
    "wrist sample": (
        lambda g: _replace(g[S.WRIST], "sample", np.full(len(g[S.WRIST]["t"]), 10**6, np.int32)),
        "wrist/sample holds 1000000",
    ),
    "wrist rgb": (lambda g: _replace(g[S.WRIST], "rgb", g[S.WRIST]["rgb"][()].astype(float)), "expected uint8"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_errors_name_file_and_demo(case: str, demos: Path, tmp_path: Path) -> None:
    edit, words = CASES[case]
    path = _broken(demos, tmp_path, edit)
    with pytest.raises(DatasetError, match=words) as info:
        read_demo(path, "demo_1")
    assert f"{path}: demo_1" in str(info.value)


def test_unknown_demo(demos: Path) -> None:
    with open_demos(demos) as f, pytest.raises(DatasetError, match=r"dense\.h5: demo_9: no such demonstration"):
        read_dense(f, "demo_9")
    with open_demos(demos) as f, pytest.raises(DatasetError, match="demo_9"):
        read_wrist(f, "demo_9")
