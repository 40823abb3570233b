"""Kills at random moments: ``clapmpc collect``, ``eval``, ``study`` and coarse training SIGKILLed, rerun, compared.

For each command, an uninterrupted run writes the reference output. Each kill then starts the
same command on a fresh output path in a subprocess, SIGKILLs its process group after a delay
drawn uniformly over the reference run's duration (so kills land before the output exists, while
it is created, during the work and while results are written), reruns the command to completion
and compares the output with the reference, item by item:

* ``unresumable``: the rerun failed, or its output cannot be read back through the project's
  checked readers;
* ``lost`` / ``duplicated``: items of the reference missing, or an item recorded twice or one the
  reference does not have;
* ``different``: items whose content differs from the reference's (every command here is
  deterministic, so a resumed output must hold the very same items).

What an item is depends on the command (:data:`SUBJECTS`):

* ``collect`` (``clapmpc collect``): an episode of the demonstration file, keyed by its variation
  and seed; its content is its index, checksum (every dataset and attribute) and success;
* ``eval`` (``clapmpc eval`` of the oracle): an episode record of ``episodes.jsonl``, keyed by task,
  level, seed and index; its content is the record less its wall-clock timings, plus the summary's
  per-level and per-task figures;
* ``train`` (:func:`~clapmpc.coarse.train.train_coarse` of the step planner, saving its state every
  2 steps, on the reference collection): each tensor of the final weights, bit for bit;
* ``study`` (``clapmpc study async --quick``: it collects, trains and evaluates inside its cells):
  each cell's result file and ``study.json``'s cells and rows, less their timings.

Run ``python -m clapmpc.eval.reliability.kills --kills 10 --commands collect,eval,train,study --seed 0``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

TASK = "press_button"
RUN_TIMEOUT_S = 600.0  # [s] one run to completion
TRAIN_STEPS = 12
Items = list[tuple[str, str]]
"""An output read back as (key, content digest) pairs, in file order (a key may repeat)."""


@dataclass(frozen=True)
class Subject:
    """A command under test: how to run it into an output path and how to read that output back."""

    name: str
    output: str  # the output's file or folder name
    command: Callable[[Path, Path], list[str]]  # (output path, the reference collection) → argv
    items: Callable[[Path], Items]  # raises ClapmpcError when the output is missing or damaged


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "clapmpc.cli", *args]


def _digest(payload: Any) -> str:
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def episodes_of(path: Path) -> dict[int, dict[str, Any]]:
    """Episode index → its checksum, variation, seed and success, read through the checked readers.

    Raises:
        DatasetError: the file is missing, damaged or not a demonstration file.
    """
    from clapmpc.data.reader import demo_names, open_demos
    from clapmpc.schema import demo as S

    out: dict[int, dict[str, Any]] = {}
    with open_demos(path) as f:
        for name in demo_names(f):
            attrs = f[S.DATA][name].attrs
            out[int(name.removeprefix(S.DEMO_PREFIX))] = {
                "checksum": str(attrs.get(S.CHECKSUM_ATTR, "")),
                "variation": int(attrs["variation"]),
                "seed": int(attrs["seed"]),
                "success": bool(attrs["success"]),
            }
    return out


def _collection_items(path: Path) -> Items:
    return [(f"variation {e['variation']} seed {e['seed']}", _digest([i, e["checksum"], e["success"]]))
            for i, e in sorted(episodes_of(path).items())]  # fmt: skip


def _timing(key: str) -> bool:
    """Whether a record's field is a wall-clock measurement (differs between any two runs) or the machine's."""
    timed = ("seconds", "wall_seconds", "loop_us_per_tick", "realtime_factor", "latency", "machine")
    return key in timed or "_ms_" in key or "_us_" in key


def _untimed(value: Any) -> Any:
    """``value`` without its wall-clock fields, at any depth."""
    if isinstance(value, dict):
        return {k: _untimed(v) for k, v in value.items() if not _timing(k)}
    if isinstance(value, list):
        return [_untimed(v) for v in value]
    return value


def _eval_items(out: Path) -> Items:
    from clapmpc.errors import ClapmpcError
    from clapmpc.eval.harness import SUMMARY_FILE, read_records

    items = [(f"{r['task']} {r['level']} seed {r['eval_seed']} #{r['index']}",
              _digest({k: v for k, v in r.items() if not _timing(k)})) for r in read_records(out)]  # fmt: skip
    summary = out / SUMMARY_FILE
    if summary.is_file():
        try:
            s = json.loads(summary.read_text())
            items.append(("summary", _digest({k: s[k] for k in ("levels", "tasks", "episodes")})))
        except (json.JSONDecodeError, KeyError, TypeError) as exc:
            raise ClapmpcError(f"{summary}: damaged ({exc})") from None
    return items


def _study_items(out: Path) -> Items:
    from clapmpc.eval.studies.runner import CELLS_DIR
    from clapmpc.eval.studies.schema import load_cell, load_study

    items = [(f"cell {p.stem}", _digest(_untimed(load_cell(p).model_dump(mode="json"))))
             for p in sorted((out / CELLS_DIR).glob("*.json"))]  # fmt: skip
    if (out / "study.json").is_file():
        study = load_study(out / "study.json").model_dump(mode="json")
        items.append(("study.json", _digest(_untimed({k: study[k] for k in ("cells", "rows")}))))
    return items


def _weight_items(folder: Path) -> Items:
    from clapmpc.coarse.checkpoint import load_model

    model, _ = load_model(folder, "planner")
    return [(k, hashlib.sha256(v.detach().cpu().numpy().tobytes()).hexdigest()[:16])
            for k, v in model.state_dict().items()]  # fmt: skip


def _train_cmd(out: Path, data: Path) -> list[str]:
    code = ("import sys; from pathlib import Path; from clapmpc.coarse.train import TrainSettings, train_coarse; "
            f"train_coarse(sys.argv[1], 'planner', Path(sys.argv[2]), TrainSettings(steps={TRAIN_STEPS}, "
            "batch_size=8, save_every=2, eval_every=4, threads=1))")  # fmt: skip
    return [sys.executable, "-c", code, str(data), str(out)]


def subjects(episodes: int) -> dict[str, Subject]:
    """The commands the campaign kills, each running ``episodes`` episodes of :data:`TASK`."""
    n = str(episodes)
    return {
        "collect": Subject("collect", "demos.h5",
                           lambda out, _: _cli("collect", "--task", TASK, "--episodes", n, "--out", str(out)),
                           _collection_items),
        "eval": Subject("eval", "run",
                        lambda out, _: _cli("eval", "--tasks", TASK, "--levels", "L1", "--planner", "oracle",
                                            "--episodes", n, "--seeds", "1", "--workers", "1", "--videos", "0",
                                            "--out", str(out)),
                        _eval_items),
        "train": Subject("train", "checkpoint", _train_cmd, _weight_items),
        "study": Subject("study", "study",
                         lambda out, _: _cli("study", "async", "--quick", "--workers", "1", "--out", str(out)),
                         _study_items),
    }  # fmt: skip


def _run(cmd: list[str], log: Path, kill_after: float | None = None) -> tuple[int | None, float]:
    """Run ``cmd`` in a session of its own, its errors appended to ``log``; SIGKILL the session after
    ``kill_after`` [s] (None: let it run to completion).

    Returns:
        The exit status (None when killed) and the wall time [s].
    """
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    t0 = time.perf_counter()
    with open(log, "ab") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, env=env, start_new_session=True)
        try:
            proc.wait(timeout=kill_after if kill_after is not None else RUN_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)  # the session this call started, by its id
            proc.wait()
            return None, time.perf_counter() - t0
    return proc.returncode, time.perf_counter() - t0


def compare(found: Items, reference: dict[str, str]) -> dict[str, int]:
    """``lost``, ``duplicated`` and ``different`` items of ``found`` against ``reference``."""
    seen = Counter(k for k, _ in found)
    content = dict(found)
    return {
        "lost": sum(1 for k in reference if k not in seen),
        "duplicated": sum(1 for k in seen if k not in reference) + sum(n - 1 for n in seen.values() if n > 1),
        "different": sum(1 for k, v in content.items() if k in reference and v != reference[k]),
    }


def _one_kill(subject: Subject, folder: Path, data: Path, delay: float, reference: dict[str, str]) -> dict[str, Any]:
    from clapmpc.errors import ClapmpcError

    folder.mkdir(parents=True, exist_ok=True)
    out = folder / subject.output
    log = folder / "run.log"
    status, _ = _run(subject.command(out, data), log, delay)
    record: dict[str, Any] = {"kill_after_s": round(delay, 2), "killed": status is None,
                              "output_after_kill": out.exists()}  # fmt: skip
    if record["output_after_kill"]:
        try:
            record["items_after_kill"] = len(subject.items(out))
        except ClapmpcError as exc:
            record["unreadable_after_kill"] = str(exc)
    status, _ = _run(subject.command(out, data), log)
    try:
        record |= {"unresumable": status != 0, **compare(subject.items(out), reference)}
    except ClapmpcError as exc:
        record |= {"unresumable": True, "error": str(exc), "lost": len(reference), "duplicated": 0, "different": 0}
    return record


def kill_campaign(subject: Subject, folder: Path, data: Path, kills: int, rng: np.random.Generator) -> dict[str, Any]:
    """An uninterrupted run of ``subject``, then ``kills`` killed and resumed ones compared with it.

    Returns:
        ``kills``, ``items`` (in the reference), ``unresumable``, ``lost``, ``duplicated``,
        ``different`` (summed over the kills), ``before_output`` (kills that came before the output
        existed), ``partial`` (kills that left fewer items than the reference), ``reference_s``
        (the uninterrupted run's wall time) and ``trials`` (one record per kill).
    """
    folder.mkdir(parents=True, exist_ok=True)
    status, duration = _run(subject.command(folder / subject.output, data), folder / "reference.log")
    if status != 0:
        raise RuntimeError(f"the uninterrupted {subject.name} run failed (exit status {status}); see {folder}")
    reference = dict(subject.items(folder / subject.output))
    trials = []
    for n in range(kills):
        delay = float(rng.uniform(0.3, duration))
        trials.append(_one_kill(subject, folder / f"killed_{n}", data, delay, reference))
    totals = {k: int(sum(t[k] for t in trials)) for k in ("unresumable", "lost", "duplicated", "different")}
    return {
        "kills": kills,
        "items": len(reference),
        **totals,
        "before_output": sum(1 for t in trials if t["killed"] and not t["output_after_kill"]),
        "partial": sum(1 for t in trials if t["killed"] and t.get("items_after_kill", len(reference)) < len(reference)),
        "reference_s": round(duration, 1),
        "trials": trials,
    }


def run_kills(
    tmp_dir: str | Path, kills: int, seed: int = 0, episodes: int = 3, commands: tuple[str, ...] = ("collect",)
) -> dict[str, Any]:
    """``kills`` killed and resumed runs of each of ``commands`` (see :func:`subjects`).

    With ``train``, a collection is run once uninterrupted first: it is the training data.

    Returns:
        ``commands``: each command's :func:`kill_campaign` figures; and their totals: ``kills``,
        ``unresumable``, ``lost``, ``duplicated`` and ``different``.
    """
    from clapmpc.errors import UnknownNameError

    chosen = subjects(episodes)
    for name in commands:
        if name not in chosen:
            raise UnknownNameError("killed command", name, list(chosen))
    folder = Path(tmp_dir)
    data = folder / "data" / "demos.h5"
    data.parent.mkdir(parents=True, exist_ok=True)
    if "train" in commands and _run(chosen["collect"].command(data, data), folder / "data.log")[0] != 0:
        raise RuntimeError(f"the collection of the training data failed; see {folder / 'data.log'}")
    rng = np.random.default_rng(seed)
    per = {name: kill_campaign(chosen[name], folder / name, data, kills, rng) for name in commands}
    totals = {k: sum(r[k] for r in per.values()) for k in ("kills", "unresumable", "lost", "duplicated", "different")}
    return {"commands": per, "episodes": episodes, **totals}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=10, help="kills per command")
    names = ", ".join(subjects(1))
    parser.add_argument("--commands", default=names.replace(", ", ","), help=f"comma-separated: {names}")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="clapmpc-kills-") as tmp:
        result = run_kills(tmp, args.kills, args.seed, args.episodes, tuple(args.commands.split(",")))
    text = json.dumps(result, indent=2)
    if args.json is not None:
        args.json.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
