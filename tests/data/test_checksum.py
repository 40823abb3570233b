"""Demonstration checksums: silent damage, damaged chunks, missing episodes and headers are named errors."""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from clapmpc.data.checksum import episode_digest, header_digest
from clapmpc.data.dense import read_demo
from clapmpc.data.reader import KeyframeDataset, demo_names, open_demos
from clapmpc.data.writer import DemoWriter
from clapmpc.errors import DatasetError
from clapmpc.eval.collect import collect
from clapmpc.schema import demo as S


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("demos") / "press_button.h5"
    collect("press_button", "panda", "L1", 2, path)
    return path


@pytest.fixture
def copy(demos: Path, tmp_path: Path) -> Path:
    out = tmp_path / "copy.h5"
    shutil.copyfile(demos, out)
    return out


def _offset(path: Path, dataset: str) -> int:
    with h5py.File(path, "r") as f:
        ds = f[dataset]
        return int(ds.id.get_offset() if ds.chunks is None else ds.id.get_chunk_info(0).byte_offset)


def _xor(path: Path, offset: int, length: int = 1, value: int = 0x5A) -> None:
    data = bytearray(path.read_bytes())
    for i in range(offset, offset + length):
        data[i] ^= value
    path.write_bytes(bytes(data))


def test_every_episode_carries_a_checksum_and_the_header_lists_them(demos: Path) -> None:
    with open_demos(demos) as f:
        assert demo_names(f) == ["demo_0", "demo_1"]
        assert f[S.DATA].attrs[S.EPISODES_ATTR] == "[0, 1]" and S.HEADER_DIGEST_ATTR in f[S.DATA].attrs
        for name in ("demo_0", "demo_1"):
            assert f[S.DATA][name].attrs[S.CHECKSUM_ATTR] == episode_digest(f[S.DATA][name], name)
        assert episode_digest(f[S.DATA]["demo_0"], "demo_1") != f[S.DATA]["demo_0"].attrs[S.CHECKSUM_ATTR]


def test_a_flipped_byte_in_a_plain_dataset_is_no_longer_read_silently(copy: Path) -> None:
    _xor(copy, _offset(copy, "data/demo_1/proprio/q") + 3)
    with h5py.File(copy, "r") as f:  # h5py itself reads the other numbers without complaint
        assert np.all(np.isfinite(f["data/demo_1/proprio/q"][()]))
    with pytest.raises(DatasetError, match=r"copy\.h5: demo_1: its data differ from their checksum"):
        KeyframeDataset(copy)
    with pytest.raises(DatasetError, match=r"copy\.h5: demo_1: its data differ"):
        read_demo(copy, "demo_1")
    read_demo(copy, "demo_0")  # the other episode is intact


def test_a_damaged_chunk_is_a_dataset_error_naming_the_file_and_episode(copy: Path) -> None:
    with h5py.File(copy, "r") as f:
        camera = sorted(f["data/demo_0/keyframes/0/obs/cameras"])[0]
    _xor(copy, _offset(copy, f"data/demo_0/keyframes/0/obs/cameras/{camera}/rgb"), length=64)
    with pytest.raises(DatasetError, match=r"copy\.h5: demo_0: cannot be read \(.*\); the file is damaged") as info:
        KeyframeDataset(copy)
    assert "\n" not in str(info.value)


def test_deleted_attributes_episodes_and_headers_are_refused(demos: Path, tmp_path: Path) -> None:
    cases = {
        "attr": (lambda f: f["data/demo_0/keyframes/0/intent"].attrs.__delitem__("step_text"), r"demo_0: its data"),
        "checksum": (lambda f: f["data/demo_1"].attrs.__delitem__(S.CHECKSUM_ATTR), r"demo_1: has no 'sha256'"),
        "episode": (lambda f: f["data"].__delitem__("demo_1"), r"episodes \[1\] are listed but missing"),
        "header": (lambda f: f["data"].attrs.__setitem__("robot", "ur5"), r"header differs from its checksum"),
    }
    for name, (edit, message) in cases.items():
        path = tmp_path / f"{name}.h5"
        shutil.copyfile(demos, path)
        with h5py.File(path, "a") as f:
            edit(f)
        with pytest.raises(DatasetError, match=rf"{name}\.h5: .*{message}"):
            KeyframeDataset(path)


def test_a_file_without_checksums_is_still_read(demos: Path, copy: Path) -> None:
    with h5py.File(copy, "a") as f:  # as written before checksums, task and level in the header
        for key in (S.HEADER_DIGEST_ATTR, S.EPISODES_ATTR, "task", "level"):
            del f[S.DATA].attrs[key]
        for name in ("demo_0", "demo_1"):
            del f[S.DATA][name].attrs[S.CHECKSUM_ATTR]
    assert len(KeyframeDataset(copy)) == len(KeyframeDataset(demos)) > 0
    w = DemoWriter(copy, "panda", "press_button", "L1")  # resumed as it is: no header digest added
    assert w.done() == {0, 1} and w.listed is None
    w.close()
    with pytest.raises(DatasetError, match=r"copy\.h5: holds demonstrations with task 'press_button', not 'put_on'"):
        DemoWriter(copy, "panda", "put_on", "L1")  # the episodes say which task the file is of


def test_resuming_a_damaged_file_is_refused_and_an_unlisted_whole_episode_is_kept(copy: Path) -> None:
    with h5py.File(copy, "a") as f:  # a kill between the rename and the header's update
        f[S.DATA].attrs[S.EPISODES_ATTR] = "[0]"
        f[S.DATA].attrs[S.HEADER_DIGEST_ATTR] = header_digest(f[S.DATA].attrs)
    w = DemoWriter(copy, "panda", "press_button", "L1")
    assert w.done() == {0, 1} and w.listed == {0, 1}
    w.close()
    with h5py.File(copy, "a") as f:
        f[S.DATA].attrs["task"] = "put_on"
    with pytest.raises(DatasetError, match=r"copy\.h5: the /data header differs from its checksum"):
        DemoWriter(copy, "panda", "press_button", "L1")
