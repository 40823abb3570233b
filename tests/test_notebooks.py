"""Every notebook runs from top to bottom (in a small setting) and is stored without outputs."""

from __future__ import annotations

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).parents[1] / "notebooks"

# notebook: (environment for its small setting, what its outputs must say)
CASES = {
    "01_quickstart.ipynb": (
        {"CLAPMPC_CHECKPOINT": "none"},  # the notebook trains its tiny one
        ["success: True", "coarse", "per tick"],  # the oracle episode; the learned one reported its latency
    ),
    "02_refiners.ipynb": (
        {"CLAPMPC_QUICK": "1"},
        [
            "residual: 4 steps",
            "diffusion: 4 steps",
            "qp: refiner",
            "residual: refiner",
            "diffusion: refiner",
            "qp         success",
        ],
    ),
    "03_studies.ipynb": (
        {"CLAPMPC_STUDIES": "quick"},  # the notebook runs the quick async study itself
        ["async (quick): 2 cells", "| every | level | success_mean |", "async/every8: {'every': 8}"],
    ),
    "04_new_robot.ipynb": (
        {"CLAPMPC_CHECKPOINT": "none"},  # a tiny Panda-trained planner
        ["wrote", "→ success: True", "learned on xarm7_nb", "per tick"],  # imported; oracle; learned zero-shot
    ),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_notebook_is_stored_without_outputs(name: str) -> None:
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    assert all(not c.get("outputs") and c.get("execution_count") is None for c in nb.cells if c.cell_type == "code")


@pytest.mark.parametrize("name", sorted(CASES))
def test_notebook_executes(name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    env, expected = CASES[name]
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    monkeypatch.setenv("CLAPMPC_NOTEBOOK_OUT", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    for key, value in env.items():
        monkeypatch.setenv(key, str(tmp_path / value) if key == "CLAPMPC_CHECKPOINT" else value)
    client = NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": os.getcwd()}})
    client.execute()
    text = "".join(o.get("text", "") for c in nb.cells for o in c.get("outputs", []))
    missing = [e for e in expected if e not in text]
    assert not missing, missing
    if name == "04_new_robot.ipynb":
        assert "cannot:" not in text  # the imported arm can do every family
