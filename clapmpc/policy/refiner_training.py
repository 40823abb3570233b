"""Training the learned refiners: the coarse stage's targets on the demonstrations, then the one training loop.

:func:`predict_coarse_targets` runs a trained learned planner on each refined key frame of the
demonstrations (on the observation of the key frame that decided its step, with its step text:
the keypoint, the cavity of a place "in" something, and the yaw where the step's template takes
the predicted one) and expands the predicted intent as the fine stage would
(:func:`clapmpc.fine.alignment.expand`) into the key pose a refiner is handed. :func:`train_refiner`
writes them to ``<out>/coarse_targets.json`` (with the checkpoint's and files' identity, so a
stale file is recomputed, sealed with its digest, so a damaged one is recomputed with a
:class:`~clapmpc.coarse.integrity.CacheWarning`), the refiner's options beside it, and trains through
:func:`clapmpc.coarse.train.train_coarse`, which reads both from ``out``.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch

from clapmpc.coarse.integrity import DamagedFileError, read_sealed, warn_rebuilt, write_sealed
from clapmpc.coarse.refiner_data import COARSE_TARGETS, OPTIONS, RefinerOptions
from clapmpc.coarse.templates import template_row
from clapmpc.coarse.train import ProgressFn, TrainSettings, demo_files, train_coarse
from clapmpc.coarse.train_state import state_path
from clapmpc.data.reader import KeyframeDataset, open_demos
from clapmpc.errors import CheckpointError, DatasetError, UnknownNameError
from clapmpc.fine.alignment import expand
from clapmpc.fine.refiner import APPROACH_LABELS
from clapmpc.geometry.se3 import TCP_DOWN, rz
from clapmpc.intent import Intent, Primitive
from clapmpc.observation import Camera, Observation
from clapmpc.policy.learned import INSIDE_WORDS, LearnedPlanner
from clapmpc.robot.model import RobotModel
from clapmpc.schema import demo as S

REFINERS = ("residual", "diffusion")
TARGETS_VERSION = 1
COARSE_MODELS = ("planner", "keypoint", "keypoint_zoom", "mask")  # what the keypoint prediction reads


def _observation(f: h5py.File, demo: str, keyframe: str) -> Observation:
    try:
        obs = f[S.DATA][demo][S.KEYFRAMES][keyframe][S.OBS]
        cams = {n: Camera(*(obs[S.CAMERAS][n][k][()] for k in S.CAMERA_KEYS)) for n in obs[S.CAMERAS]}
        return Observation(obs["q"][()], obs["dq"][()], float(obs["gripper"][()]), "", cams)
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise DatasetError(f"{f.filename}: {demo}/keyframes/{keyframe} has no readable observation ({exc})") from None


def _primitive(f: h5py.File, demo: str, keyframe: str) -> str:
    try:
        return str(f[S.DATA][demo][S.KEYFRAMES][keyframe][S.INTENT].attrs["primitive"])
    except (OSError, KeyError):
        raise DatasetError(f"{f.filename}: {demo}/keyframes/{keyframe} has no intent primitive") from None


def _intent(item: dict[str, Any], T: np.ndarray) -> Intent:
    width = float(item["gripper_width"])
    return Intent(Primitive(item["primitive"]), T, gripper_width=width if np.isfinite(width) else None,
                  approach=tuple(item["approach"].tolist()), direction=tuple(item["direction"].tolist()),
                  distance=float(item["distance"]), step_text=item["step_text"])  # fmt: skip


def _predict(planner: LearnedPlanner, obs: Observation, item: dict[str, Any]) -> dict[str, Any]:
    """The coarse stage's target for one key frame (``obs``: of the key frame that decided its step)."""
    step, primitive = str(item["step_text"]), Primitive(item["primitive"])
    table = template_row(planner.templates, step)
    point, yaw, _ = planner._keypoint(obs, step)
    if primitive is Primitive.PLACE and INSIDE_WORDS & set(step.split()):
        point = planner._inside(point, table.get("above_floor") if table else None)
    yaw_used = table is not None and table.get("rotation") is None and not table.get("keep_rotation")
    T = np.asarray(item["T_world_tcp"].numpy(), dtype=float).copy()
    if yaw_used:
        T[:3, :3] = rz(yaw) @ TCP_DOWN
    T[:3, 3] = point
    robot = planner.robot
    T_now = robot.tcp_pose(item["q"].numpy(), float(item["gripper"]))
    open_width = robot.spec.gripper.open_width if robot.spec.gripper is not None else 0.08
    key_label = APPROACH_LABELS[primitive][-1]
    key = next(w for w in expand(_intent(item, T), T_now, open_width) if w.label == key_label)
    return {"point": [float(v) for v in point], "yaw": float(yaw), "yaw_used": bool(yaw_used),
            "key_pose": np.asarray(key.T_world_tcp, dtype=float).tolist()}  # fmt: skip


def predict_coarse_targets(
    demo_files: Sequence[str | Path],
    coarse_checkpoint: str | Path,
    robot: RobotModel,
    progress: ProgressFn | None = None,
) -> dict[str, Any]:
    """The coarse stage's target of every refined key frame of the successful demonstrations.

    Returns:
        ``{resolved file: {demo: {key frame: {"point", "yaw", "yaw_used", "key_pose"}}}}``: the
        predicted keypoint [m] and yaw [rad], whether the step's template takes that yaw, and the
        (4, 4) key pose the fine stage expands the predicted intent into.

    Raises:
        CheckpointError: the coarse checkpoint cannot be loaded.
        DatasetError: unreadable demonstrations.
    """
    planner = LearnedPlanner.load(coarse_checkpoint, robot)
    out: dict[str, Any] = {}
    for path in map(Path, demo_files):
        ds = KeyframeDataset(path)
        mine: dict[str, Any] = out.setdefault(str(path.resolve()), {})
        with open_demos(path) as f:
            refined = {p.value for p in APPROACH_LABELS}
            wanted = [j for j, (demo, k) in enumerate(ds.index) if _primitive(f, demo, k) in refined]
            for n, j in enumerate(wanted):
                item = ds[j]
                demo, k = ds.index[j]
                decided = min(i for i in range(len(ds)) if ds.action_of[i] == j)  # the step's first key frame
                obs = _observation(f, demo, ds.index[decided][1])
                mine.setdefault(demo, {})[k] = _predict(planner, obs, item)
                if progress:
                    progress("coarse", n + 1, len(wanted), {})
    return out


def _identity(files: list[Path], coarse: Path) -> dict[str, Any]:
    models = {}
    for name in COARSE_MODELS:
        manifest = coarse / f"{name}.json"
        if manifest.is_file():
            models[name] = hashlib.sha256(manifest.read_bytes()).hexdigest()
    stats = {str(f.resolve()): [f.stat().st_size, f.stat().st_mtime_ns] for f in files}
    return {"version": TARGETS_VERSION, "checkpoint": str(coarse.resolve()), "models": models, "files": stats}


def coarse_targets(
    files: Sequence[Path], coarse: str | Path, out: Path, progress: ProgressFn | None = None
) -> dict[str, Any]:
    """``<out>/coarse_targets.json``'s targets, predicted again unless the file is of this checkpoint and these files.

    Raises:
        CheckpointError: no such coarse checkpoint folder, or it cannot be loaded.
        DatasetError: unreadable demonstrations.
    """
    coarse, files = Path(coarse), [Path(f) for f in files]
    if not coarse.is_dir():
        raise CheckpointError(f"{coarse}: no such coarse checkpoint folder (train it with `clapmpc train coarse`)")
    identity = _identity(files, coarse)
    path = out / COARSE_TARGETS
    if path.is_file():
        try:
            doc = read_sealed(path)
            if doc.get("identity") == identity and isinstance(doc.get("targets"), dict):
                return dict(doc["targets"])
        except DamagedFileError as exc:
            warn_rebuilt(path, str(exc))
    targets: dict[str, Any] = {}
    for robot_name, group in _by_robot(files).items():
        targets |= predict_coarse_targets(group, coarse, RobotModel.from_name(robot_name), progress)
    write_sealed(path, {"identity": identity, "targets": targets})
    return targets


def _by_robot(files: list[Path]) -> dict[str, list[Path]]:
    groups: dict[str, list[Path]] = {}
    for path in files:
        with open_demos(path) as f:
            groups.setdefault(str(f[S.DATA].attrs["robot"]), []).append(path)
    return groups


def train_refiner(
    data: str | Path | Sequence[str | Path],
    kind: str,
    coarse: str | Path | None,
    out: Path,
    settings: TrainSettings | None = None,
    progress: ProgressFn | None = None,
    options: RefinerOptions | None = None,
) -> dict[str, Any]:
    """Train (or resume training) refiner ``kind`` on the demonstrations into ``out``.

    Args:
        data: demonstration files or folders (see :func:`~clapmpc.coarse.train.demo_files`).
        kind: ``residual`` or ``diffusion``.
        coarse: a learned planner's checkpoint folder, whose targets the refiner learns to
            correct; None: bootstrapped errors only (Gaussian, as none are measured).
        out: the refiner's checkpoint folder (resumed when it holds a training state).
        settings: the training settings (unset ones: the model's defaults).
        progress: ``progress(phase, done, total, metrics)``: ``"coarse"`` while the coarse targets
            are predicted, then the training loop's phases.
        options: how samples are made (:class:`~clapmpc.coarse.refiner_data.RefinerOptions`).

    Returns:
        What :func:`~clapmpc.coarse.train.train_coarse` returns (with the validation metrics).

    Raises:
        UnknownNameError: ``kind`` is not a refiner.
        CheckpointError: ``out`` holds a state of this refiner trained with other options, or
            the coarse checkpoint cannot be loaded.
        DatasetError: unreadable demonstrations, or nothing to train on.
    """
    if kind not in REFINERS:
        raise UnknownNameError("refiner", kind, REFINERS)
    files = demo_files(data)
    options = options or RefinerOptions()
    if coarse is None and options.use_coarse:
        options = RefinerOptions(**(options.to_dict() | {"use_coarse": False}))
    out = Path(out)
    saved = out / OPTIONS.format(name=kind)
    resumed = state_path(out / "train" / kind).is_file() and saved.is_file()
    if resumed and RefinerOptions.load(out, kind) != options:
        raise CheckpointError(f"{out}: {kind} was trained with other options ({saved.name}); use another --out")
    options.save(out, kind)
    if coarse is not None:
        torch.set_num_threads((settings or TrainSettings()).threads)  # as the training loop does
        coarse_targets(files, coarse, out, progress)
    return train_coarse(files, kind, out, settings, progress)
