"""``clapmpc bench coarse``: the coarse call timed per checkpoint on the same scenes, with ratios."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest

from clapmpc.coarse.train import TrainSettings, train_coarse
from clapmpc.eval.bench_coarse import bench_coarse
from clapmpc.eval.collect import collect
from tests.helpers import clapmpc

TINY = TrainSettings(steps=4, batch_size=4, eval_every=2, save_every=2, image_size=32, threads=1, val_fraction=0.4)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("bench_coarse")
    collect("press_button", "panda", "L1", 3, folder / "data" / "press_button.h5")
    out = folder / "ckpt"
    train_coarse(folder / "data", "planner", out, replace(TINY, steps=60, text_encoder="trainable"))
    train_coarse(folder / "data", "keypoint", out, TINY)
    return out


def test_every_checkpoint_is_timed_on_the_same_scenes(checkpoint: Path, tmp_path: Path) -> None:
    other = tmp_path / "copy"
    shutil.copytree(checkpoint, other)
    result = bench_coarse([str(checkpoint), str(other)], ["press_button"], scenes=2, repeats=2)
    rows = result["rows"]
    assert list(rows) == [str(checkpoint), str(other)] and result["reference"] == str(checkpoint)
    for row in rows.values():
        assert row["encoder"] == "trainable" and row["calls"] == 4  # 2 scenes x 2 passes
        assert row["first_pass_median_ms"] > 0 and row["repeat_median_ms"] > 0 and row["repeat_mean_ms"] > 0
    assert result["ratios"][str(checkpoint)] == {"first_pass_median_ms": 1.0, "repeat_median_ms": 1.0}


def test_the_command_writes_json_and_refuses_a_missing_folder(checkpoint: Path, tmp_path: Path) -> None:
    path = tmp_path / "coarse.json"
    out = clapmpc("bench", "coarse", "--checkpoints", str(checkpoint), "--tasks", "press_button", "--scenes", "1",
                  "--repeats", "2", "--json", str(path))  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr
    saved = json.loads(path.read_text())
    assert saved["command"].startswith("clapmpc bench coarse --checkpoints") and saved["rows"][str(checkpoint)]
    missing = clapmpc("bench", "coarse", "--checkpoints", str(tmp_path / "nowhere"))
    assert missing.returncode == 2 and "no such folder" in missing.stdout + missing.stderr
