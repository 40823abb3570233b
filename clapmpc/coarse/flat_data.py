"""Training rows of the flat baseline policy, from dense demonstrations (format 3).

A row is one dense sample ``i`` of a demonstration (every ``stride``-th, over the whole episode):
the canonical views of the key frame active at ``i`` (demonstrations store camera images only at
key frames), the task instruction, the TCP proprioception at ``i`` and the chunk of the next H TCP
states ``spacing`` seconds apart relative to the TCP at ``i`` (:func:`~clapmpc.coarse.refiner_samples.chunk`).
Views are rendered once per key frame, as the planner renders them at run time.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from clapmpc.coarse.proprio import tcp_proprio
from clapmpc.coarse.refiner_samples import chunk
from clapmpc.data.dense import read_demo
from clapmpc.data.labels import LabelMaker
from clapmpc.data.reader import KeyframeDataset
from clapmpc.errors import DatasetError
from clapmpc.geometry.views import render_views
from clapmpc.geometry.workspace import DEFAULT_WORKSPACE
from clapmpc.schema import batch as K
from clapmpc.schema import demo as S


@dataclass
class FlatRows:
    """Rows of the flat policy: views per key frame, and per row its key frame, proprio, chunk and text.

    Attributes:
        views: (F, 3, 7, S, S) float16, one set per key frame.
        valid: (F, 3, S, S) bool.
        frame: (N,) long, the key frame (into ``views``) of each row.
        proprio: (N, P) float.
        chunk: (N, H, 5) float, dx, dy, dz [m], dyaw [rad] from the TCP at the row, gripper width [m].
        text: N instructions.
        demo: (N,) long, the demonstration of each row (for the split).
    """

    views: torch.Tensor
    valid: torch.Tensor
    frame: torch.Tensor
    proprio: torch.Tensor
    chunk: torch.Tensor
    text: list[str]
    demo: torch.Tensor

    def __len__(self) -> int:
        return len(self.text)

    def split(self, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
        """Train and validation rows, split by demonstration."""
        demos = sorted(set(self.demo.tolist()))
        rng = np.random.default_rng(seed)
        count = int(val_fraction * len(demos)) if len(demos) > 1 else 0
        held = set(rng.permutation(demos)[:count].tolist())
        rows = self.demo.tolist()
        return [i for i, d in enumerate(rows) if d not in held], [i for i, d in enumerate(rows) if d in held]

    def batch(self, rows: Sequence[int]) -> dict[str, Any]:
        """A batch (keys of :mod:`clapmpc.schema.batch`) of the given rows."""
        idx = torch.as_tensor(list(rows), dtype=torch.long)
        frames = self.frame[idx]
        return {
            K.VIEWS: self.views[frames].float(),
            K.VALID: self.valid[frames],
            K.TEXT: [self.text[i] for i in rows],
            K.PROPRIO: self.proprio[idx],
            K.CHUNK: self.chunk[idx],
        }


def flat_rows(
    files: Sequence[Path],
    size: int,
    horizon: int,
    spacing: float,
    stride: int = 5,
    progress: Callable[[int, int], None] | None = None,
) -> FlatRows:
    """Every ``stride``-th dense sample of every successful demonstration in ``files`` as a row.

    Raises:
        DatasetError: a file is unreadable or holds no successful demonstration with a dense track.
    """
    labels = LabelMaker(size=size)
    step = max(1, round(spacing * S.PROPRIO_HZ))
    views: list[torch.Tensor] = []
    valid: list[torch.Tensor] = []
    rows: dict[str, list[Any]] = {"frame": [], "proprio": [], "chunk": [], "text": [], "demo": []}
    datasets = [KeyframeDataset(f) for f in files]
    total, done, demos = sum(len(d) for d in datasets), 0, 0
    for path, ds in zip(files, datasets, strict=True):
        frames: dict[tuple[str, int], int] = {}
        for i in range(len(ds)):
            name, k = ds.index[i]
            item = ds[i]
            cloud = labels.cloud(item)
            rendered = render_views(cloud, DEFAULT_WORKSPACE, size, allow_empty=True)
            frames[(name, int(k))] = len(views)
            views.append(rendered.normalized()[0].half())
            valid.append(rendered.valid[0])
            done += 1
            if progress:
                progress(done, total)
            if i + 1 == len(ds) or ds.index[i + 1][0] != name:  # the demo's last key frame: its dense rows
                _add_demo(rows, path, name, frames, item["instruction"], demos, horizon, stride, step)
                demos += 1
    if not rows["text"]:
        raise DatasetError(f"{', '.join(map(str, files))}: no dense samples of successful demonstrations")
    return FlatRows(
        views=torch.stack(views),
        valid=torch.stack(valid),
        frame=torch.tensor(rows["frame"], dtype=torch.long),
        proprio=torch.from_numpy(np.stack(rows["proprio"])),
        chunk=torch.from_numpy(np.stack(rows["chunk"]).astype(np.float32)),
        text=rows["text"],
        demo=torch.tensor(rows["demo"], dtype=torch.long),
    )


def _add_demo(
    rows: dict[str, list[Any]],
    path: Path,
    name: str,
    frames: dict[tuple[str, int], int],
    instruction: str,
    demo: int,
    horizon: int,
    stride: int,
    step: int,
) -> None:
    """The rows of one demonstration: samples whose active key frame has views."""
    track, _ = read_demo(path, name)
    end = len(track) - 1
    for i in range(0, len(track), stride):
        frame = frames.get((name, int(track.keyframe[i])))
        if frame is None:  # before the first key frame's intent
            continue
        rows["frame"].append(frame)
        rows["proprio"].append(tcp_proprio(track.T_world_tcp[i], float(track.gripper[i])))
        rows["chunk"].append(chunk(track, i, end, horizon, step))
        rows["text"].append(instruction)
        rows["demo"].append(demo)
