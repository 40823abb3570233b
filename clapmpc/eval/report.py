"""``clapmpc report RUN_DIR``: Markdown and HTML from an evaluation, with plots and sample videos."""

from __future__ import annotations

import html
import json
import os
from pathlib import Path
from typing import Any

from clapmpc.errors import ClapmpcError
from clapmpc.eval.harness import LEVELS, SUMMARY_FILE, read_records

_CONTACTS_NOTE = (
    "Unintended contacts: contacts of the robot, or of what it holds, with anything but the target of its "
    "intent, judged from the simulator (clapmpc.eval.motion); depth and force: the worst episode's."
)


def load_run(run_dir: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The summary and the episode records of an evaluation folder."""
    path = run_dir / SUMMARY_FILE
    if not path.is_file():
        raise ClapmpcError(f"{run_dir}: no {SUMMARY_FILE} (run `clapmpc eval --out {run_dir}` first)")
    try:
        summary = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ClapmpcError(f"{path}: not valid JSON ({exc})") from None
    for key in ("levels", "tasks", "latency"):
        if key not in summary:
            raise ClapmpcError(f"{path}: missing the field {key!r}; is this an evaluation summary?")
    return summary, read_records(run_dir)


def _pct(cell: dict[str, Any] | None) -> str:
    if not cell:
        return "–"
    return f"{100 * cell['success_mean']:.1f} ± {100 * cell['success_std']:.1f}"


def _contact_cells(cell: dict[str, Any]) -> list[str]:
    """Unintended contacts per episode and in all, the deepest [mm], the largest force [N] ("–": not in the summary)."""
    if "unintended_contacts_total" not in cell:
        return ["–", "–", "–"]
    return [
        f"{cell['unintended_contacts_mean']:.2f} / {cell['unintended_contacts_total']}",
        f"{cell['deepest_penetration_mm_max']:.1f}",
        f"{cell['largest_contact_force_n_max']:.1f}",
    ]


def world_line(summary: dict[str, Any]) -> str:
    """``world: …`` (what the fine stage avoided) and ``phrasing: …`` (the instructions), where the summary says."""
    world = summary.get("world")
    line = f"world: {world}" if world else ""
    if summary.get("phrasing") and summary["phrasing"] != "train":
        line += f"{'; ' if line else ''}phrasing: {summary['phrasing']}"
    return line


def tables(summary: dict[str, Any]) -> dict[str, list[list[str]]]:
    """The report's tables as rows of strings (the first row is the header)."""
    levels = [lv for lv in LEVELS if lv in summary["levels"]]
    level_rows = [["level", "success %", "episodes", "failures", "unintended contacts (mean / total)",
                   "deepest penetration mm", "largest contact force N"]]  # fmt: skip
    for lv in levels:
        c = summary["levels"][lv]
        fails = ", ".join(f"{k} {v}" for k, v in sorted(c["failures"].items())) or "–"
        level_rows.append([lv, _pct(c), str(c["episodes"]), fails, *_contact_cells(c)])
    task_rows = [["task", *levels]]
    for task, cells in sorted(summary["tasks"].items()):
        task_rows.append([task, *(_pct(cells.get(lv)) for lv in levels)])
    lat = summary["latency"]
    latency_rows = [
        ["measure", "value"],
        ["coarse planner [ms per call]", f"{lat['coarse_ms_per_call']:.2f}"],
        ["fine stage [µs per tick, median]", f"{lat['fine_us_per_tick']:.1f}"],
        ["real-time factor (sim s / wall s, per worker)", f"{summary.get('realtime_factor', 0.0):.2f}"],
    ]
    return {"levels": level_rows, "tasks": task_rows, "latency": latency_rows}


def _plots(summary: dict[str, Any], records: list[dict[str, Any]], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    levels = [lv for lv in LEVELS if lv in summary["levels"]]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    means = [100 * summary["levels"][lv]["success_mean"] for lv in levels]
    stds = [100 * summary["levels"][lv]["success_std"] for lv in levels]
    ax.bar(levels, means, yerr=stds, color="#4c72b0", capsize=4)
    _success_axis(ax, "success per level")
    paths.append(_save(fig, out / "success_levels.png"))

    tasks = sorted(summary["tasks"])
    fig, ax = plt.subplots(figsize=(max(5, 0.8 * len(tasks) + 2), 3.6))
    width = 0.8 / max(len(levels), 1)
    for k, lv in enumerate(levels):
        xs = [i + k * width for i, t in enumerate(tasks) if lv in summary["tasks"][t]]
        ys = [100 * summary["tasks"][t][lv]["success_mean"] for t in tasks if lv in summary["tasks"][t]]
        ax.bar(xs, ys, width, label=lv)
    ax.set_xticks([i + 0.4 - width / 2 for i in range(len(tasks))], tasks, rotation=30, ha="right")
    _success_axis(ax, "success per task and level")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    paths.append(_save(fig, out / "success_tasks.png"))

    fig, axes = plt.subplots(1, 2, figsize=(8, 3))
    coarse = [float(r["coarse_ms_per_call"]) for r in records if r["coarse_calls"]]
    fine = [float(r["fine_us_per_tick"]) for r in records if r["ticks"]]
    for ax, values, label in ((axes[0], coarse, "coarse [ms per call]"), (axes[1], fine, "fine [µs per tick]")):
        ax.hist(values or [0.0], bins=20, color="#55a868")
        ax.set_xlabel(label)
        ax.set_ylabel("episodes")
    fig.suptitle("latency per episode")
    paths.append(_save(fig, out / "latency.png"))
    return paths


def _success_axis(ax: Any, title: str) -> None:
    ax.set_ylim(0, 105)
    ax.set_ylabel("success [%]")
    ax.set_title(title)


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _md_table(rows: list[list[str]]) -> str:
    head, *body = rows
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines)


def _html_table(rows: list[list[str]]) -> str:
    head, *body = rows
    out = ["<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>"]
    out += ["<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in body]
    return "\n".join(out) + "</table>"


def write_report(run_dir: Path) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.html`` (and the plots they show) into ``run_dir``.

    With a refiner bench there (``refiners.json``), its report too, and its table in this one.
    """
    from clapmpc.eval.report_refiners import has_bench, write_refiner_report, write_refiner_section

    if has_bench(run_dir) and not (run_dir / SUMMARY_FILE).is_file():
        return write_refiner_report(run_dir)  # a refiner bench's folder alone
    summary, records = load_run(run_dir)
    figs = _plots(summary, records, run_dir)
    t = tables(summary)
    cfg = summary.get("config", {})
    title = f"clapmpc evaluation: {cfg.get('planner', '?')} planner + {cfg.get('refiner', '?')} fine stage"
    setup = (
        f"robot {cfg.get('robot', '?')}, {summary.get('episodes', len(records))} episodes "
        f"({cfg.get('episodes', '?')} per task, level and seed; {cfg.get('seeds', '?')} seeds)"
    )
    videos = [Path(v) for v in summary.get("videos", []) if Path(v).is_file()]
    rel = [os.path.relpath(v, run_dir) for v in videos]
    world = world_line(summary)
    md = [f"# {title}", "", setup, "", *([world, ""] if world else [])]
    md += ["## Success per level", "", _md_table(t["levels"]), "", _CONTACTS_NOTE, ""]
    reference = _reference_rows(run_dir, summary)
    if reference:
        md += ["## Against the oracle planner (same episodes)", "", _md_table(reference), ""]
    md += ["## Success per task (%, mean ± std over seeds)", "", _md_table(t["tasks"]), ""]
    md += ["## Latency", "", _md_table(t["latency"]), ""]
    md += [f"![{f.stem}]({f.name})" for f in figs] + [""]
    refiner_md, refiner_html = write_refiner_section(run_dir)  # nothing without a refiner bench
    md += refiner_md
    if rel:
        md += ["## Sample videos", ""] + [f"- [{r}]({r})" for r in rel] + [""]
    md_path = run_dir / "report.md"
    md_path.write_text("\n".join(md))
    body = [f"<h1>{html.escape(title)}</h1>", f"<p>{html.escape(setup)}</p>"]
    body += [f"<p>{html.escape(world)}</p>"] if world else []
    body += ["<h2>Success per level</h2>", _html_table(t["levels"]), f"<p>{html.escape(_CONTACTS_NOTE)}</p>"]
    if reference:
        body += ["<h2>Against the oracle planner (same episodes)</h2>", _html_table(reference)]
    body += ["<h2>Success per task (%, mean ± std over seeds)</h2>", _html_table(t["tasks"])]
    body += ["<h2>Latency</h2>", _html_table(t["latency"])]
    body += [f'<p><img src="{html.escape(f.name)}" alt="{html.escape(f.stem)}"></p>' for f in figs]
    body += refiner_html
    if rel:
        body += ["<h2>Sample videos</h2>"]
        body += [f'<p>{html.escape(r)}<br><video src="{html.escape(r)}" controls width="480"></video></p>' for r in rel]
    style = "body{font-family:sans-serif;max-width:60em;margin:2em auto}td,th{border:1px solid #ccc;padding:.2em .6em}"
    html_path = run_dir / "report.html"
    html_path.write_text(
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{style}</style></head><body>{''.join(body)}</body></html>"
    )
    return md_path, html_path


def _reference_rows(run_dir: Path, summary: dict[str, Any]) -> list[list[str]]:
    """Level rows of this run beside the oracle's run in ``run_dir/oracle`` (the main job writes both)."""
    path = run_dir / "oracle" / SUMMARY_FILE
    if not path.is_file() or summary.get("config", {}).get("planner") == "oracle":
        return []
    try:
        oracle = json.loads(path.read_text())["levels"]
    except (json.JSONDecodeError, KeyError):
        return []
    planner = summary.get("config", {}).get("planner", "this run")
    rows = [["level", f"{planner} success %", "oracle success %"]]
    for lv in LEVELS:
        if lv in summary["levels"]:
            rows.append([lv, _pct(summary["levels"][lv]), _pct(oracle.get(lv))])
    return rows


def success_table_markdown(summary: dict[str, Any]) -> str:
    """The level table, for printing (after the world line, if the summary names the world)."""
    world = world_line(summary)
    return (f"{world}\n\n" if world else "") + _md_table(tables(summary)["levels"])
