"""Demonstrations collected by worker processes: the same episodes as one process writes, resumable."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from clapmpc.data.reader import open_demos
from clapmpc.errors import DatasetError
from clapmpc.eval.collect import collect
from clapmpc.schema import demo as S


def _episodes(path: Path) -> dict[str, tuple[int, int, int, np.ndarray]]:
    with open_demos(path) as f:
        return {
            name: (
                int(g.attrs["variation"]),
                int(g.attrs["seed"]),
                len(g[S.KEYFRAMES]),
                g[S.KEYFRAMES]["0"][S.INTENT]["T_world_tcp"][()],
            )
            for name, g in f[S.DATA].items()
        }


def test_workers_write_what_one_process_writes(tmp_path: Path) -> None:
    serial, parallel = tmp_path / "serial.h5", tmp_path / "parallel.h5"
    assert collect("press_button", "panda", "L1", 3, serial)["written"] == 3
    assert collect("press_button", "panda", "L1", 2, parallel, workers=2)["written"] == 2
    stats = collect("press_button", "panda", "L1", 3, parallel, workers=2)  # resumes: only the missing one
    assert stats == {"written": 1, "successes": 1, "already": 2}
    a, b = _episodes(serial), _episodes(parallel)
    assert sorted(a) == sorted(b) == ["demo_0", "demo_1", "demo_2"]
    for name in a:
        assert a[name][:3] == b[name][:3]
        np.testing.assert_allclose(a[name][3], b[name][3])


def test_workers_must_be_positive(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="workers must be at least 1"):
        collect("press_button", "panda", "L1", 1, tmp_path / "x.h5", workers=0)
