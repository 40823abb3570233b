"""The refiners' training rows from dense demonstrations: targets, labels, chunks, maps, the split and the cache."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import torch

from clapmpc.coarse.refiner_data import (
    AUG,
    COARSE,
    GT,
    RefinerOptions,
    RefinerSamples,
    eval_rows,
    read_coarse_targets,
)
from clapmpc.coarse.refiner_inputs import MAP_EXTENT, MAP_SIZE, PRIMITIVES
from clapmpc.data.dense import read_demo
from clapmpc.errors import DatasetError
from tests.coarse.dense_demos import write_dense_demos

SHIFT = np.array([0.012, -0.008, 0.004])  # the fake coarse stage's error [m]


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dense_demos(tmp_path_factory.mktemp("refiner_data") / "dense.h5", demos=4)


def _coarse(path: Path) -> dict:
    """Coarse targets: every key frame's demonstrated key pose moved by SHIFT."""
    out: dict = {}
    for d in range(4):
        track, _ = read_demo(path, f"demo_{d}")
        for k, label in ((0, "grasp"), (1, "place")):
            key = track.samples(k, [label])
            T = track.T_world_tcp[key[-1]].copy()
            T[:3, 3] += SHIFT
            out.setdefault(f"demo_{d}", {})[str(k)] = {"key_pose": T.tolist()}
    return {str(path.resolve()): out}


def test_rows_hold_the_targets_labels_and_chunks(demos: Path) -> None:
    calls: list[tuple[int, int]] = []
    s = RefinerSamples.build([demos], None, RefinerOptions(augment=2), val_fraction=0.25, coarse=_coarse(demos),
                             progress=lambda d, n: calls.append((d, n)))  # fmt: skip
    t = s.tensors
    assert calls[-1] == (8, 8)  # 4 successful demonstrations × (grasp, place); the failed one is left out
    assert len(s.demos) == 4 and int(t["val"].sum()) * 4 == len(s)  # one demonstration in four validates
    kinds = t["kind"].tolist()
    assert kinds[:4] == [GT, COARSE, AUG, AUG] and len(s) == 4 * len(s.count)  # each entry: GT, coarse, 2 draws
    res = t["residual"]
    assert torch.all(res[t["kind"] == GT][:, :4] == 0)
    assert torch.allclose(res[t["kind"] == COARSE][:, :3], -torch.tensor(SHIFT, dtype=torch.float32), atol=1e-6)
    grasp = t["primitive"] == PRIMITIVES.index("grasp")
    assert torch.isnan(res[grasp][:, 4]).all()  # closed on the block (reached 0.04, commanded 0.035): no width label
    assert torch.isnan(res[~grasp][:, 4]).all()  # the place keeps its width: not supervised
    aug = res[t["kind"] == AUG]
    assert (aug[:, :3].abs().max() < 0.05) and ((aug[:, :3] + torch.tensor(SHIFT)).norm(dim=-1) < 0.02).all()
    chunk = t["chunk"]
    assert chunk.shape[1:] == (8, 5) and torch.isfinite(chunk).all()
    last = t["entry"] == t["entry"][t["primitive"] == PRIMITIVES.index("grasp")].max()  # the grasp's last sample
    held = chunk[last][0]
    assert torch.allclose(held[-1], held[-2]) and torch.allclose(held[-1, 4], torch.tensor(0.04), atol=1e-6)
    rows = eval_rows(s)
    assert rows and all(kinds[r] == COARSE and bool(t["val"][r]) for r in rows)
    gt, coarse = t["kind"] == GT, t["kind"] == COARSE
    assert torch.equal(t["intent_shifted"][gt], t["intent"][gt])
    # shifted: the TCP as if it had followed the coarse target, so its offset from the target is the GT row's
    assert torch.allclose(t["intent_shifted"][coarse][:, :3], t["intent"][gt][:, :3], atol=1e-5)
    assert not torch.allclose(t["intent"][coarse][:, :3], t["intent"][gt][:, :3], atol=1e-3)
    batch = s.batch([1, 5], shifted=1.0)
    assert torch.equal(batch["intent"], t["intent_shifted"][[1, 5]])


def test_an_offset_target_shows_the_object_offset_in_the_map(demos: Path) -> None:
    s = RefinerSamples.build([demos], None, RefinerOptions(augment=1), val_fraction=0.25, coarse=_coarse(demos))
    t = s.tensors
    first = int(s.first[0])  # the first grasp sample: far above the block, the fixed cameras see it
    red = lambda m: (m[2] > 0.7) & (m[3] < 0.3) & (m[1] > 0)  # noqa: E731
    gt, coarse = t["local_map"][first].float(), t["local_map"][first + 1].float()
    cell = MAP_EXTENT / MAP_SIZE
    r0, c0 = [v.float().mean().item() for v in torch.nonzero(red(gt), as_tuple=True)]
    r1, c1 = [v.float().mean().item() for v in torch.nonzero(red(coarse), as_tuple=True)]
    assert abs(r0 - (MAP_SIZE / 2 - 0.5)) < 1.0 and abs(c0 - (MAP_SIZE / 2 - 0.5)) < 1.0
    assert abs((r1 - r0) + SHIFT[0] / cell) < 0.7 and abs((c1 - c0) + SHIFT[1] / cell) < 0.7


def test_predicted_rows_replace_demonstrated_ones_of_the_same_sample(demos: Path) -> None:
    s = RefinerSamples.build([demos], None, RefinerOptions(augment=2), val_fraction=0.25, coarse=_coarse(demos))
    gt = s.rows(GT, False)
    assert s.predicted(gt, 0.0) == gt
    swapped = s.predicted(gt, 1.0)
    entry, kind = s.tensors["entry"], s.tensors["kind"]
    assert all(entry[a] == entry[b] and kind[b] != GT for a, b in zip(gt, swapped, strict=True))
    assert all(kind[b] == COARSE for b in s.predicted(gt, 1.0, random=False))


def _same(a: torch.Tensor, b: torch.Tensor) -> bool:
    return a.dtype == b.dtype and torch.equal(a.nan_to_num(), b.nan_to_num()) and torch.equal(a.isnan(), b.isnan())


def test_the_cache_is_used_and_a_damaged_one_is_rebuilt(demos: Path, tmp_path: Path) -> None:
    options = RefinerOptions(augment=1)
    first = RefinerSamples.build([demos], tmp_path, options, val_fraction=0.25)
    (cached,) = tmp_path.glob("refiner_*.safetensors")
    calls: list[int] = []
    t0 = time.perf_counter()
    again = RefinerSamples.build([demos], tmp_path, options, val_fraction=0.25, progress=lambda d, n: calls.append(d))
    assert not calls and time.perf_counter() - t0 < 2.0
    assert all(_same(first.tensors[k], again.tensors[k]) for k in first.tensors)
    assert not (first.tensors["kind"] == COARSE).any()  # no coarse targets: bootstrapped ones only
    data = bytearray(cached.read_bytes())
    data[-10] ^= 0xFF
    cached.write_bytes(bytes(data))
    rebuilt = RefinerSamples.build([demos], tmp_path, options, val_fraction=0.25, progress=lambda d, n: calls.append(d))
    assert calls and all(_same(first.tensors[k], rebuilt.tensors[k]) for k in first.tensors)
    other = RefinerSamples.build([demos], tmp_path, RefinerOptions(augment=2), val_fraction=0.25)
    assert len(other) > len(first) and len(list(tmp_path.glob("refiner_*.safetensors"))) == 2


def test_files_without_refined_key_frames_and_bad_coarse_files(tmp_path: Path) -> None:
    path = write_dense_demos(tmp_path / "failed.h5", demos=0)  # only the failed demonstration
    with pytest.raises(DatasetError, match="no successful demonstration with a refined key frame"):
        RefinerSamples.build([path], None, RefinerOptions())
    assert read_coarse_targets(tmp_path) is None
    (tmp_path / "coarse_targets.json").write_text("{not json")
    with pytest.raises(DatasetError, match=r"coarse_targets\.json: not a coarse-targets file"):
        read_coarse_targets(tmp_path)


def test_a_pressed_key_pose_keeps_the_commanded_depth() -> None:
    """A button's spring stops the TCP short of the command: the label is the command's depth, not where it stopped."""
    from clapmpc.coarse.refiner_samples import _key_pose

    T = np.eye(4)
    T[:3, 3] = [0.5, 0.1, 0.06]  # where the TCP came to rest on the button
    commanded = np.array([0.51, 0.1, 0.05])
    np.testing.assert_allclose(_key_pose(T, commanded, "press")[:3, 3], [0.5, 0.1, 0.05])
    np.testing.assert_allclose(_key_pose(T, commanded, "grasp")[:3, 3], [0.5, 0.1, 0.06])  # free space: where it acted
