"""The refiner bench's report: ``refiners.md``, ``refiners.html`` and their plots, from ``refiners.json``.

Plots: success per level per refiner (grouped bars, ± std over seeds), each refiner's latency
[ms per call] beside the fine stage's [µs per tick], and the overlay episode's TCP path per
refiner seen from above (x–y) and from the side (x–z). ``clapmpc report DIR`` writes this report
too when ``DIR`` holds a ``refiners.json``; an evaluation's own report then carries the table.
"""

from __future__ import annotations

import html
import json
from pathlib import Path
from typing import Any

from rich.table import Table

from clapmpc.errors import ClapmpcError
from clapmpc.eval.bench_refiners import OVERLAY_FILE, REFINERS_FILE, WORLD_TEXT
from clapmpc.eval.report import _html_table, _md_table, _save, _success_axis

COLOURS = {"qp": "#4c72b0", "residual": "#55a868", "diffusion": "#c44e52", "diffusion_unfiltered": "#dd8452"}
STYLE = "body{font-family:sans-serif;max-width:60em;margin:2em auto}td,th{border:1px solid #ccc;padding:.2em .6em}"


def load_bench(out: Path) -> dict[str, Any]:
    """The content of ``out/refiners.json``.

    Raises:
        ClapmpcError: the file is missing, not JSON, or lacks the rows.
    """
    path = out / REFINERS_FILE
    if not path.is_file():
        raise ClapmpcError(f"{out}: no {REFINERS_FILE} (run `clapmpc bench refiners --out {out}` first)")
    try:
        bench: dict[str, Any] = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ClapmpcError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(bench.get("rows"), list):
        raise ClapmpcError(f"{path}: missing the field 'rows'; is this a refiner bench?")
    return bench


def _num(value: float | None, fmt: str) -> str:
    return "–" if value is None else format(value, fmt)


def refiner_table(bench: dict[str, Any]) -> list[list[str]]:
    """The rows of ``refiners.json`` as strings (the first row is the header)."""
    rows = [["refiner", "level", "success %", "episodes", "failures", "refiner ms/call", "fine µs/tick",
             "jerk RMS m/s³", "min clearance mm", "penetrations > 1 mm"]]  # fmt: skip
    for r in bench["rows"]:
        fails = ", ".join(f"{k} {v}" for k, v in sorted(r["failures"].items())) or "–"
        rows.append([
            r["refiner"], r["level"], f"{100 * r['success_mean']:.1f} ± {100 * r['success_std']:.1f}",
            str(r["episodes"]), fails, f"{r['refiner_ms_per_call']:.2f}", f"{r['fine_us_per_tick']:.1f}",
            f"{r['jerk_rms']:.1f}", _num(r["min_clearance_mm"], ".1f"), str(r["penetrations_over_1mm"]),
        ])  # fmt: skip
    return rows


def rich_table(bench: dict[str, Any]) -> Table:
    """The rows of ``refiners.json`` as a rich table, for printing (short headers, explained in its caption)."""
    _, *body = refiner_table(bench)
    head = ("refiner", "level", "success %", "episodes", "failures", "ms/call", "µs/tick", "jerk", "clearance", "pen.")
    caption = ("ms/call: the refiner's time per call; µs/tick: the fine stage's (median per episode); jerk: RMS of the "
               "TCP's \\[m/s³]; clearance: the smallest seen \\[mm]; pen.: penetrations deeper than 1 mm")  # fmt: skip
    title = f"clapmpc bench refiners ({bench.get('planner', '?')} planner, same episodes)"
    table = Table(*head, title=title, caption=caption)
    for column in table.columns:
        column.no_wrap = True
    for row in body:
        table.add_row(*row)
    return table


def _refiners(bench: dict[str, Any]) -> list[str]:
    return list(dict.fromkeys(r["refiner"] for r in bench["rows"]))


def _plots(bench: dict[str, Any], overlay: dict[str, Any] | None, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = _refiners(bench)
    levels = list(dict.fromkeys(r["level"] for r in bench["rows"]))
    cell = {(r["refiner"], r["level"]): r for r in bench["rows"]}
    paths = []
    fig, ax = plt.subplots(figsize=(max(5, 1.3 * len(levels) + 2), 3.4))
    width = 0.8 / max(len(names), 1)
    for k, name in enumerate(names):
        xs = [i + k * width for i, lv in enumerate(levels) if (name, lv) in cell]
        rs = [cell[(name, lv)] for lv in levels if (name, lv) in cell]
        ax.bar(xs, [100 * r["success_mean"] for r in rs], width, yerr=[100 * r["success_std"] for r in rs],
               capsize=3, label=name, color=COLOURS.get(name))  # fmt: skip
    ax.set_xticks([i + 0.4 - width / 2 for i in range(len(levels))], levels)
    _success_axis(ax, "success per level and refiner")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    paths.append(_save(fig, out / "refiners_success.png"))

    overall = {r["refiner"]: r for r in bench.get("overall", [])}
    fig, axes = plt.subplots(1, 2, figsize=(8, 3))
    for ax, key, label in ((axes[0], "refiner_ms_per_call", "refiner [ms per call]"),
                           (axes[1], "fine_us_per_tick", "fine stage [µs per tick]")):  # fmt: skip
        values = [float(overall.get(n, {}).get(key, 0.0)) for n in names]
        ax.bar(names, values, color=[COLOURS.get(n, "#8172b2") for n in names])
        ax.set_ylabel(label)
        ax.tick_params(axis="x", rotation=30)
    fig.suptitle("latency per refiner (mean over episodes)")
    paths.append(_save(fig, out / "refiners_latency.png"))

    if overlay and overlay.get("refiners"):
        paths.append(_overlay_plot(overlay, out / "refiners_overlay.png"))
    return paths


def _overlay_plot(overlay: dict[str, Any], path: Path) -> Path:
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8))
    for name, entry in overlay["refiners"].items():
        p = np.asarray(entry["tcp_path"], dtype=float).reshape(-1, 3)
        label = f"{name} ({'success' if entry['success'] else entry['failure']})"
        for ax, (i, j) in zip(axes, ((0, 1), (0, 2)), strict=True):
            ax.plot(p[:, i], p[:, j], label=label, color=COLOURS.get(name), lw=1.4)
            if len(p):
                ax.plot(p[-1, i], p[-1, j], "o", color=COLOURS.get(name), ms=4)
    for ax, ylabel in zip(axes, ("y [m]", "z [m]"), strict=True):
        ax.set_xlabel("x [m]")
        ax.set_ylabel(ylabel)
        ax.set_aspect("equal", adjustable="datalim")
    axes[0].set_title("from above (x–y)")
    axes[1].set_title("from the side (x–z)")
    axes[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ep = overlay["episode"]
    fig.suptitle(f"TCP path: {ep['task']} {ep['level']}, variation {ep['variation']}, seed {ep['seed']}")
    return _save(fig, path)


def _overlay(out: Path) -> dict[str, Any] | None:
    path = out / OVERLAY_FILE
    if not path.is_file():
        return None
    try:
        data: dict[str, Any] = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return data


def _setup(bench: dict[str, Any]) -> str:
    per_level = ", ".join(f"{lv} {n}" for lv, n in bench.get("episodes_per_level", {}).items())
    world = bench.get("world", "?")
    return (
        f"planner {bench.get('planner', '?')}, robot {bench.get('robot', '?')}, world {world} "
        f"(the fine stage's collision rows from {WORLD_TEXT.get(world, 'an unknown source')}); episodes per level "
        f"and refiner: {per_level or '?'}; every refiner on the same episodes"
    )


def refiner_sections(out: Path) -> tuple[list[str], list[str]]:
    """The "Refiners" section (Markdown lines, HTML parts) for ``out``; empty when it has no bench.

    The plots it shows are those :func:`write_refiner_report` wrote.
    """
    if not has_bench(out):
        return [], []
    bench = load_bench(out)
    table = refiner_table(bench)
    figs = [p for p in ("refiners_success.png", "refiners_latency.png", "refiners_overlay.png") if (out / p).is_file()]
    md = ["## Refiners (same episodes)", "", _setup(bench), "", _md_table(table), ""]
    md += [f"![{Path(f).stem}]({f})" for f in figs] + [""]
    body = ["<h2>Refiners (same episodes)</h2>", f"<p>{html.escape(_setup(bench))}</p>", _html_table(table)]
    body += [f'<p><img src="{html.escape(f)}" alt="{html.escape(Path(f).stem)}"></p>' for f in figs]
    return md, body


def has_bench(out: Path) -> bool:
    """``out`` holds a refiner bench (``refiners.json``)."""
    return (out / REFINERS_FILE).is_file()


def write_refiner_section(run_dir: Path) -> tuple[list[str], list[str]]:
    """For an evaluation's report: write the refiner report when ``run_dir`` holds a bench, return its section.

    Returns ``([], [])`` when there is no bench.
    """
    if not has_bench(run_dir):
        return [], []
    write_refiner_report(run_dir)
    return refiner_sections(run_dir)


def write_refiner_report(out: Path) -> tuple[Path, Path]:
    """Write ``refiners.md``, ``refiners.html`` and their PNGs into ``out`` (which holds ``refiners.json``)."""
    bench = load_bench(out)
    _plots(bench, _overlay(out), out)
    md, body = refiner_sections(out)
    title = f"clapmpc refiners: {bench.get('planner', '?')} planner, {', '.join(_refiners(bench))}"
    command = str(bench.get("command", ""))
    md = [f"# {title}", "", f"`{command}`", "", *md[2:]]
    md_path = out / "refiners.md"
    md_path.write_text("\n".join(md))
    head = f"<h1>{html.escape(title)}</h1><p><code>{html.escape(command)}</code></p>"
    html_path = out / "refiners.html"
    html_path.write_text(
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{STYLE}</style></head><body>{head}{''.join(body[1:])}</body></html>"
    )
    return md_path, html_path
