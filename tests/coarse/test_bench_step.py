"""The training-step benchmark of the view heads: a table, JSON, checked inputs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from clapmpc.coarse.bench_step import VIEW_MODELS, random_batch, run_bench
from clapmpc.coarse.registry import model_class
from clapmpc.errors import ConfigError
from tests.coarse.synthetic_views import single_thread  # noqa: F401 (autouse fixture)


@pytest.mark.parametrize("name", VIEW_MODELS)
def test_random_batch_fits_each_view_head(name: str) -> None:
    model = model_class(name)()
    loss, _ = model(random_batch(model.config, 2))
    assert loss.dim() == 0


def test_run_bench_writes_json(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    result = run_bench(("mask",), batch=1, steps=1, threads=1, warmup=0, json_path=out)
    assert json.loads(out.read_text()) == result
    row = result["models"]["mask"]
    assert row["params_M"] > 0 and row["wall_min_ms"] > 0


def test_run_bench_checks_its_inputs() -> None:
    with pytest.raises(ConfigError, match="steps"):
        run_bench(steps=0)
