"""Tables and plots of study rows (and the aggregation every study shares).

Rows are flat dicts; a table has their keys as columns (in first-seen order), and a plot draws
one line per series against one parameter, one panel per quantity, with ± std error bars.
The notebook ``notebooks/03_studies.ipynb`` redraws the plots from ``study.json`` with
:func:`plot_rows`.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

Row = dict[str, int | float | str]


def markdown_table(rows: Sequence[Row]) -> str:
    """A Markdown table of ``rows`` (floats to 3 decimals)."""
    columns: list[str] = []
    for row in rows:
        columns += [k for k in row if k not in columns]
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for row in rows:
        cells = [_fmt(row.get(c, "")) for c in columns]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _fmt(value: Any) -> str:
    return f"{value:.3f}" if isinstance(value, float) else str(value)


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and (population) standard deviation, rounded to 4 decimals; (0, 0) for none."""
    if not values:
        return 0.0, 0.0
    return round(float(np.mean(values)), 4), round(float(np.std(values)), 4)


@dataclass(frozen=True)
class Panel:
    """One panel of a study plot: ``y`` (and ``yerr``, a column of stds) against the plot's x column."""

    y: str
    label: str
    yerr: str | None = None


def plot_rows(
    rows: Sequence[Row],
    x: str,
    series: Sequence[str],
    panels: Sequence[Panel],
    path: Path | None = None,
    title: str = "",
    logx: bool = False,
) -> Any:
    """One panel per quantity, one line per distinct value of the ``series`` columns; saved to ``path`` if given.

    Returns:
        The matplotlib figure.
    """
    import matplotlib

    if path is not None:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 3.4), squeeze=False)
    lines: dict[str, list[Row]] = defaultdict(list)
    for row in rows:
        lines[" ".join(f"{row[s]}" for s in series) or "all"].append(row)
    categories = list(dict.fromkeys(r[x] for r in rows))
    categorical = any(isinstance(v, str) for v in categories)

    def position(value: int | float | str) -> float:
        return float(categories.index(value)) if categorical else float(value)

    for ax, panel in zip(axes[0], panels, strict=True):
        for name, members in lines.items():
            members = sorted((r for r in members if panel.y in r), key=lambda r: position(r[x]))
            xs = [position(r[x]) for r in members]
            ys = [float(r[panel.y]) for r in members]
            err = [float(r[panel.yerr]) for r in members] if panel.yerr else None
            ax.errorbar(xs, ys, yerr=err, marker="o", capsize=3, label=name)
        ax.set_xlabel(x)
        ax.set_ylabel(panel.label)
        if categorical:
            ax.set_xticks(range(len(categories)), [str(c) for c in categories])
        elif logx:
            ax.set_xscale("log", base=2)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig
