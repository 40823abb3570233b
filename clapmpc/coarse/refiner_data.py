"""Training samples of the learned refiners, from the dense tracks of demonstrations (format 3).

For each successful demonstration, each key frame whose primitive is refined
(:data:`~clapmpc.coarse.refiner_inputs.REFINED_LABELS`) and every ``stride``-th dense sample of its
approach segments up to the key pose:

* the *demonstrated key pose* is the TCP pose at the last sample of the key label's segment
  (where the demonstration acted), at the commanded height for a press, push or pull (contact
  stops the TCP short of what the demonstration asked for);
* *input targets* (the key pose a refiner is handed): the demonstrated one itself (``GT``, what the
  diffusion model is conditioned on early in its curriculum), the coarse stage's prediction for that
  key frame (``COARSE``, from ``<out>/coarse_targets.json`` when present, see
  :mod:`clapmpc.policy.refiner_training`) and ``augment`` draws of the demonstrated one plus an
  error bootstrapped from the measured coarse errors (of the training demonstrations, per primitive)
  plus small Gaussian noise (``AUG``; a Gaussian error when no coarse error was measured);
* the *residual label*: demonstrated key pose − input target (position, yaw modulo π), and the
  width the demonstration reached at the key pose minus the intent's commanded one (NaN, not
  supervised, where the intent keeps the width or closes on whatever is there);
* the *chunk* (diffusion): the next H TCP states at ``spacing`` seconds, held at the key pose,
  relative to the TCP now.

Each row's local map and intent vector come from :func:`~clapmpc.coarse.refiner_inputs.refiner_features`
on the key frame's fixed-camera cloud (fused once per key frame, cropped around the target) and
the wrist frame nearest the sample. Rows are cached under ``<out>/cache`` (safetensors + a JSON sealed
with its digest that records the tensors' SHA-256; a damaged cache is prepared again with a
:class:`~clapmpc.coarse.integrity.CacheWarning`), keyed by the files, the coarse targets and the options.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load as load_tensors
from safetensors.torch import save as save_tensors

from clapmpc.coarse import integrity
from clapmpc.coarse.refiner_inputs import KEY_PRIMITIVES, PRIMITIVES, REFINED_LABELS
from clapmpc.coarse.refiner_samples import AUG, COARSE, GT, DemoSamples, KeyframePlan, plan_keyframes, pose_error
from clapmpc.data.dense import read_dense, read_wrist
from clapmpc.data.reader import demo_names, open_demos
from clapmpc.errors import ConfigError, DatasetError
from clapmpc.geometry.se3 import rz
from clapmpc.schema import batch as K

CACHE_VERSION = 3
COARSE_TARGETS = "coarse_targets.json"
"""File in a refiner's checkpoint folder with the coarse stage's targets for each demonstrated key frame."""
OPTIONS = "{name}_options.json"
"""File in a refiner's checkpoint folder with the :class:`RefinerOptions` of the refiner ``name``."""
DEFAULT_ERROR = (0.015, 0.015, 0.005, math.radians(5.0))  # [m, m, m, rad] σ without measured coarse errors
NOISE = (0.003, 0.003, 0.002, math.radians(2.0))  # [m, m, m, rad] σ added to every bootstrapped error
POOL_MIN = 3  # coarse errors of a primitive needed to draw from that primitive's own


@dataclass(frozen=True)
class RefinerOptions:
    """How a refiner's samples are made and how the diffusion model is conditioned.

    Attributes:
        augment: bootstrapped input targets per key frame.
        stride: every how many dense samples a row is taken (5: 10 Hz at 50 Hz).
        curriculum: the diffusion model starts on demonstrated targets and mixes in predicted ones
            (coarse and bootstrapped) with a probability rising to ``curriculum_max``; without it,
            it is conditioned on demonstrated targets only.
        curriculum_max: the final probability of a predicted target.
        use_coarse: read ``coarse_targets.json`` from the checkpoint folder when it is there.
    """

    augment: int = 3
    stride: int = 5
    curriculum: bool = False
    curriculum_max: float = 0.5
    use_coarse: bool = True

    def __post_init__(self) -> None:
        for name in ("augment", "stride"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < (0 if name == "augment" else 1):
                raise ConfigError(f"RefinerOptions.{name}: expected an integer ≥ {0 if name == 'augment' else 1}, "
                                  f"got {value!r}")  # fmt: skip
        if not (isinstance(self.curriculum_max, int | float) and 0.0 <= self.curriculum_max <= 1.0):
            raise ConfigError(f"RefinerOptions.curriculum_max: expected a probability, got {self.curriculum_max!r}")

    def to_dict(self) -> dict[str, Any]:
        return dict(vars(self))

    @classmethod
    def load(cls, folder: Path, name: str) -> RefinerOptions:
        """The options of refiner ``name`` saved in ``folder`` (the defaults when there are none).

        Raises:
            ConfigError: an unreadable options file.
        """
        path = folder / OPTIONS.format(name=name)
        if not path.is_file():
            return cls()
        try:
            doc = integrity.read_sealed(path, required=False)  # files of older versions have no digest
            return cls(**{k: v for k, v in doc.items() if k != integrity.DIGEST_KEY})
        except (integrity.DamagedFileError, TypeError) as exc:
            raise ConfigError(f"{path}: not readable refiner options ({exc})") from None

    def save(self, folder: Path, name: str) -> None:
        """Write the options, sealed with their digest, to ``folder``."""
        integrity.write_sealed(folder / OPTIONS.format(name=name), self.to_dict(), indent=2)


def read_coarse_targets(folder: Path) -> dict[str, Any] | None:
    """The ``targets`` of ``<folder>/coarse_targets.json`` (None when there is no such file).

    Raises:
        DatasetError: the file is not a coarse-targets file.
    """
    path = folder / COARSE_TARGETS
    if not path.is_file():
        return None
    try:
        targets = integrity.read_sealed(path, required=False)["targets"]
    except (integrity.DamagedFileError, KeyError) as exc:
        raise DatasetError(f"{path}: not a coarse-targets file ({exc}); delete it to recompute") from None
    if not isinstance(targets, dict):
        raise DatasetError(f"{path}: 'targets' must map files to demonstrations")
    return targets


@dataclass
class RefinerSamples:
    """Prepared rows of the refiners (see the module docstring).

    Attributes:
        tensors: ``local_map`` (R, 5, M, M) float16, ``intent`` (R, F), ``intent_shifted`` (R, F)
            (of the TCP moved by the correction from the demonstrated key pose to the input target: as
            if the arm had followed the input target), ``residual`` (R, 5),
            ``chunk`` (R, H, 5), ``kind`` (R,) (GT, COARSE, AUG), ``entry`` (R,) (one per
            key frame and sample; its rows are consecutive, GT first), ``demo``, ``primitive``
            (index into ``REFINED_LABELS``), ``text`` (index into ``texts``) and ``val`` (R,) bool.
        texts: the step texts.
        demos: ``"<file>:<demo>"`` of each demonstration.
    """

    tensors: dict[str, torch.Tensor]
    texts: list[str]
    demos: list[str]
    first: torch.Tensor = field(init=False)
    count: torch.Tensor = field(init=False)

    def __post_init__(self) -> None:
        _, count = torch.unique_consecutive(self.tensors["entry"], return_counts=True)
        self.count = count
        self.first = torch.cumsum(count, 0) - count

    def __len__(self) -> int:
        return int(self.tensors["kind"].shape[0])

    def rows(self, kind: int, val: bool) -> list[int]:
        """Indices of the rows of one kind, of the validation demonstrations or the training ones."""
        t = self.tensors
        return torch.nonzero((t["kind"] == kind) & (t["val"] == val)).flatten().tolist()

    def batch(self, rows: Sequence[int], shifted: float = 0.0) -> dict[str, Any]:
        """A batch of ``rows``; each row's intent vector is its shifted one with probability ``shifted``."""
        idx = torch.as_tensor(list(rows), dtype=torch.long)
        t = self.tensors
        pick = torch.rand(len(idx)) < shifted if 0.0 < shifted < 1.0 else torch.full((len(idx),), shifted >= 1.0)
        return {
            K.LOCAL_MAP: t["local_map"][idx].float(),
            K.INTENT: torch.where(pick[:, None], t["intent_shifted"][idx], t["intent"][idx]),
            K.RESIDUAL: t["residual"][idx],
            K.CHUNK: t["chunk"][idx],
            K.TEXT: [self.texts[int(i)] for i in t["text"][idx]],
            "kind": t["kind"][idx],
            "primitive": t["primitive"][idx],
        }

    def predicted(self, rows: Sequence[int], p: float, random: bool = True) -> list[int]:
        """``rows`` (GT rows) with each replaced, with probability ``p``, by a predicted-target row of its entry.

        ``random=False``: every row by its entry's first predicted-target row (the test-time one).
        """
        idx = torch.as_tensor(list(rows), dtype=torch.long)
        entry = self.tensors["entry"][idx]
        first, count = self.first[entry], self.count[entry]
        has = count > 1
        if random:
            pick = first + 1 + (torch.rand(len(idx)) * (count - 1).clamp(min=1)).long()
            swap = has & (torch.rand(len(idx)) < p)
        else:
            pick, swap = first + 1, has
        return torch.where(swap, pick, idx).tolist()

    # -- building -------------------------------------------------------------------------
    @classmethod
    def build(
        cls,
        files: Sequence[Path],
        cache_dir: Path | None,
        options: RefinerOptions,
        *,
        seed: int = 0,
        val_fraction: float = 0.1,
        horizon: int = 8,
        spacing: float = 0.1,
        coarse: dict[str, Any] | None = None,
        progress: Callable[[int, int], None] | None = None,
    ) -> RefinerSamples:
        """Prepare (or load from ``cache_dir``) the rows of every refined key frame of ``files``.

        Raises:
            DatasetError: unreadable files, or no key frame to train on.
        """
        files = [Path(p) for p in files]
        key = _cache_key(files, options, seed, val_fraction, horizon, spacing, coarse)
        if cache_dir is not None:
            cached = _load(cache_dir, key)
            if cached is not None:
                return cached
        plans, demos = _plan(files, coarse, options, seed, val_fraction)
        if not plans:
            raise DatasetError(f"{', '.join(map(str, files))}: no successful demonstration with a refined key frame "
                               f"({', '.join(REFINED_LABELS)}) and a dense track to train on")  # fmt: skip
        _add_targets(plans, options, seed)
        samples = DemoSamples(horizon, spacing, options.stride)
        done = 0
        for path in files:
            with open_demos(path) as f:
                for name in demo_names(f):
                    mine = [p for p in plans if p.file == str(path) and p.demo == name]
                    if not mine:
                        continue
                    track = read_dense(f, name)
                    wrist = read_wrist(f, name, len(track))
                    for plan in mine:
                        samples.add(f, track, wrist, plan, demos.index(f"{path}:{name}"))
                        done += 1
                        if progress:
                            progress(done, len(plans))
        made = cls(samples.tensors(), samples.texts, demos)
        if cache_dir is not None:
            _save(cache_dir, key, made)
        return made


def _plan(
    files: list[Path], coarse: dict[str, Any] | None, options: RefinerOptions, seed: int, val_fraction: float
) -> tuple[list[KeyframePlan], list[str]]:
    """Every refined key frame of the successful demonstrations, and the demonstrations' names."""
    plans: list[KeyframePlan] = []
    demos: list[str] = []
    for path in files:
        mine = (coarse or {}).get(str(path.resolve()), {}) if options.use_coarse else {}
        with open_demos(path) as f:
            for name in demo_names(f):
                if not bool(f["data"][name].attrs.get("success", False)):
                    continue
                found = plan_keyframes(f, name, read_dense(f, name), mine.get(name, {}))
                for p in found:
                    p.file = str(path)
                if found:
                    demos.append(f"{path}:{name}")
                    plans += found
    held: set[str] = set()
    if len(demos) > 1:
        rng = np.random.default_rng(seed)
        held = set(rng.permutation(demos)[: math.floor(val_fraction * len(demos))].tolist())
    for p in plans:
        p.val = f"{p.file}:{p.demo}" in held
    return plans, demos


def _add_targets(plans: list[KeyframePlan], options: RefinerOptions, seed: int) -> None:
    """Each plan's input targets: GT, its coarse one, and ``augment`` bootstrapped ones."""
    pools: dict[str, list[np.ndarray]] = {}
    for p in plans:
        if p.coarse is not None and not p.val:
            pools.setdefault(p.primitive, []).append(pose_error(p.key_pose, p.coarse))
    everything = [e for pool in pools.values() for e in pool]
    for n, p in enumerate(plans):
        rng = np.random.default_rng([CACHE_VERSION, seed, n])
        targets: list[tuple[int, np.ndarray]] = [(GT, p.key_pose)]
        if p.coarse is not None:
            targets.append((COARSE, p.coarse))
        pool = pools.get(p.primitive, [])
        pool = pool if len(pool) >= POOL_MIN else everything
        for _ in range(options.augment):
            e = pool[rng.integers(len(pool))] if pool else rng.normal(0.0, DEFAULT_ERROR)
            e = e + rng.normal(0.0, NOISE)
            if abs(p.key_pose[2, 2]) < 0.7:  # a tool not pointing along z: no yaw to get wrong
                e[3] = 0.0
            T = p.key_pose.copy()
            T[:3, :3] = rz(float(e[3])) @ p.key_pose[:3, :3]
            T[:3, 3] += e[:3]
            targets.append((AUG, T))
        p.targets = targets


def _cache_key(
    files: list[Path],
    options: RefinerOptions,
    seed: int,
    val_fraction: float,
    horizon: int,
    spacing: float,
    coarse: dict[str, Any] | None,
) -> str:
    h = hashlib.sha256()
    for f in files:
        if not f.is_file():
            raise DatasetError(f"{f}: demonstration file not found")
        st = f.stat()
        h.update(f"{f.resolve()}:{st.st_size}:{st.st_mtime_ns};".encode())
    used = coarse if options.use_coarse else None
    h.update(json.dumps(used, sort_keys=True).encode())
    h.update(f"{CACHE_VERSION}:{options.augment}:{options.stride}:{seed}:{val_fraction}:{horizon}:{spacing}".encode())
    return h.hexdigest()[:16]


def _save(cache_dir: Path, key: str, made: RefinerSamples) -> None:
    data = save_tensors({k: v.contiguous() for k, v in made.tensors.items()})
    name = f"refiner_{key}"
    integrity.write_atomic(cache_dir / f"{name}.safetensors", data)
    meta = {"version": CACHE_VERSION, "tensors": integrity.file_digest(data), "texts": made.texts, "demos": made.demos}
    integrity.write_sealed(cache_dir / f"{name}.json", meta)


def _load(cache_dir: Path, key: str) -> RefinerSamples | None:
    """The cached rows, or None when there are none; a damaged cache is prepared again, with a warning."""
    name = f"refiner_{key}"
    if not (cache_dir / f"{name}.json").is_file():
        return None
    try:
        meta = integrity.read_sealed(cache_dir / f"{name}.json")
        if meta.get("version") != CACHE_VERSION:
            raise integrity.DamagedFileError(f"cache version {meta.get('version')!r}, not {CACHE_VERSION}")
        data = (cache_dir / f"{name}.safetensors").read_bytes()
        integrity.check_file_digest(data, meta.get("tensors"))
        return RefinerSamples(dict(load_tensors(data)), list(meta["texts"]), list(meta["demos"]))
    except (integrity.DamagedFileError, OSError, KeyError, TypeError) as exc:
        integrity.warn_rebuilt(cache_dir / f"{name}.json", str(exc))
        return None


def refiner_rows(
    name: str,
    files: Sequence[Path],
    out: Path,
    seed: int,
    val_fraction: float,
    progress: Callable[[int, int], None] | None = None,
    horizon: int = 8,
    spacing: float = 0.1,
) -> tuple[RefinerSamples, RefinerOptions]:
    """The rows of refiner ``name`` trained into ``out``: its options and coarse targets are read from there.

    Raises:
        DatasetError: see :meth:`RefinerSamples.build`; an unreadable ``coarse_targets.json``.
        ConfigError: unreadable options.
    """
    options = RefinerOptions.load(out, name)
    coarse = read_coarse_targets(out) if options.use_coarse else None
    samples = RefinerSamples.build(files, out / "cache", options, seed=seed, val_fraction=val_fraction,
                                   horizon=horizon, spacing=spacing, coarse=coarse, progress=progress)  # fmt: skip
    return samples, options


def eval_rows(samples: RefinerSamples, val: bool = True) -> list[int]:
    """The rows of the test-time input targets (the coarse stage's, else each entry's first bootstrapped one),
    of grasps and places when there are any (every primitive otherwise)."""
    t = samples.tensors
    coarse = bool((t["kind"] == COARSE).any())
    first_aug = torch.zeros_like(t["val"])
    first_aug[samples.first[samples.count > 1] + 1] = True
    pick = (t["kind"] == COARSE) if coarse else (first_aug & (t["kind"] == AUG))
    pick &= t["val"] == val
    key = torch.zeros_like(pick)
    for name in KEY_PRIMITIVES:
        key |= t["primitive"] == PRIMITIVES.index(name)
    if bool((pick & key).any()):
        pick &= key
    return torch.nonzero(pick).flatten().tolist()
