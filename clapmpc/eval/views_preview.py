"""A picture of the canonical views of a real task scene, with the first step's target heatmap and mask.

Row 1: each view's colours with the heatmap of the oracle's first target overlaid, the referred
entity's outline and the target's pixel; row 2: each view's depth (near is bright), the same marks.
Each panel's axes name the world direction its columns and rows run along, so a mirrored view
would show at a glance.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from clapmpc.data.grasp_labels import entity_ids, view_masks
from clapmpc.data.keypoint_labels import target_heatmaps, target_pixels
from clapmpc.geometry.pointcloud import fuse_cameras
from clapmpc.geometry.projection import DEFAULT_SIZE, U_AXIS, U_REVERSED, V_AXIS, V_REVERSED, VIEWS
from clapmpc.geometry.views import render_views
from clapmpc.geometry.workspace import DEFAULT_WORKSPACE

_AXES = "xyz"


def _direction(axis: int, reversed_: bool) -> str:
    return f"{'−' if reversed_ else '+'}{_AXES[axis]}"


def write_views_png(task: str, robot: str, seed: int, out: Path, level: str = "L1") -> Path:
    """Render the first variation of ``task`` at ``level`` with ``seed`` and save the preview PNG.

    Args:
        task: a task family (``put_on``).
        robot: a robot name (``panda``).
        seed: the placement seed.
        out: the PNG path (parent folders are created).
        level: the task level whose first variation is shown.

    Returns:
        ``out``.

    Raises:
        ClapmpcError: an unknown task, robot or level; a plan with no first step.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from clapmpc.errors import ClapmpcError
    from clapmpc.robot.model import RobotModel
    from clapmpc.sim.env import TaskEnv
    from clapmpc.sim.oracle import OraclePlanner
    from clapmpc.sim.task_spec import find_family

    family = find_family(task)
    env = TaskEnv(family, RobotModel.from_name(robot), family.variations_at(level)[0], seed)
    planner = OraclePlanner(env)
    planner.reset(env.task.instruction)
    obs = env.observe(cameras=True)
    intent = planner.plan(obs)
    if intent is None:
        raise ClapmpcError(f"task {task!r}: the oracle planned no step")
    target = torch.as_tensor(np.asarray(intent.T_world_tcp)[:3, 3], dtype=torch.float32)
    ws, size = DEFAULT_WORKSPACE, DEFAULT_SIZE
    views = render_views(fuse_cameras(obs.cameras, ws), ws, size)
    heat = target_heatmaps(target, ws, size, sigma=2.0, normalize="peak")[0].numpy()
    mask = view_masks(views, entity_ids(env.segments(), str(intent.metadata.get("referred", ""))))[0].numpy()
    pixels = target_pixels(target, ws, size)[0].numpy()  # (3, 2) row, col

    fig, axes = plt.subplots(2, 3, figsize=(12, 8.6))
    for k, name in enumerate(VIEWS):
        rgb = views.rgb[0, k].permute(1, 2, 0).numpy()
        depth = np.where(views.valid[0, k].numpy(), 1.0 - views.depth[0, k].numpy(), np.nan)
        for row, image in enumerate((rgb, depth)):
            ax = axes[row, k]
            if row == 0:
                ax.imshow(rgb, interpolation="nearest")
                overlay = np.zeros((size, size, 4))
                overlay[..., 0], overlay[..., 1] = 1.0, 0.9
                overlay[..., 3] = 0.75 * heat[k]
                ax.imshow(overlay, interpolation="bilinear")
            else:
                ax.imshow(image, cmap="viridis", vmin=0.0, vmax=1.0, interpolation="nearest")
            if mask[k].any():
                ax.contour(mask[k].astype(float), levels=[0.5], colors="cyan", linewidths=1.0)
            r, c = pixels[k]
            ax.plot([c], [r], marker="+", color="magenta", markersize=12, markeredgewidth=1.5)
            ax.set_xlabel(f"columns → {_direction(U_AXIS[k], U_REVERSED[k])}")
            ax.set_ylabel(f"rows ↓ {_direction(V_AXIS[k], V_REVERSED[k])}")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{name} ({'rgb + target heatmap' if row == 0 else 'depth, near = bright'})")
    x, y, z = target.tolist()
    fig.suptitle(
        f"{task} ({robot}, {level}, seed {seed}): “{env.task.instruction}”\n"
        f"first step “{intent.step_text}”: target ({x:.3f}, {y:.3f}, {z:.3f}) m; "
        f"cyan: {intent.metadata.get('referred', '')}; box {ws}",
        fontsize=10,
    )
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
