"""Corruption campaign: damaged copies of the project's files, read back through the project's readers.

Originals, written by the project's own writers into ``<tmp>/originals``: ``demos`` (two
``press_button`` episodes from :func:`~clapmpc.eval.collect.collect`, read with ``demo_names``,
``read_dense``, ``read_wrist``, ``KeyframeDataset`` and ``step_examples``), ``checkpoint`` (a small
keypoint model with a step-template table, read with :func:`~clapmpc.coarse.checkpoint.load_model`),
``train_state`` (:mod:`clapmpc.coarse.train_state`, resumed into a fresh model), ``cache`` (the
prepared key frames of the demonstrations, :class:`~clapmpc.coarse.dataset.PreparedKeyframes`,
which must be prepared again when damaged) and ``json`` (``coarse_targets.json`` and a refiner's
options, :mod:`clapmpc.coarse.refiner_data`).

Each trial copies one original's folder, damages one of its files (truncate, flip random bytes,
zero a chunk; in JSON, delete a key or edit a value; in HDF5, delete an attribute or a node; in a
checkpoint, weights that are all NaN) and reads the copy in a worker process. Outcomes:

* ``clean``: a :class:`~clapmpc.errors.ClapmpcError` on one line with the damaged file's name;
* ``identical``: read without error, the very data of the original (the damage hit padding or
  something no reader uses);
* ``rebuilt``: a cache prepared again (a :class:`~clapmpc.coarse.integrity.CacheWarning`), the very data;
* FAILURE: any other exception, an error not naming the file, data that differ silently, a
  crash or a hang of the worker, or an error from a cache (it must be prepared again).

Run a campaign with ``python -m clapmpc.eval.reliability.corruption --budget 400 --seed 0``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing as mp
import os
import shutil
import tempfile
import warnings
from collections import Counter
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

TARGETS = ("demos", "checkpoint", "train_state", "cache", "json")
FILES = {"demos": ("demos.h5",), "checkpoint": ("keypoint.json", "keypoint.safetensors"),
         "train_state": ("state.safetensors",), "json": ("coarse_targets.json", "residual_options.json")}  # fmt: skip
BYTES = ("truncate", "flip", "zero")
EXTRA = {".json": ("delete_key", "edit_value"), ".h5": ("delete_attribute", "delete_node")}
STARTUP_S = 180.0  # [s] a fresh worker imports torch, h5py and the simulator
TIMEOUT_S = 60.0  # [s] one read of a damaged copy
CACHE_SIZE = 32  # [px] the prepared views' side


# -- originals and readers (run in the worker) ----------------------------------------------
def _fingerprint(obj: Any, h: Any = None) -> str:
    """SHA-256 over nested data: tensors, arrays, numbers, strings, dicts, lists and dataclasses."""
    import torch

    h = h or hashlib.sha256()
    if isinstance(obj, torch.Tensor):
        obj = obj.detach().cpu().numpy()
    if isinstance(obj, np.ndarray | np.generic):
        a = np.asarray(obj)
        h.update(f"a{a.dtype.str}{a.shape}".encode() + a.tobytes())
    elif isinstance(obj, dict):
        for k in sorted(obj, key=str):
            h.update(f"k{k}".encode())
            _fingerprint(obj[k], h)
    elif isinstance(obj, list | tuple):
        h.update(f"l{len(obj)}".encode())
        for v in obj:
            _fingerprint(v, h)
    elif hasattr(obj, "__dataclass_fields__"):
        _fingerprint({k: getattr(obj, k) for k in obj.__dataclass_fields__}, h)
    else:
        h.update(f"v{type(obj).__name__}:{obj!r}".encode())
    return h.hexdigest()


def _tiny_keypoint() -> Any:
    from clapmpc.coarse.keypoint import KeypointConfig, KeypointModel
    from clapmpc.coarse.text import TextConfig

    text = TextConfig(dim=32, layers=1, heads=2, buckets=512)
    return KeypointModel(KeypointConfig(image_size=32, dim=32, stem=16, heads=2, text=text, embed_dim=32))


_ROW = {"primitive": "grasp", "offset": [0.1, 0.0, -0.2], "offset_spread": 0.1, "rotation": None, "rotations": [],
        "keep_rotation": False, "top_down": True, "gripper_width": 0.0, "approach": [0.0, 0.0, -1.0],
        "direction": [0.0, 0.0, 0.0], "distance": 0.0, "above_floor": None, "samples": 2}  # fmt: skip
_DOWN = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
_PLACE = {"primitive": "place", "rotation": _DOWN, "rotations": [_DOWN], "keep_rotation": True, "gripper_width": 0.08}
TEMPLATES = {"grasp": _ROW, "place it": {**_ROW, **_PLACE, "above_floor": 0.02}}


STATE_SETTINGS = {"lr": 1e-3, "seed": 0}


def _tiny_state() -> tuple[Any, Any]:
    import torch

    model = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.Tanh(), torch.nn.Linear(8, 2))
    return model, torch.optim.AdamW(model.parameters(), lr=1e-3)


def _build(root: Path) -> dict[str, Any]:
    """Write every original into ``root/<target>/`` with the project's writers."""
    import torch

    from clapmpc.coarse.checkpoint import save_model
    from clapmpc.coarse.integrity import write_sealed
    from clapmpc.coarse.refiner_data import RefinerOptions
    from clapmpc.coarse.train_state import save_state
    from clapmpc.eval.collect import collect

    collect("press_button", "panda", "L1", 2, root / "demos" / "demos.h5")
    torch.manual_seed(0)
    model = _tiny_keypoint()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.01)
    save_model(model, root / "checkpoint", {"templates": TEMPLATES, "note": "corruption campaign"})
    torch.manual_seed(0)
    net, opt = _tiny_state()
    net(torch.randn(3, 4)).square().sum().backward()
    opt.step()
    save_state(root / "train_state", net, opt, 1, {"settings": STATE_SETTINGS})
    entry = {"point": [0.4, 0.1, 0.05], "yaw": 0.3, "yaw_used": True, "key_pose": np.eye(4).tolist()}
    targets = {"/demos.h5": {"demo_0": {"0": entry}}}
    write_sealed(root / "json" / "coarse_targets.json", {"identity": {"version": 1}, "targets": targets})
    RefinerOptions(augment=2, curriculum=True).save(root / "json", "residual")
    _read("cache", root / "cache", root)  # prepares the cache
    return {"built": str(root)}


def _read_demos(path: Path) -> list[Any]:
    from clapmpc.coarse.step_examples import step_examples
    from clapmpc.data.dense import read_dense, read_wrist
    from clapmpc.data.reader import KeyframeDataset, demo_names, open_demos

    parts: list[Any] = []
    with open_demos(path) as f:
        for name in demo_names(f):
            track = read_dense(f, name)
            parts += [name, track, read_wrist(f, name, len(track))]
    ds = KeyframeDataset(path, successes_only=False)
    examples = [replace(e, demo=e.demo.rsplit(":", 1)[-1]) for e in step_examples([path], successes_only=False)]
    return [*parts, [ds[i] for i in range(len(ds))], examples]  # the copy's path left out


def _read(target: str, folder: Path, originals: Path) -> Any:
    """What the project's readers make of ``folder`` (a copy of the original ``target``)."""
    if target == "demos":
        return _read_demos(folder / "demos.h5")
    if target == "checkpoint":
        from clapmpc.coarse.checkpoint import load_model

        model, extra = load_model(folder, "keypoint")
        config: Any = model.config
        return [model.state_dict(), extra, config.to_dict()]
    if target == "train_state":
        from clapmpc.coarse.train_state import load_state

        net, opt = _tiny_state()
        step = load_state(folder, net, opt, STATE_SETTINGS)
        return [step, net.state_dict(), opt.state_dict()["state"]]
    if target == "cache":
        from clapmpc.coarse.dataset import PreparedKeyframes

        data = PreparedKeyframes.build([originals / "demos" / "demos.h5"], folder, CACHE_SIZE, None)
        return [data.tensors, data.texts, data.meta]
    from clapmpc.coarse.refiner_data import RefinerOptions, read_coarse_targets

    return [read_coarse_targets(folder), RefinerOptions.load(folder, "residual").to_dict()]


def _job(target: str, folder: Path, originals: Path) -> dict[str, Any]:
    """Read ``folder``: its fingerprint, or the error, and whether a cache was prepared again."""
    from clapmpc.coarse.integrity import CacheWarning
    from clapmpc.errors import ClapmpcError

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            print_ = _fingerprint(_read(target, folder, originals))
        except Exception as exc:  # everything is classified: a clean error, or a failure
            return {"error": f"{type(exc).__name__}: {exc}", "clean": isinstance(exc, ClapmpcError)}
    return {"fingerprint": print_, "rebuilt": any(issubclass(w.category, CacheWarning) for w in caught)}


def _worker(conn: Any) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    torch.set_num_threads(1)
    conn.send("ready")
    while (job := conn.recv()) is not None:
        kind, *args = job
        conn.send(_build(Path(args[0])) if kind == "build" else _job(args[0], Path(args[1]), Path(args[2])))


class _Worker:
    """One worker process (spawned: no forked torch threads), restarted after a crash or a hang."""

    def __init__(self) -> None:
        self.context = mp.get_context("spawn")
        self.process: Any = None
        self.conn: Any = None

    def ask(self, job: tuple[Any, ...], timeout_s: float) -> dict[str, Any]:
        if self.process is None or not self.process.is_alive():
            self.conn, child = self.context.Pipe()
            self.process = self.context.Process(target=_worker, args=(child,), daemon=True)
            self.process.start()
            child.close()
            if not self.conn.poll(STARTUP_S) or self.conn.recv() != "ready":
                raise RuntimeError("the corruption worker did not start")
        self.conn.send(job)
        if not self.conn.poll(timeout_s):
            self.stop()
            return {"error": f"hang: no answer within {timeout_s} s", "clean": False}
        try:
            return dict(self.conn.recv())
        except (EOFError, OSError):
            code = self.process.exitcode
            self.stop()
            return {"error": f"crash: the worker died (exit code {code})", "clean": False}

    def stop(self, politely: bool = False) -> None:
        if self.process is not None and politely and self.process.is_alive():
            self.conn.send(None)
            self.process.join(10)
        if self.process is not None:
            self.process.kill()  # the worker this object started, by its own handle
            self.process.join()
        self.process = None


# -- damages (run in the campaign's process) ------------------------------------------------
def _damage_bytes(path: Path, kind: str, rng: np.random.Generator) -> str:
    data = bytearray(path.read_bytes())
    n = len(data)
    if kind == "truncate":
        keep = int(rng.integers(0, n))
        path.write_bytes(bytes(data[:keep]))
        return f"truncated to {keep} of {n} bytes"
    if kind == "flip":
        spots: list[int] = sorted(rng.integers(0, n, int(rng.integers(1, 9))).tolist())
        for i in spots:
            data[i] ^= int(rng.integers(1, 256))
        path.write_bytes(bytes(data))
        return f"flipped bytes at {spots[:4]}{' …' if len(spots) > 4 else ''}"
    length = min(n, int(rng.integers(16, 4097)))
    start = int(rng.integers(0, n - length + 1))
    data[start : start + length] = bytes(length)
    path.write_bytes(bytes(data))
    return f"zeroed bytes {start}..{start + length}"


def _json_spots(doc: Any, where: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Paths to every value of a JSON document (keys of objects and indices of lists)."""
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else []
    out: list[tuple[Any, ...]] = []
    for key, value in items:
        out += [(*where, key), *_json_spots(value, (*where, key))]
    return out


def _other(value: Any, rng: np.random.Generator) -> Any:
    if isinstance(value, bool):
        return not value
    if isinstance(value, int | float):
        return value * 2 + 1
    if isinstance(value, str):
        return ["wave", "", value + "x", "grasp"][int(rng.integers(4))] if value != "grasp" else "wave"
    return [None, 0, "x", []][int(rng.integers(4))] if value is not None else 0


def _damage_json(path: Path, kind: str, rng: np.random.Generator) -> str:
    doc = json.loads(path.read_text())
    spots = [s for s in _json_spots(doc) if kind == "edit_value" or not isinstance(s[-1], int)]
    spot = spots[int(rng.integers(len(spots)))]
    parent = doc
    for key in spot[:-1]:
        parent = parent[key]
    if kind == "delete_key":
        del parent[spot[-1]]
    else:
        parent[spot[-1]] = _other(parent[spot[-1]], rng)
    path.write_text(json.dumps(doc))
    return f"{kind} at {'/'.join(map(str, spot))}"


def _damage_h5(path: Path, kind: str, rng: np.random.Generator) -> str:
    import h5py

    with h5py.File(path, "a") as f:
        nodes: list[str] = []
        f.visit(nodes.append)
        if kind == "delete_node":
            inside = [n for n in nodes if "/" in n]  # anything under /data
            node = inside[int(rng.integers(len(inside)))]
            del f[node]
            return f"deleted {node}"
        attrs = [(n, a) for n in nodes for a in f[n].attrs]
        node, name = attrs[int(rng.integers(len(attrs)))]
        del f[node].attrs[name]
        return f"deleted attribute {node}.{name}"


def _nan_weights(folder: Path) -> str:
    import torch

    from clapmpc.coarse.checkpoint import load_model, save_model

    model, extra = load_model(folder, "keypoint")
    with torch.no_grad():
        for p in model.parameters():
            p.fill_(float("nan"))
    save_model(model, folder, extra)
    return "every weight NaN (a consistent checkpoint)"


def damage(folder: Path, target: str, rng: np.random.Generator) -> tuple[str, str]:
    """Damage one file of ``folder`` (a copy of the original ``target``); (the file's name, what was done)."""
    files = FILES.get(target) or tuple(sorted(p.name for p in folder.iterdir()))
    name = files[int(rng.integers(len(files)))]
    path = folder / name
    kinds = (*BYTES, *EXTRA.get(path.suffix, ()), *(("nan_weights",) if target == "checkpoint" else ()))
    kind = kinds[int(rng.integers(len(kinds)))]
    if kind == "nan_weights":
        return "keypoint.safetensors", _nan_weights(folder)
    if kind in BYTES:
        return name, f"{name}: {_damage_bytes(path, kind, rng)}"
    done = _damage_json(path, kind, rng) if path.suffix == ".json" else _damage_h5(path, kind, rng)
    return name, f"{name}: {done}"


def classify(target: str, name: str, result: dict[str, Any], original: str) -> str:
    """``clean``, ``identical``, ``rebuilt`` or ``failure`` (see the module docstring)."""
    if "error" in result:
        message = str(result["error"])
        ok = result["clean"] and name in message and "\n" not in message and target != "cache"
        return "clean" if ok else "failure"
    if result["fingerprint"] != original:
        return "failure"
    return "rebuilt" if result["rebuilt"] else "identical"


def run_corruption(tmp_dir: str | Path, budget: int, seed: int = 0) -> dict[str, Any]:
    """``budget`` damaged copies, spread over the targets; the counts of every outcome.

    Returns:
        ``trials``, ``clean``, ``identical``, ``rebuilt``, ``failures``; ``by_target`` (target →
        outcome → count) and ``failed`` (one line per failure: target, damage, what happened).
    """
    root = Path(tmp_dir)
    originals, trials = root / "originals", root / "trials"
    rng = np.random.default_rng(seed)
    worker = _Worker()
    counts: Counter[str] = Counter()
    by_target: dict[str, Counter[str]] = {t: Counter() for t in TARGETS}
    failed: list[str] = []
    try:
        worker.ask(("build", str(originals)), STARTUP_S)
        reference = {t: worker.ask(("read", t, str(originals / t), str(originals)), TIMEOUT_S) for t in TARGETS}
        for t, result in reference.items():
            if "fingerprint" not in result:
                raise RuntimeError(f"the undamaged {t} cannot be read: {result.get('error')}")
        for n in range(budget):
            target = TARGETS[n % len(TARGETS)]
            folder = trials / f"{n:05d}-{target}"
            shutil.copytree(originals / target, folder)
            name, what = damage(folder, target, rng)
            result = worker.ask(("read", target, str(folder), str(originals)), TIMEOUT_S)
            outcome = classify(target, name, result, reference[target]["fingerprint"])
            counts[outcome] += 1
            by_target[target][outcome] += 1
            if outcome == "failure":
                got = result.get("error") or "data differ from the original's, silently"
                failed.append(f"{target}: {what} -> {' '.join(str(got).split())[:300]}")
            shutil.rmtree(folder)
    finally:
        worker.stop(politely=True)
    return {"trials": budget, **{k: counts[k] for k in ("clean", "identical", "rebuilt")},
            "failures": counts["failure"], "by_target": {t: dict(c) for t, c in by_target.items()},
            "failed": failed}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=int, default=200, help="damaged copies")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="clapmpc-corruption-") as tmp:
        print(json.dumps(run_corruption(tmp, args.budget, args.seed), indent=2))


if __name__ == "__main__":
    main()
