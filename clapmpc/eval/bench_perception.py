"""``clapmpc bench perception``: RGB-D fusion, canonical views and lifting on a real task scene.

Three 128×128 RGB-D cameras of a ``put_on`` scene are fused into one cloud (from the camera
records to a cropped, segmented cloud), rendered into three 96×96 canonical views, and a
heatmap per view is lifted back to 3D. Each stage is timed ``repeats`` times after a warm-up; the
medians (wall clock, and the process's CPU time, which other load on the machine inflates less)
are printed and written as JSON. PyTorch runs on one intra-op thread: on a shared 2-core
machine, a second thread mostly waits for a busy core (small ops become tens of times slower).
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from clapmpc.data.keypoint_labels import target_heatmaps
from clapmpc.errors import ConfigError
from clapmpc.geometry.lifting import lift_heatmaps
from clapmpc.geometry.pointcloud import fuse_cameras
from clapmpc.geometry.views import render_views
from clapmpc.geometry.workspace import DEFAULT_WORKSPACE

TARGET_MS = 15.0  # fuse + views, median [ms]
SIZE = 96
THREADS = 1
WARMUP = 5


def _time(fn: Callable[[], Any], repeats: int) -> tuple[list[float], list[float]]:
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    return wall, cpu


def run_bench(json_path: Path | None = None, repeats: int = 50) -> dict[str, Any]:
    """Time fusion, views and lifting; print a table; write JSON to ``json_path`` if given.

    Returns:
        ``fuse_ms_median``, ``views_ms_median``, ``lift_ms_median``, ``fuse_views_ms_median`` (the
        two timed together), ``total_ms_median`` (all three together), the CPU-time medians
        (``*_cpu_ms_median``), the 90th percentiles, ``target_ms``, ``meets_target``, and the setting
        (points, views, threads, machine, load average).
    """
    from clapmpc.robot.model import RobotModel
    from clapmpc.sim.env import TaskEnv
    from clapmpc.sim.task_spec import find_family

    if repeats < 1:
        raise ConfigError(f"repeats: expected ≥ 1, got {repeats}")
    env = TaskEnv(find_family("put_on"), RobotModel.from_name("panda"), 0, 0)
    cameras = env.observe(cameras=True).cameras
    target = torch.as_tensor(env.object_pose("item")[:3, 3], dtype=torch.float32)
    heat = target_heatmaps(target, DEFAULT_WORKSPACE, SIZE)
    threads = torch.get_num_threads()
    torch.set_num_threads(THREADS)
    try:
        timings, setting = _time_stages(cameras, target, heat, repeats)
    finally:
        torch.set_num_threads(threads)
    result: dict[str, Any] = {}
    for name, (wall, cpu) in timings.items():
        result[f"{name}_ms_median"] = round(float(np.median(wall)), 3)
        result[f"{name}_ms_p90"] = round(float(np.percentile(wall, 90)), 3)
        result[f"{name}_cpu_ms_median"] = round(float(np.median(cpu)), 3)
    result.update(
        {
            "target_ms": TARGET_MS,
            "meets_target": result["fuse_views_ms_median"] <= TARGET_MS,
            "repeats": repeats,
            "cameras": {n: list(c.depth.shape) for n, c in sorted(cameras.items())},
            **setting,
            "torch_threads": THREADS,
            "torch": torch.__version__,
            "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
            "load_average": [round(x, 2) for x in os.getloadavg()],
        }
    )
    _print_report(result, list(timings), repeats)
    if json_path is not None:
        path = Path(json_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=2) + "\n")
    return result


def _time_stages(
    cameras: dict[str, Any], target: torch.Tensor, heat: torch.Tensor, repeats: int
) -> tuple[dict[str, tuple[list[float], list[float]]], dict[str, Any]]:
    """Wall and CPU times [ms] of each stage (after a warm-up), and what the stages produced.

    Returns:
        ``stage → (wall, cpu)`` in the order the table lists them, and ``points``,
        ``points_in_workspace``, ``view_size``, ``views_valid_fraction`` and ``lift_error_m``.
    """
    ws = DEFAULT_WORKSPACE
    cloud = fuse_cameras(cameras, ws)
    views = render_views(cloud, ws, SIZE)

    def pipeline() -> None:
        render_views(fuse_cameras(cameras, ws), ws, SIZE)

    def everything() -> None:
        render_views(fuse_cameras(cameras, ws), ws, SIZE)
        lift_heatmaps(heat, ws)

    stages: dict[str, Callable[[], Any]] = {
        "fuse": lambda: fuse_cameras(cameras, ws),
        "views": lambda: render_views(cloud, ws, SIZE),
        "lift": lambda: lift_heatmaps(heat, ws),
        "fuse_views": pipeline,
        "total": everything,
    }
    for fn in stages.values():
        _time(fn, WARMUP)
    timings = {name: _time(fn, repeats) for name, fn in stages.items()}
    lifted = lift_heatmaps(heat, ws)
    setting = {
        "points": cloud.num_points,
        "points_in_workspace": int(cloud.counts().item()),
        "view_size": SIZE,
        "views_valid_fraction": [round(float(v), 4) for v in views.valid[0].float().mean(dim=(1, 2))],
        "lift_error_m": round(float((lifted.point[0] - target).norm()), 5),
    }
    return timings, setting


def _print_report(result: dict[str, Any], stages: list[str], repeats: int) -> None:
    """The table of medians, 90th percentiles and CPU medians, and the verdict on the target."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"bench perception [ms]: 3 cameras 128² → 3 views {SIZE}², {repeats} runs")
    for col in ("stage", "median", "p90", "CPU median"):
        table.add_column(col, justify="left" if col == "stage" else "right")
    for name in stages:
        table.add_row(
            name.replace("_", " + "),
            f"{result[f'{name}_ms_median']:.2f}",
            f"{result[f'{name}_ms_p90']:.2f}",
            f"{result[f'{name}_cpu_ms_median']:.2f}",
        )
    console = Console()
    console.print(table)
    verdict = "meets" if result["meets_target"] else "MISSES"
    console.print(
        f"fuse + views {result['fuse_views_ms_median']:.2f} ms median: {verdict} the {TARGET_MS:.0f} ms target "
        f"(load average {result['load_average'][0]:.2f}, {THREADS} torch thread)"
    )
