"""Demonstrations: round trip, resume after an interrupted collection, bad files."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from clapmpc.data.reader import KeyframeDataset, _action_of, open_demos
from clapmpc.errors import DatasetError
from clapmpc.eval.collect import collect
from clapmpc.schema import demo as S


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("demos") / "put_on.h5"
    stats = collect("put_on", "panda", "L1", 3, path)
    assert stats == {"written": 3, "successes": 3, "already": 0}
    return path


def test_round_trip(demos: Path) -> None:
    with open_demos(demos) as f:
        names = sorted(f[S.DATA])
        assert names == ["demo_0", "demo_1", "demo_2"]
        demo = f[S.DATA]["demo_1"]
        assert demo.attrs["task"] == "put_on" and demo.attrs["level"] == "L1" and demo.attrs["success"]
        assert demo.attrs["variation"] == 1 and demo.attrs["seed"] == 0  # episode i: variation i mod 3
        assert len(demo[S.KEYFRAMES]) == 2
        t = demo[S.PROPRIO]["t"][()]
        assert np.allclose(np.diff(t), 1 / S.PROPRIO_HZ, atol=1e-3)
    ds = KeyframeDataset(demos)
    assert len(ds) == 6
    first, second = ds[0], ds[1]
    assert (
        first["rgb"].shape == (3, 3, 128, 128) and 0.0 <= float(first["rgb"].min()) <= float(first["rgb"].max()) <= 1.0
    )
    assert first["primitive"] == "grasp" and first["memory"] == []
    assert ds.action_of == list(range(6))
    assert second["primitive"] == "place" and second["memory"] == [first["step_text"]]
    assert first["step_text"].startswith("grasp the ")
    assert first["referred"] == "obj/item" and second["referred"] == "obj/base"
    seg = first["segmentation"][0]  # the front camera sees the item's geoms under their ids
    assert np.isin(seg.numpy(), first["segments"]["obj/item"]).sum() > 20
    assert {"table", "robot", "obj/item", "obj/base"} <= set(first["segments"])


def test_action_of_key_frames_are_the_reaches_leading_into_their_steps_action() -> None:
    def kf(primitive: str, text: str, memory: str = "[]") -> dict[str, str]:
        return {"primitive": primitive, "step_text": text, "memory": memory}

    pull = "pull the drawer handle"
    frames = [
        kf("reach", pull),  # a posture for the pull
        kf("pull", pull),
        kf("reach", "move back", f'["{pull}"]'),  # a retract is a step of its own
        kf("reach", "lift the block", f'["{pull}"]'),  # a REACH that is the step
        kf("reach", pull, '["x"]'),  # same text, another memory: another step
        kf("place", pull),  # a later action of the same step does not take the posture back
    ]
    assert _action_of(frames) == [1, 1, 2, 3, 4, 5]


def test_interrupted_collection_resumes_without_loss_or_duplicates(tmp_path: Path) -> None:
    path = tmp_path / "demos.h5"
    assert collect("pick_and_lift", "panda", "L1", 4, path, stop_after=2)["written"] == 2
    # a collection killed in the middle of an episode leaves a partial group behind
    with h5py.File(path, "a") as f:
        f[S.DATA].create_group(f"{S.TMP_PREFIX}2").attrs["task"] = "half written"
    stats = collect("pick_and_lift", "panda", "L1", 4, path)
    assert stats["already"] == 2 and stats["written"] == 2
    with open_demos(path) as f:
        assert sorted(f[S.DATA]) == ["demo_0", "demo_1", "demo_2", "demo_3"]
        seeds = [(int(f[S.DATA][n].attrs["variation"]), int(f[S.DATA][n].attrs["seed"])) for n in sorted(f[S.DATA])]
    assert len(set(seeds)) == 4


def test_killed_process_resumes(tmp_path: Path) -> None:
    path = tmp_path / "killed.h5"
    cmd = [
        sys.executable,
        "-m",
        "clapmpc.cli",
        "collect",
        "--task",
        "press_button",
        "--episodes",
        "40",
        "--out",
        str(path),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        proc.wait(timeout=12)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    with open_demos(path) as f:
        before = len([k for k in f[S.DATA] if k.startswith(S.DEMO_PREFIX)])
    stats = collect("press_button", "panda", "L1", before + 2, path)
    assert stats["already"] == before and stats["written"] == 2


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="file not found"):
        open_demos(tmp_path / "none.h5")
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    with pytest.raises(DatasetError, match="not a readable HDF5"):
        KeyframeDataset(junk)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.create_group("something")
    with pytest.raises(DatasetError, match="not a clapmpc demonstration file"):
        open_demos(other)


def test_robot_mismatch(demos: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy.h5"
    copy.write_bytes(demos.read_bytes())
    with pytest.raises(DatasetError, match="not 'ur5'"):
        collect("put_on", "ur5", "L1", 4, copy)


def test_resuming_another_task_or_level_or_format_is_refused(demos: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy.h5"
    copy.write_bytes(demos.read_bytes())
    with pytest.raises(DatasetError, match="task 'put_on', not 'put_in_bin'"):
        collect("put_in_bin", "panda", "L1", 4, copy)
    with pytest.raises(DatasetError, match="level 'L1', not 'L2'"):
        collect("put_on", "panda", "L2", 4, copy)
    with h5py.File(copy, "a") as f:
        f[S.DATA].attrs["format_version"] = 2
    with pytest.raises(DatasetError, match="format_version 2, not 3"):
        collect("put_on", "panda", "L1", 4, copy)
    with pytest.raises(DatasetError, match=r"format 2 has no dense tracks.*clapmpc collect"):
        open_demos(copy)


def test_a_new_file_appears_only_with_its_header(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A kill while the file is created leaves no file (the next collection starts afresh)."""
    import clapmpc.data.writer as writer

    path = tmp_path / "new.h5"

    def killed(src: object, dst: object) -> None:
        raise KeyboardInterrupt  # the moment between the header and the rename

    monkeypatch.setattr(writer.os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        writer.DemoWriter(path, "panda", "press_button", "L1")
    assert not path.exists()
    monkeypatch.undo()
    w = writer.DemoWriter(path, "panda", "press_button", "L1")
    assert w.done() == set() and w.data.attrs["task"] == "press_button"
    w.close()
