"""`clapmpc train refiner`, run as a user would."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from clapmpc.cli import app
from clapmpc.errors import UnknownNameError
from tests.coarse.dense_demos import write_dense_demos
from tests.helpers import clapmpc


def test_train_a_refiner_and_refuse_bad_input(tmp_path: Path) -> None:
    data = write_dense_demos(tmp_path / "dense.h5", demos=2)
    out = tmp_path / "refiner"
    run = clapmpc("train", "refiner", "--kind", "residual", "--data", str(data), "--out", str(out), "--steps", "2",
                  "--batch-size", "4", "--augment", "1")  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    assert "residual: 2 steps" in run.stdout and (out / "residual.safetensors").is_file()
    bad = CliRunner().invoke(app, ["train", "refiner", "--kind", "magic", "--data", str(data), "--out", str(out)])
    assert isinstance(bad.exception, UnknownNameError) and "available: diffusion, residual" in str(bad.exception)
