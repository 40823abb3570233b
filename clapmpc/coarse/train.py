"""``clapmpc train coarse``: train one coarse model on demonstration files, resumably.

Each model trains into the same ``--out`` folder; together they form the learned planner's
checkpoint (``planner``, ``keypoint``, ``mask``, ``tokens``: ``<name>.json`` + ``<name>.safetensors``).
While training, ``<out>/train/<name>/`` holds the resumable state (weights, the optimizer's
moments and the step, as safetensors + JSON: no pickle), ``metrics.jsonl`` and TensorBoard
scalars. Batches are drawn from a generator seeded by (seed, step), so a resumed run takes the
very batches the uninterrupted one would have.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from clapmpc.coarse.checkpoint import save_model
from clapmpc.errors import CheckpointError, ClapmpcError, UnknownNameError

TRAINABLE = ("planner", "keypoint", "keypoint_zoom", "mask", "tokens")
DEFAULT_STEPS = {"planner": 1500, "keypoint": 1500, "keypoint_zoom": 1500, "mask": 800, "tokens": 600}
DEFAULT_LR = {"planner": 2e-3, "keypoint": 1e-3, "keypoint_zoom": 1e-3, "mask": 1e-3, "tokens": 1e-3}
DEFAULT_BATCH = {"planner": 64, "keypoint": 16, "keypoint_zoom": 16, "mask": 16, "tokens": 16}


@dataclass(frozen=True)
class TrainSettings:
    """Optimization settings; ``None`` picks the model's default (see ``DEFAULT_*``)."""

    steps: int | None = None
    batch_size: int | None = None
    lr: float | None = None
    weight_decay: float = 1e-4
    warmup: int = 50
    seed: int = 0
    val_fraction: float = 0.1
    eval_every: int = 250
    save_every: int = 250
    image_size: int = 96
    threads: int = 1  # two threads are many times slower than one on this 2-core machine when it is busy

    def resolved(self, model: str) -> TrainSettings:
        return TrainSettings(
            self.steps if self.steps is not None else DEFAULT_STEPS[model],
            self.batch_size or DEFAULT_BATCH[model],
            self.lr or DEFAULT_LR[model],
            self.weight_decay,
            self.warmup,
            self.seed,
            self.val_fraction,
            self.eval_every,
            self.save_every,
            self.image_size,
            self.threads,
        )


def demo_files(data: str | Path | Sequence[str | Path]) -> list[Path]:
    """Demonstration files: one file, a folder of ``*.h5``, or a comma-separated list of either."""
    items = data.split(",") if isinstance(data, str) else [data] if isinstance(data, Path) else list(data)
    files: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            files += sorted(p.glob("*.h5"))
        elif p.is_file():
            files.append(p)
        else:
            raise ClapmpcError(f"{p}: no such demonstration file or folder")
    if not files:
        raise ClapmpcError(f"{data}: no demonstration files (*.h5) found")
    return files


class _Task:
    """One model's data and batches (the step planner reads texts; the others prepared key frames)."""

    def __init__(self, name: str, files: list[Path], out: Path, s: TrainSettings, progress: Callable[..., None] | None):
        self.name = name
        if name == "planner":
            from clapmpc.coarse.step_planner import StepPlanner, StepPlannerConfig, step_examples

            examples = step_examples(files)
            demos = sorted({e.demo for e in examples})
            gen = torch.Generator().manual_seed(s.seed)
            held = {demos[i] for i in torch.randperm(len(demos), generator=gen)[: int(s.val_fraction * len(demos))]}
            self.examples = examples
            self.train = [i for i, e in enumerate(examples) if e.demo not in held]
            self.val = [i for i, e in enumerate(examples) if e.demo in held]
            if not self.train:
                raise ClapmpcError(f"{files}: no planner examples to train on")
            self.model: nn.Module = StepPlanner(StepPlannerConfig.from_examples([examples[i] for i in self.train]))
            self.extra: dict[str, Any] = {}
            return
        from clapmpc.coarse.dataset import PROPRIO_DIM, PreparedKeyframes, TokenSettings

        tokens = TokenSettings()
        self.data = PreparedKeyframes.build(files, out / "cache", s.image_size, tokens, progress)
        self.train, self.val = self.data.split(s.val_fraction, s.seed)
        self.text = "instruction" if name == "tokens" else "step_text"
        self.zoom = name == "keypoint_zoom"
        if name == "mask":  # only key frames whose referred entity is seen from the top
            seen = self.data.tensors["mask"].flatten(1).amax(1) > 0
            self.train = [i for i in self.train if seen[i]]
            self.val = [i for i in self.val if seen[i]]
        if not self.train:
            raise ClapmpcError(f"{files}: no key frames to train the {name} model on")
        self.extra = {"templates": template_table(self.data)}
        if name in ("keypoint", "keypoint_zoom"):
            from clapmpc.coarse.dataset import ZOOM_SCALE, ZOOM_SPLAT
            from clapmpc.coarse.keypoint import KeypointConfig, KeypointModel, ZoomKeypointModel

            cls = ZoomKeypointModel if self.zoom else KeypointModel
            self.model = cls(KeypointConfig(image_size=s.image_size))
            if self.zoom:
                self.extra["zoom"] = {"scale": ZOOM_SCALE, "splat": ZOOM_SPLAT}
        elif name == "mask":
            from clapmpc.coarse.mask_grasp import MaskGraspConfig, MaskGraspModel

            self.model = MaskGraspModel(MaskGraspConfig(image_size=s.image_size))
        else:
            from clapmpc.coarse.macro_tokens import MacroTokenConfig, MacroTokenModel

            assert self.data.codec is not None
            cfg = MacroTokenConfig(
                image_size=s.image_size,
                horizon=tokens.horizon,
                action_dims=self.data.codec.dims,
                bins=tokens.bins,
                proprio_dim=PROPRIO_DIM,
            )
            self.model = MacroTokenModel(cfg)
            self.extra["codec"] = self.data.codec.to_dict()
            self.extra["chunk"] = tokens.chunk

    def batch(self, indices: Sequence[int]) -> dict[str, Any]:
        if self.name == "planner":
            return self.model.make_batch([self.examples[i] for i in indices])  # type: ignore[operator]
        return self.data.batch(indices, self.text, self.zoom)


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
    import numpy as np

    from clapmpc.coarse.step_planner import normalize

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
    import numpy as np

    from clapmpc.geometry.cavity import find_cavity, top_height_map
    from clapmpc.geometry.views import DEFAULT_WORKSPACE
    from clapmpc.schema import batch as K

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
    import numpy as np

    U, _, Vt = np.linalg.svd(np.asarray(R).sum(0))
    return U @ np.diag([1.0, 1.0, float(np.linalg.det(U @ Vt))]) @ Vt


def _turn_modes(R: Any, resolution: float = 0.05) -> list[list[list[float]]]:
    """Distinct rotations among (N, 3, 3) that differ by turns about the vertical, most frequent first.

    Turns from their chordal mean are binned at ``resolution`` [rad]; each bin's chordal mean
    stands for it.
    """
    import numpy as np

    R = np.asarray(R)
    rel = R @ _mean_rotation(R).T  # world-frame turn from the mean
    bins = np.round(np.arctan2(rel[:, 1, 0], rel[:, 0, 0]) / resolution).astype(int)
    labels, counts = np.unique(bins, return_counts=True)
    order = sorted(range(len(labels)), key=lambda k: (-counts[k], abs(int(labels[k]))))
    return [_mean_rotation(R[bins == labels[k]]).tolist() for k in order]


def _unit(v: Any) -> list[float]:
    import numpy as np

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


def _lr(step: int, s: TrainSettings) -> float:
    assert s.lr is not None and s.steps is not None
    if step < s.warmup:
        return s.lr * (step + 1) / s.warmup
    t = (step - s.warmup) / max(1, s.steps - s.warmup)
    return s.lr * 0.5 * (1.0 + math.cos(math.pi * min(t, 1.0)))


def _save_state(folder: Path, model: nn.Module, opt: torch.optim.Optimizer, step: int, info: dict[str, Any]) -> None:
    tensors = {f"model/{k}": v.detach().contiguous().clone() for k, v in model.state_dict().items()}
    state = opt.state_dict()
    for pid, entry in state["state"].items():
        for key, value in entry.items():
            tensors[f"opt/{pid}/{key}"] = torch.as_tensor(value).contiguous().clone()
    folder.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(folder / "state.safetensors.tmp"))
    (folder / "state.safetensors.tmp").replace(folder / "state.safetensors")
    (folder / "state.json.tmp").write_text(json.dumps({"step": step, **info}))
    (folder / "state.json.tmp").replace(folder / "state.json")


def _load_state(folder: Path, model: nn.Module, opt: torch.optim.Optimizer, settings: dict[str, Any]) -> int:
    """The step to continue from (0: nothing to resume)."""
    if not (folder / "state.json").is_file():
        return 0
    try:
        info = json.loads((folder / "state.json").read_text())
        tensors = load_file(str(folder / "state.safetensors"))
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"{folder}: unreadable training state ({exc}); delete the folder to start over") from None
    theirs = {k: v for k, v in info.get("settings", {}).items() if k not in ("steps", "threads")}
    ours = {k: v for k, v in settings.items() if k not in ("steps", "threads")}
    if theirs != ours:
        diff = sorted(k for k in ours if ours.get(k) != theirs.get(k))
        raise CheckpointError(f"{folder}: was trained with other settings ({', '.join(diff)}); use another --out")
    model_state = {k.removeprefix("model/"): v for k, v in tensors.items() if k.startswith("model/")}
    try:
        model.load_state_dict(model_state)
    except RuntimeError as exc:
        raise CheckpointError(f"{folder}: the saved weights do not fit this model ({str(exc)[:200]})") from None
    opt_state = opt.state_dict()
    for key, value in tensors.items():
        if key.startswith("opt/"):
            _, pid, name = key.split("/", 2)
            opt_state["state"].setdefault(int(pid), {})[name] = value
    opt.load_state_dict(opt_state)
    return int(info["step"])


@torch.no_grad()
def _validate(task: _Task, batch_size: int) -> dict[str, float]:
    task.model.eval()
    sums: dict[str, float] = {}
    count = 0
    for k in range(0, len(task.val), batch_size):
        idx = task.val[k : k + batch_size]
        loss, metrics = task.model(task.batch(idx))
        for name, value in {"loss": float(loss), **metrics}.items():
            sums[name] = sums.get(name, 0.0) + value * len(idx)
        count += len(idx)
    task.model.train()
    return {f"val/{k}": v / count for k, v in sums.items()} if count else {}


def train_coarse(
    data: str | Path | Sequence[str | Path],
    model: str,
    out: Path,
    settings: TrainSettings | None = None,
    progress: Callable[[str, int, int, dict[str, float]], None] | None = None,
    stop_after: int | None = None,
) -> dict[str, Any]:
    """Train (or resume training) ``model`` on the demonstrations and save it into ``out``.

    ``progress(phase, done, total, metrics)`` is called while preparing data and every step.
    ``stop_after`` ends the run after that many steps of this call (to test resuming).
    """
    if model not in TRAINABLE:
        raise UnknownNameError("model", model, list(TRAINABLE))
    s = (settings or TrainSettings()).resolved(model)
    assert s.steps is not None and s.batch_size is not None
    torch.set_num_threads(s.threads)
    torch.manual_seed(s.seed)
    files = demo_files(data)
    prep = (lambda d, n: progress("prepare", d, n, {})) if progress else None
    task = _Task(model, files, out, s, prep)
    net = task.model
    opt = torch.optim.AdamW(net.parameters(), lr=s.lr or 1e-3, weight_decay=s.weight_decay)
    folder = out / "train" / model
    settings_json = asdict(s) | {"files": [str(f) for f in files]}
    start = _load_state(folder, net, opt, settings_json)
    writer = _tensorboard(folder / "tb")
    folder.mkdir(parents=True, exist_ok=True)
    log = (folder / "metrics.jsonl").open("a")
    net.train()
    t0 = time.perf_counter()
    metrics: dict[str, float] = {}
    step = start
    try:
        for step in range(start, s.steps):
            if stop_after is not None and step - start >= stop_after:
                break
            for group in opt.param_groups:
                group["lr"] = _lr(step, s)
            gen = torch.Generator().manual_seed(s.seed * 1_000_003 + step)
            pick = torch.randint(len(task.train), (min(s.batch_size, len(task.train)),), generator=gen)
            torch.manual_seed(s.seed * 7_919 + step)  # dropout and augmentation draws
            loss, metrics = net(task.batch([task.train[i] for i in pick.tolist()]))
            if not torch.isfinite(loss):
                raise ClapmpcError(f"{model}: the loss became {float(loss)} at step {step}; lower --lr")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            opt.step()
            metrics = {"loss": float(loss.detach()), **metrics, "lr": opt.param_groups[0]["lr"]}
            if (step + 1) % s.eval_every == 0 or step + 1 == s.steps:
                metrics |= _validate(task, s.batch_size)
            _log(writer, log, step + 1, metrics)
            if (step + 1) % s.save_every == 0:
                _save_state(folder, net, opt, step + 1, {"settings": settings_json})
            if progress:
                progress("train", step + 1, s.steps, metrics)
        else:
            step = s.steps
    finally:
        log.close()
        if writer is not None:
            writer.close()
    if step < s.steps:  # stopped early: keep the state to resume from
        _save_state(folder, net, opt, step, {"settings": settings_json})
        return {"model": model, "step": step, "finished": False, "metrics": metrics}
    _save_state(folder, net, opt, s.steps, {"settings": settings_json})
    net.eval()
    extra = dict(task.extra, trained_steps=s.steps, train_seconds=round(time.perf_counter() - t0, 1))
    extra["data"] = [str(f) for f in files]
    save_model(net, out, extra)
    return {"model": model, "step": s.steps, "finished": True, "metrics": metrics, "seconds": extra["train_seconds"]}


def _tensorboard(folder: Path) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # TensorBoard not installed: metrics.jsonl still has every scalar
        return None
    return SummaryWriter(str(folder))


def _log(writer: Any, log: Any, step: int, metrics: dict[str, float]) -> None:
    if writer is not None:
        for k, v in metrics.items():
            writer.add_scalar(k, v, step)
    log.write(json.dumps({"step": step, **metrics}) + "\n")
