"""The refiners notebook runs from top to bottom (in its quick setting) and is stored without outputs."""

from __future__ import annotations

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).parents[1] / "notebooks" / "02_refiners.ipynb"


def test_refiners_notebook_is_stored_without_outputs() -> None:
    nb = nbformat.read(NOTEBOOK, as_version=4)
    assert all(not c.get("outputs") and c.get("execution_count") is None for c in nb.cells if c.cell_type == "code")


def test_refiners_notebook_executes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    nb = nbformat.read(NOTEBOOK, as_version=4)
    monkeypatch.setenv("CLAPMPC_NOTEBOOK_OUT", str(tmp_path))
    monkeypatch.setenv("CLAPMPC_QUICK", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    client = NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": os.getcwd()}})
    client.execute()
    text = "".join(o.get("text", "") for c in nb.cells for o in c.get("outputs", []))
    assert "residual: 4 steps" in text and "diffusion: 4 steps" in text  # both refiners trained
    for name in ("qp", "residual", "diffusion"):
        assert f"{name}: refiner" in text  # each refiner's episode ran and reported its latency
    assert "qp         success" in text  # the oracle with no refinement succeeds
