"""Run a study cell by cell, resumably, and write ``study.json``, ``study.md`` and ``study.png``.

A study (one module per study, registered in :data:`STUDIES`) names its settings (full or
``quick``), its cells and how one cell is computed; the runner does the rest:

* ``<out>/settings.json`` holds the settings; resuming with other settings is refused;
* each cell's result is written to ``<out>/cells/<key>.json`` (atomically) the moment it is done, so
  a killed study continues with the first unfinished cell and never recomputes a finished one
  (the work inside a cell resumes too: collections, training states and run folders);
* the shared work of the cells (demonstrations, checkpoints, run folders) lives under ``<out>``;
* once every cell is done the study's rows (aggregated over seeds) become ``study.json``
  (validated, :mod:`clapmpc.eval.studies.schema`), a Markdown table and a plot.
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from clapmpc.errors import ClapmpcError
from clapmpc.eval.parallel import check_backend
from clapmpc.eval.studies.report import markdown_table
from clapmpc.eval.studies.schema import CellResult, StudyFile, load_cell, write_model
from clapmpc.registry import Registry

STUDIES = Registry(
    "study",
    {
        "efficiency": "clapmpc.eval.studies.efficiency:EfficiencyStudy",
        "bins": "clapmpc.eval.studies.bins:BinsStudy",
        "async": "clapmpc.eval.studies.async_rate:AsyncStudy",
        "grasp": "clapmpc.eval.studies.grasp:GraspStudy",
    },
)
SETTINGS_FILE = "settings.json"
CELLS_DIR = "cells"
Progress = Callable[[str, int, int], None]
"""``progress(message, done, total)``: called before each cell and once all are done."""


@dataclass(frozen=True)
class Cell:
    """One cell of a study: its key (a file name) and its parameters."""

    key: str
    params: dict[str, int | float | str]


@dataclass
class Context:
    """What a cell runs with: the study folder, the settings, the parallel seam's backend and workers."""

    out: Path
    settings: dict[str, Any]
    backend: str = "process"
    workers: int = 2
    robot: str = "panda"
    log: Callable[[str], None] = field(default=lambda message: None)


class Study(Protocol):
    """What a registered study class offers the runner."""

    name: str
    title: str

    def settings(self, quick: bool) -> dict[str, Any]: ...

    def cells(self, settings: dict[str, Any]) -> list[Cell]: ...

    def run_cell(self, cell: Cell, ctx: Context) -> CellResult: ...

    def rows(self, cells: list[CellResult], settings: dict[str, Any]) -> list[dict[str, int | float | str]]: ...

    def plot(self, rows: list[dict[str, int | float | str]], path: Path | None = None) -> Any: ...


def load_study_class(name: str) -> Study:
    """The study registered as ``name``, built.

    Raises:
        UnknownNameError: ``name`` is not registered (the message lists the studies).
    """
    study: Study = STUDIES.load(name)()
    return study


def machine() -> dict[str, int | float | str]:
    """The machine the figures came from (cores, platform, Python, torch threads)."""
    import torch

    gpu = torch.cuda.get_device_name() if torch.cuda.is_available() else "none"
    return {"cpus": os.cpu_count() or 0, "platform": platform.platform(), "python": platform.python_version(),
            "torch": torch.__version__, "gpu": gpu}  # fmt: skip


def _check_settings(out: Path, settings: dict[str, Any]) -> None:
    """The folder holds no study, or this one with the same settings (else resuming would mix two)."""
    path = out / SETTINGS_FILE
    if not path.exists():
        return
    try:
        theirs = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ClapmpcError(
            f"{path}: damaged ({' '.join(str(exc).split())}); delete the folder or use another --out"
        ) from None
    ours = json.loads(json.dumps(settings))
    if theirs != ours:
        diff = sorted(k for k in set(ours) | set(theirs) if ours.get(k) != theirs.get(k))
        raise ClapmpcError(f"{out} holds a study with other settings ({', '.join(diff)}); use another --out")


def finished_cells(out: Path) -> dict[str, CellResult]:
    """The cells already stored under ``<out>/cells`` (each validated; a damaged one raises)."""
    folder = out / CELLS_DIR
    if not folder.is_dir():
        return {}
    return {p.stem: load_cell(p) for p in sorted(folder.glob("*.json"))}


def run_study(
    name: str,
    out: Path,
    quick: bool = False,
    backend: str = "process",
    workers: int = 2,
    progress: Progress | None = None,
    log: Callable[[str], None] | None = None,
    study: Study | None = None,
) -> StudyFile:
    """Run (or resume) the study ``name`` into ``out``; returns what ``study.json`` holds.

    Raises:
        UnknownNameError: an unknown study or backend.
        ClapmpcError: ``out`` holds another study or other settings, or a damaged cell file.
    """
    check_backend(backend)
    study = study or load_study_class(name)
    settings = {"study": study.name, "quick": quick, **study.settings(quick)}
    _check_settings(out, settings)
    cells = study.cells(settings)
    out.mkdir(parents=True, exist_ok=True)
    (out / SETTINGS_FILE).write_text(json.dumps(settings, indent=2))
    done = finished_cells(out)
    ctx = Context(out, settings, backend, workers, log=log or (lambda message: None))
    for k, cell in enumerate(cells):
        if progress:
            progress(cell.key, k, len(cells))
        if cell.key in done:
            continue
        t0 = time.perf_counter()
        result = study.run_cell(cell, ctx)
        result = result.model_copy(update={"seconds": round(time.perf_counter() - t0, 1)})
        write_model(out / CELLS_DIR / f"{cell.key}.json", result)  # stored the moment it is done
        done[cell.key] = result
    if progress:
        progress("done", len(cells), len(cells))
    results = [done[c.key] for c in cells]
    rows = study.rows(results, settings)
    report = StudyFile(study=study.name, quick=quick, settings=settings, machine=machine(), cells=results, rows=rows)  # type: ignore[arg-type]
    write_model(out / "study.json", report)
    (out / "study.md").write_text(f"# {study.title}\n\n{_label(quick)}\n\n{markdown_table(rows)}\n")
    study.plot(rows, out / "study.png")
    return report


def _label(quick: bool) -> str:
    if quick:
        return (
            "**Quick run** (`--quick`: tiny data, few training steps, 1–2 episodes per cell): "
            "it checks the code paths; its numbers are no evidence."
        )
    return "Full run: the settings are in `settings.json`, every cell in `cells/`."
