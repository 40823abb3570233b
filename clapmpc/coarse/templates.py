"""The step-template table: what every step template does, from the training labels.

The keypoint model's checkpoint keeps the table (``extra["templates"]``, made by
:func:`template_table` at training time); the learned planner decodes a step with its row
(:func:`template_row`). A step text's template is its verb phrase (:func:`template_key`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from clapmpc.coarse.text import normalize
from clapmpc.geometry.workspace import DEFAULT_WORKSPACE
from clapmpc.schema import batch as K


def template_table(data: Any) -> dict[str, dict[str, Any]]:
    """What every step template does, from the training labels (the learned planner's decoder).

    For each primitive seen after a step-text prefix, the mean label pose relative to the TCP at
    the key frame (``offset``, [m]) and its spread, the rotation (``rotation``: the label's when it
    never varies; when it varies and is not top-down, ``rotations`` holds the distinct ones the
    demonstrations used, most frequent first, and ``rotation`` the first of them; top-down ones
    take the predicted yaw), whether the rotation keeps the TCP's, the gripper command, the
    approach, the push/pull direction and travel, and, for places, how high above a cavity's
    floor they let go where the label lies in one (``above_floor`` [m], None where no label
    does; see :mod:`clapmpc.geometry.cavity`).
    """
    out: dict[str, dict[str, Any]] = {}
    T = data.tensors["T_world_tcp"].double().numpy()
    T_now = data.tensors["T_now"].double().numpy()
    widths = data.tensors["gripper_width"].double().numpy()
    approach = data.tensors["approach"].double().numpy()
    direction = data.tensors["direction"].double().numpy()
    distance = data.tensors["distance"].double().numpy()
    groups: dict[str, list[int]] = {}
    for i, text in enumerate(data.texts["step_text"]):
        groups.setdefault(template_key(normalize(text)), []).append(i)
    for key, idx in groups.items():
        offsets = T[idx, :3, 3] - T_now[idx, :3, 3]
        R = T[idx, :3, :3]
        same_as_now = float(np.mean([np.allclose(R[k], T_now[i, :3, :3], atol=0.02) for k, i in enumerate(idx)]))
        spread = float(np.linalg.norm(offsets.std(0)))
        rot_spread = float(np.abs(R - R.mean(0)).max())
        w = widths[idx]
        top_down = bool(np.all(R[:, 2, 2] < -0.95))
        rotations = [R[0].tolist()] if rot_spread < 0.02 else [] if top_down else _turn_modes(R)
        out[key] = {
            "primitive": max(set(data.texts["primitive"][i] for i in idx), key=[data.texts["primitive"][i]
                                                                             for i in idx].count),
            "offset": offsets.mean(0).tolist(),
            "offset_spread": spread,
            "rotation": rotations[0] if rotations else None,
            "rotations": rotations,
            "keep_rotation": same_as_now > 0.9,
            "top_down": top_down,
            "gripper_width": None if np.all(np.isnan(w)) else float(np.nanmedian(w)),
            "approach": _unit(approach[idx].mean(0)),
            "direction": _unit(direction[idx].mean(0)),
            "distance": float(np.median(distance[idx])),
            "above_floor": _above_floor(data, idx, T[idx, :3, 3]),
            "samples": len(idx),
        }  # fmt: skip
    return out


def _above_floor(data: Any, idx: list[int], targets: Any) -> float | None:
    """Median height [m] of the label points above the floor of the cavity each lies in (None: none does)."""
    from clapmpc.geometry.cavity import find_cavity, top_height_map

    if K.VIEWS not in data.tensors or any(data.texts["primitive"][i] != "place" for i in idx):
        return None
    above = []
    for i, target in zip(idx, targets, strict=True):
        views, valid = data.tensors[K.VIEWS][i].float(), data.tensors[K.VALID][i]
        height, xs, ys = top_height_map(views, valid, DEFAULT_WORKSPACE, normalized=True)
        cavity = find_cavity(height, xs, ys, target, reach=0.01)  # the cell under the label
        if cavity is not None:
            above.append(float(target[2] - cavity.center[2]))
    return float(np.median(above)) if above else None


def _mean_rotation(R: Any) -> Any:
    """The chordal mean of rotations (N, 3, 3): their sum projected onto SO(3)."""
    U, _, Vt = np.linalg.svd(np.asarray(R).sum(0))
    return U @ np.diag([1.0, 1.0, float(np.linalg.det(U @ Vt))]) @ Vt


def _turn_modes(R: Any, resolution: float = 0.05) -> list[list[list[float]]]:
    """Distinct rotations among (N, 3, 3) that differ by turns about the vertical, most frequent first.

    Turns from their chordal mean are binned at ``resolution`` [rad]; each bin's chordal mean
    stands for it.
    """
    R = np.asarray(R)
    rel = R @ _mean_rotation(R).T  # world-frame turn from the mean
    bins = np.round(np.arctan2(rel[:, 1, 0], rel[:, 0, 0]) / resolution).astype(int)
    labels, counts = np.unique(bins, return_counts=True)
    order = sorted(range(len(labels)), key=lambda k: (-counts[k], abs(int(labels[k]))))
    return [_mean_rotation(R[bins == labels[k]]).tolist() for k in order]


def _unit(v: Any) -> list[float]:
    n = float(np.linalg.norm(v))
    return (np.asarray(v) / n).tolist() if n > 1e-6 else [0.0, 0.0, 0.0]


def template_row(templates: dict[str, dict[str, Any]], step: str) -> dict[str, Any] | None:
    """A step's row of the step-template table, or None (a verb never seen in training takes a known one's)."""
    row = templates.get(template_key(step))
    if row is None and step.split():
        first = step.split()[0]
        row = next((t for k, t in templates.items() if k.split()[0] == first), None)
    return row


def template_key(step_text: str) -> str:
    """A step text's verb phrase: its words up to the first article (``grasp the red block`` → ``grasp``)."""
    words = step_text.split()
    for k, w in enumerate(words):
        if w in ("the", "a", "an", "it"):
            return " ".join(words[: k + (1 if w == "it" else 0)]) or step_text
    return step_text
