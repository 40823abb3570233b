"""Key frames of demonstration files, turned once into the tensors the vision models train on.

Preparing a key frame fuses its cameras, renders the canonical views and derives every label
(:class:`~clapmpc.data.labels.LabelMaker`); that costs tens of milliseconds, so it is done once
and cached (safetensors + JSON, keyed by the source files' sizes and times and the settings; the
JSON is sealed with its digest and records the tensors' one, so a damaged cache is prepared again
with a :class:`~clapmpc.coarse.integrity.CacheWarning`).
Retract key frames ("move back") are not coarse decisions and are skipped. A step that took several
key frames (a posture before a pull, a carry before a place) is one decision: the observation of
its first key frame with the intent of the one that does the step.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from safetensors.torch import load as load_tensors
from safetensors.torch import save as save_tensors

from clapmpc.coarse import integrity
from clapmpc.coarse.contract import Progress, TrainingData
from clapmpc.coarse.integrity import DamagedFileError
from clapmpc.coarse.proprio import tcp_proprio
from clapmpc.coarse.step_examples import is_retract
from clapmpc.data.labels import TARGET, LabelMaker
from clapmpc.data.reader import KeyframeDataset
from clapmpc.data.token_labels import keyframe_tokens
from clapmpc.errors import DatasetError
from clapmpc.geometry.projection import DEFAULT_SIZE
from clapmpc.geometry.workspace import DEFAULT_WORKSPACE
from clapmpc.schema import batch as K
from clapmpc.tokens import MacroTokenCodec

if TYPE_CHECKING:
    from clapmpc.coarse.train import TrainSettings

CACHE_VERSION = 5
TENSOR_KEYS = (K.VIEWS, K.VALID, K.HEATMAPS, K.TARGET_PIXELS, K.YAW_BIN, K.WIDTH, K.GRIPPER_CLOSED, K.MASK,
               K.GRASP, K.GRASP_WEIGHT, TARGET)  # fmt: skip
HALF = (K.VIEWS, K.HEATMAPS, K.GRASP, K.GRASP_WEIGHT)  # stored as float16 (they are the bulk)
INTENT_KEYS = ("T_world_tcp", "gripper_width", "approach", "direction", "distance")  # the label intent
ACTION_ITEM_KEYS = (*INTENT_KEYS, "primitive", "referred")  # what a step's acting key frame lends its first
TEXT_KEYS = ("step_text", "instruction", "primitive", "task", "level", "demo", "referred")
ZOOM_SCALE = 0.25  # the zoom stage's box: a quarter of the workspace's extent (0.24 m at 96 px: 2.5 mm a pixel)
ZOOM_JITTER = 0.03  # [m] training boxes are centred this far (uniform, per axis) around the target
ZOOM_SPLAT = 1  # the cloud is sparser than the zoomed pixels: splat each point over its neighbours
ZOOM_KEYS = {"zoom_views": K.VIEWS, "zoom_valid": K.VALID, "zoom_heatmaps": K.HEATMAPS, "zoom_pixels": K.TARGET_PIXELS}


@dataclass(frozen=True)
class TokenSettings:
    """Macro-token labels: ``horizon`` tokens of ``chunk`` proprio samples each, ``bins`` per dimension."""

    bins: int = 32
    chunk: int = 10
    horizon: int = 8


class PreparedKeyframes:
    """All coarse decisions of some demonstration files, as stacked tensors and texts.

    Attributes:
        tensors: batch-key name → (N, …) tensor (see :mod:`clapmpc.schema.batch`), plus ``T_world_tcp``
            (N, 4, 4) the label pose, ``T_now`` (N, 4, 4) the TCP pose at the key frame,
            ``gripper_width`` (N,) the commanded width (NaN: keep), ``approach``, ``direction`` (N, 3),
            ``distance`` (N,) of the label intent, and ``proprio`` (N, 4).
        texts: per key frame the step text, instruction, primitive, task, level, demo and referred entity.
        codec: the macro-token codec fitted on these files (``tokens`` in ``tensors`` when present).
    """

    def __init__(self, tensors: dict[str, torch.Tensor], texts: dict[str, list[str]], meta: dict[str, Any]):
        self.tensors, self.texts, self.meta = tensors, texts, meta
        codec = meta.get("codec")
        self.codec = MacroTokenCodec.from_dict(codec) if codec else None

    def __len__(self) -> int:
        return len(self.texts["step_text"])

    @classmethod
    def build(
        cls,
        paths: Sequence[str | Path],
        cache_dir: Path | None = None,
        size: int = DEFAULT_SIZE,
        tokens: TokenSettings | None = TokenSettings(),
        progress: Callable[[int, int], None] | None = None,
        codec: MacroTokenCodec | None = None,
    ) -> PreparedKeyframes:
        """Prepare (or load from ``cache_dir``) every non-retract key frame of successful demos.

        Token labels use ``codec`` (a trained model's, to score it on other files) or a codec fitted
        on these files.
        """
        files = [Path(p) for p in paths]
        for f in files:
            if not f.is_file():
                raise DatasetError(f"{f}: demonstration file not found")
        key = _cache_key(files, size, tokens, codec)
        if cache_dir is not None and (cache_dir / f"{key}.json").is_file():
            try:
                return cls._load(cache_dir, key)
            except DamagedFileError as exc:
                integrity.warn_rebuilt(cache_dir / f"{key}.json", str(exc))
        made = cls._prepare(files, size, tokens, progress, codec)
        if cache_dir is not None:
            made._save(cache_dir, key)
        return made

    @classmethod
    def _prepare(
        cls,
        files: list[Path],
        size: int,
        tokens: TokenSettings | None,
        progress: Callable[[int, int], None] | None,
        codec: MacroTokenCodec | None = None,
    ) -> PreparedKeyframes:
        from clapmpc.robot.model import RobotModel

        labels = LabelMaker(size=size)
        rows: dict[str, list[Any]] = {
            k: [] for k in (*TENSOR_KEYS, *INTENT_KEYS, *ZOOM_KEYS, "T_now", "proprio", K.TOKENS)
        }
        texts: dict[str, list[str]] = {k: [] for k in TEXT_KEYS}
        if tokens is not None and codec is None:
            from clapmpc.data.token_labels import fit_token_codec

            codec = fit_token_codec(files, tokens.bins, tokens.chunk, tokens.horizon)
        datasets = [KeyframeDataset(f) for f in files]
        total, done = sum(len(d) for d in datasets), 0
        robots: dict[str, RobotModel] = {}
        for path, ds in zip(files, datasets, strict=True):
            robot_name, levels = _file_info(path)
            robot = robots.setdefault(robot_name, RobotModel.from_name(robot_name))
            taken = {j for i, j in enumerate(ds.action_of) if j != i}
            token_labels = keyframe_tokens(path, codec, tokens.chunk, tokens.horizon) if codec and tokens else {}
            for i in range(len(ds)):
                demo, k = ds.index[i]
                done += 1
                if progress:
                    progress(done, total)
                if i in taken:
                    continue
                item = ds[i]
                if ds.action_of[i] != i:  # decided here, done by a later key frame: its intent is the label
                    action = ds[ds.action_of[i]]
                    item = {**item, **{key: action[key] for key in ACTION_ITEM_KEYS}}
                if is_retract(item["step_text"], item["referred"]):
                    continue
                lab = labels(item)
                for name in TENSOR_KEYS:
                    rows[name].append(lab[name])
                for name, value in _zoom_sample(labels, item, lab[TARGET], size, done).items():
                    rows[name].append(value)
                T_now = robot.tcp_pose(item["q"].numpy(), float(item["gripper"]))
                rows["T_world_tcp"].append(item["T_world_tcp"].float())
                rows["T_now"].append(torch.as_tensor(T_now, dtype=torch.float32))
                rows["gripper_width"].append(torch.tensor(float(item["gripper_width"])))
                rows["approach"].append(item["approach"].float())
                rows["direction"].append(item["direction"].float())
                rows["distance"].append(torch.tensor(float(item["distance"])))
                rows["proprio"].append(torch.as_tensor(tcp_proprio(T_now, float(item["gripper"]))))
                if token_labels:
                    rows[K.TOKENS].append(torch.as_tensor(token_labels[(demo, k)]))
                for name, value in (("step_text", item["step_text"]), ("instruction", item["instruction"]),
                                    ("primitive", item["primitive"]), ("task", item["task"]),
                                    ("level", levels[demo]), ("demo", f"{path.name}:{demo}"),
                                    ("referred", item["referred"])):  # fmt: skip
                    texts[name].append(str(value))
        if not texts["step_text"]:
            raise DatasetError(f"{', '.join(map(str, files))}: no successful demonstration key frames to train on")
        tensors = {k: torch.stack(v) for k, v in rows.items() if v}
        for k in (*HALF, "zoom_views", "zoom_heatmaps"):
            tensors[k] = tensors[k].half()
        meta = {
            "codec": codec.to_dict() if codec else None,
            "size": size,
            "tokens": tokens.__dict__ if tokens else None,
        }
        return cls(tensors, texts, meta)

    def _save(self, cache_dir: Path, key: str) -> None:
        data = save_tensors({k: v.contiguous() for k, v in self.tensors.items()})
        integrity.write_atomic(cache_dir / f"{key}.safetensors", data)
        meta = {
            "version": CACHE_VERSION,
            "texts": self.texts,
            "meta": self.meta,
            "tensors": integrity.file_digest(data),
        }
        integrity.write_sealed(cache_dir / f"{key}.json", meta)

    @classmethod
    def _load(cls, cache_dir: Path, key: str) -> PreparedKeyframes:
        """The cached key frames, their JSON and tensors checked against their digests.

        Raises:
            DamagedFileError: unreadable, of another version, or not matching a digest.
        """
        meta = integrity.read_sealed(cache_dir / f"{key}.json")
        if meta.get("version") != CACHE_VERSION:
            raise DamagedFileError(f"cache version {meta.get('version')!r}, not {CACHE_VERSION}")
        tensors_path = cache_dir / f"{key}.safetensors"
        try:
            data = tensors_path.read_bytes()
        except OSError as exc:
            raise DamagedFileError(f"{tensors_path.name} cannot be read ({exc.strerror or exc})") from None
        integrity.check_file_digest(data, meta.get("tensors"))
        try:
            return cls(dict(load_tensors(data)), meta["texts"], meta["meta"])
        except Exception as exc:  # a cache that passed its digest but not this version's reader
            raise DamagedFileError(f"does not fit this version ({exc})") from None

    # -- use --------------------------------------------------------------------------------
    def split(self, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
        """Train and validation indices, split by demonstration (never one demo on both sides)."""
        demos = sorted(set(self.texts["demo"]))
        rng = np.random.default_rng(seed)
        held = (
            set(rng.permutation(demos)[: math.floor(val_fraction * len(demos))].tolist()) if len(demos) > 1 else set()
        )
        train = [i for i, d in enumerate(self.texts["demo"]) if d not in held]
        val = [i for i, d in enumerate(self.texts["demo"]) if d in held]
        return train, val

    def batch(self, indices: Sequence[int], text: str = "step_text", zoom: bool = False) -> dict[str, Any]:
        """A training batch of the given key frames; ``text`` picks the texts fed as :data:`~K.TEXT`.

        With ``zoom``, the views, heatmaps and target pixels are the zoom stage's.
        """
        idx = torch.as_tensor(list(indices), dtype=torch.long)
        out: dict[str, Any] = {k: (v[idx].float() if v.dtype == torch.float16 else v[idx]) for k, v in
                               self.tensors.items()}  # fmt: skip
        if zoom:
            for key, name in ZOOM_KEYS.items():
                out[name] = out.pop(key)
        out[K.TEXT] = [self.texts[text][i] for i in indices]
        if K.PROPRIO in out:
            out[K.PROPRIO] = out[K.PROPRIO].float()
        return out


@dataclass
class KeyframeTraining:
    """Prepared key frames split for training one vision model, and the checkpoint extra they imply.

    Attributes:
        data: the prepared key frames (cached under ``<out>/cache``).
        train, val: indices of the training and validation key frames (split by demonstration).
        text: the texts fed as :data:`~clapmpc.schema.batch.TEXT` (``step_text`` or ``instruction``).
        zoom: batches hold the zoom stage's views.
        extra: the step-template table (:func:`~clapmpc.coarse.templates.template_table`).
    """

    data: PreparedKeyframes
    train: list[int]
    val: list[int]
    text: str
    zoom: bool
    extra: dict[str, Any]

    @classmethod
    def build(
        cls,
        model: str,
        files: Sequence[Path],
        out: Path,
        settings: TrainSettings,
        progress: Progress | None = None,
        *,
        text: str = "step_text",
        zoom: bool = False,
        keep: Callable[[PreparedKeyframes], torch.Tensor] | None = None,
        tokens: TokenSettings = TokenSettings(),
    ) -> KeyframeTraining:
        """Prepare the key frames of ``files`` for ``model`` (cached under ``out/cache``) and split them.

        ``keep(data)`` (N,) bool, if given, picks the key frames the model trains and validates on.

        Raises:
            DatasetError: no key frame is left to train on.
        """
        from clapmpc.coarse.templates import template_table

        data = PreparedKeyframes.build(files, out / "cache", settings.image_size, tokens, progress)
        train, val = data.split(settings.val_fraction, settings.seed)
        if keep is not None:
            kept = keep(data)
            train = [i for i in train if kept[i]]
            val = [i for i in val if kept[i]]
        if not train:
            raise DatasetError(f"{', '.join(map(str, files))}: no key frames to train the {model} model on")
        return cls(data, train, val, text, zoom, {"templates": template_table(data)})

    def batch(self, indices: Sequence[int]) -> dict[str, Any]:
        """A training batch of these key frames (see :meth:`PreparedKeyframes.batch`)."""
        return self.data.batch(indices, self.text, self.zoom)

    def with_model(self, model: torch.nn.Module, **extra: Any) -> TrainingData:
        """The training data of ``model`` on these key frames; ``extra`` adds to the checkpoint's."""
        return TrainingData(model, self.train, self.val, self.batch, {**self.extra, **extra})


def seen_from_top(data: PreparedKeyframes) -> torch.Tensor:
    """(N,) bool: the key frames whose referred entity is seen in the top view (has a mask pixel)."""
    return data.tensors[K.MASK].flatten(1).amax(1) > 0


def _zoom_sample(labels: LabelMaker, item: dict[str, Any], target: torch.Tensor, size: int, k: int) -> dict[str, Any]:
    """The zoom stage's training views: a small box around the target, jittered, with its heatmaps."""
    from clapmpc.data.keypoint_labels import target_heatmaps, target_pixels
    from clapmpc.geometry.lifting import zoom_workspace
    from clapmpc.geometry.views import render_views

    rng = np.random.default_rng([CACHE_VERSION, k])
    center = target + torch.as_tensor(rng.uniform(-ZOOM_JITTER, ZOOM_JITTER, 3), dtype=torch.float32)
    box = zoom_workspace(DEFAULT_WORKSPACE, center, ZOOM_SCALE)
    views = render_views(labels.cloud(item), box, size, splat=ZOOM_SPLAT, allow_empty=True)
    return {
        "zoom_views": views.normalized()[0],
        "zoom_valid": views.valid[0],
        "zoom_heatmaps": target_heatmaps(target, box, size, labels.sigma)[0],
        "zoom_pixels": target_pixels(target, box, size)[0],
    }


def _file_info(path: Path) -> tuple[str, dict[str, str]]:
    """The robot of a demonstration file and the level of each of its demos."""
    from clapmpc.data.reader import demo_names, open_demos

    with open_demos(path) as f:
        return str(f["data"].attrs["robot"]), {d: str(f["data"][d].attrs.get("level", "")) for d in demo_names(f)}


def _cache_key(files: list[Path], size: int, tokens: TokenSettings | None, codec: MacroTokenCodec | None) -> str:
    h = hashlib.sha256()
    for f in sorted(files):
        st = f.stat()
        h.update(f"{f.resolve()}:{st.st_size}:{st.st_mtime_ns};".encode())
    h.update(f"{CACHE_VERSION}:{size}:{tokens}:{codec.to_dict() if codec else None}".encode())
    return h.hexdigest()[:16]
