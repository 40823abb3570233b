"""notebooks/04_new_robot.ipynb runs from top to bottom (a tiny Panda-trained planner) and is stored without outputs."""

from __future__ import annotations

import os
from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).parents[1] / "notebooks" / "04_new_robot.ipynb"


def test_new_robot_notebook_is_stored_without_outputs() -> None:
    nb = nbformat.read(NOTEBOOK, as_version=4)
    assert all(not c.get("outputs") and c.get("execution_count") is None for c in nb.cells if c.cell_type == "code")


def test_new_robot_notebook_executes(tmp_path: Path, monkeypatch) -> None:
    nb = nbformat.read(NOTEBOOK, as_version=4)
    monkeypatch.setenv("CLAPMPC_NOTEBOOK_OUT", str(tmp_path))
    monkeypatch.setenv("CLAPMPC_CHECKPOINT", str(tmp_path / "none"))  # the notebook trains its tiny one
    monkeypatch.setenv("MPLBACKEND", "Agg")
    client = NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": os.getcwd()}})
    client.execute()
    text = "".join(o.get("text", "") for c in nb.cells for o in c.get("outputs", []))
    assert "wrote" in text and "cannot:" not in text  # imported, and it can do every family
    assert "→ success: True" in text  # the oracle episode on the new arm
    assert "learned on xarm7_nb" in text and "per tick" in text
