"""Kills at random moments: ``clapmpc collect`` (and coarse training) SIGKILLed, rerun, compared.

For collection, a reference file is written by one uninterrupted ``clapmpc collect``. Each kill
then starts the same command on a fresh path in a subprocess, SIGKILLs its process group after a
delay drawn uniformly over the reference run's duration (so kills land before the file exists,
while it is created, during episodes and while they are written), reruns the command to
completion and compares the file with the reference:

* ``unresumable``: the rerun failed, or the file cannot be read back (``open_demos`` and
  ``demo_names``, which check every episode against its checksum);
* ``lost`` / ``duplicated``: episodes of the reference missing, or an episode (its variation and
  seed) recorded twice or beyond the episodes asked for;
* ``different``: episodes whose checksum (their every dataset and attribute) differs from the
  reference's (collection is deterministic, so a resumed file must hold the very same episodes).

For training (``train_kills``), :func:`~clapmpc.coarse.train.train_coarse` of the step planner runs
in a subprocess, saving its state every 2 steps; each kill reruns it to completion and compares
the final weights with an uninterrupted run's (``train_unresumable``, ``train_different``).

Run ``python -m clapmpc.eval.reliability.kills --kills 10 --seed 0``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

TASK = "press_button"
RUN_TIMEOUT_S = 600.0  # [s] one run to completion
TRAIN_STEPS = 12


def _collect_cmd(out: Path, episodes: int) -> list[str]:
    return [sys.executable, "-m", "clapmpc.cli", "collect", "--task", TASK, "--episodes", str(episodes),
            "--out", str(out)]  # fmt: skip


def _train_cmd(data: Path, out: Path) -> list[str]:
    code = ("import sys; from pathlib import Path; from clapmpc.coarse.train import TrainSettings, train_coarse; "
            f"train_coarse(sys.argv[1], 'planner', Path(sys.argv[2]), TrainSettings(steps={TRAIN_STEPS}, "
            "batch_size=8, save_every=2, eval_every=4, threads=1))")  # fmt: skip
    return [sys.executable, "-c", code, str(data), str(out)]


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


def compare(found: dict[int, dict[str, Any]], reference: dict[int, dict[str, Any]]) -> dict[str, int]:
    """``lost``, ``duplicated`` and ``different`` episodes of ``found`` against ``reference``."""
    seen = Counter((e["variation"], e["seed"]) for e in found.values())
    extra = [i for i in found if i not in reference]
    return {
        "lost": sum(1 for i in reference if i not in found),
        "duplicated": len(extra) + sum(n - 1 for n in seen.values() if n > 1),
        "different": sum(1 for i, e in found.items() if i in reference and e != reference[i]),
    }


def _collect_kill(folder: Path, n: int, episodes: int, delay: float, reference: dict[int, Any]) -> dict[str, Any]:
    from clapmpc.errors import ClapmpcError

    path = folder / f"killed_{n}.h5"
    log = path.with_suffix(".log")
    status, _ = _run(_collect_cmd(path, episodes), log, delay)
    record: dict[str, Any] = {"kill_after_s": round(delay, 2), "killed": status is None,
                              "file_after_kill": path.exists()}  # fmt: skip
    if record["file_after_kill"]:
        try:
            record["episodes_after_kill"] = len(episodes_of(path))
        except ClapmpcError as exc:
            record["unreadable_after_kill"] = str(exc)
    status, _ = _run(_collect_cmd(path, episodes), log)
    try:
        found = episodes_of(path)
        record |= {"unresumable": status != 0, **compare(found, reference)}
    except ClapmpcError as exc:
        record |= {"unresumable": True, "error": str(exc), "lost": len(reference), "duplicated": 0, "different": 0}
    return record


def _weights(folder: Path) -> dict[str, Any]:
    from clapmpc.coarse.checkpoint import load_model

    model, _ = load_model(folder, "planner")
    return {k: v.clone() for k, v in model.state_dict().items()}


def _train_kills(folder: Path, data: Path, kills: int, rng: np.random.Generator) -> dict[str, Any]:
    """``kills`` interrupted trainings on ``data``, each rerun and compared with an uninterrupted one."""
    import torch

    from clapmpc.errors import ClapmpcError

    log = folder / "train.log"
    status, duration = _run(_train_cmd(data, folder / "train_reference"), log)
    if status != 0:
        raise RuntimeError(f"the uninterrupted training failed (exit status {status})")
    reference = _weights(folder / "train_reference")
    out: Counter[str] = Counter()
    for n in range(kills):
        out_dir = folder / f"train_killed_{n}"
        _run(_train_cmd(data, out_dir), log, float(rng.uniform(0.5, duration)))
        status, _ = _run(_train_cmd(data, out_dir), log)
        try:
            weights = _weights(out_dir)
            same = weights.keys() == reference.keys() and all(torch.equal(weights[k], reference[k]) for k in weights)
            out["train_unresumable"] += status != 0
            out["train_different"] += not same
        except ClapmpcError:
            out["train_unresumable"] += 1
    return {"train_kills": kills, "train_unresumable": out["train_unresumable"],
            "train_different": out["train_different"]}  # fmt: skip


def run_kills(
    tmp_dir: str | Path, kills: int, seed: int = 0, episodes: int = 3, train_kills: int = 0
) -> dict[str, Any]:
    """``kills`` killed and resumed collections of ``episodes`` episodes (and ``train_kills`` trainings).

    Returns:
        ``kills``, ``episodes``, ``unresumable``, ``lost``, ``duplicated``, ``different`` (summed
        over the kills), ``before_file`` (kills that came before the file existed),
        ``mid_collection`` (kills that left a file with fewer episodes than asked for),
        ``reference_s`` (the uninterrupted run's wall time), ``trials`` (one record per kill) and,
        with ``train_kills``, ``train_kills``, ``train_unresumable``, ``train_different``.
    """
    folder = Path(tmp_dir)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    status, duration = _run(_collect_cmd(folder / "reference.h5", episodes), folder / "reference.log")
    if status != 0:
        raise RuntimeError(f"the uninterrupted `clapmpc collect` failed (exit status {status})")
    reference = episodes_of(folder / "reference.h5")
    trials = [_collect_kill(folder, n, episodes, float(rng.uniform(0.3, duration)), reference) for n in range(kills)]
    totals = {k: int(sum(t[k] for t in trials)) for k in ("unresumable", "lost", "duplicated", "different")}
    result: dict[str, Any] = {
        "kills": kills,
        "episodes": episodes,
        **totals,
        "before_file": sum(1 for t in trials if t["killed"] and not t["file_after_kill"]),
        "mid_collection": sum(1 for t in trials if t["killed"] and t.get("episodes_after_kill", episodes) < episodes),
        "reference_s": round(duration, 1),
        "trials": trials,
    }
    if train_kills:
        result |= _train_kills(folder, folder / "reference.h5", train_kills, rng)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=10, help="killed collections")
    parser.add_argument("--train-kills", type=int, default=0, help="killed trainings")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="clapmpc-kills-") as tmp:
        result = run_kills(tmp, args.kills, args.seed, args.episodes, args.train_kills)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
