"""``clapmpc bench reliability``: the project's fault-and-fuzz suite at a chosen budget.

Four campaigns, each in :mod:`clapmpc.eval.reliability`, sized by one ``budget``:

* **fuzz** (``budget`` mutated robot and task files, half each): tracebacks, hangs, and the share of
  meaningless mutations caught at load (targets: 0, 0, ≥ 99 %);
* **corruption** (``budget`` damaged demonstration files, checkpoints, training states and JSON
  files): failures, i.e. a raw exception or silently different data (target 0);
* **kills** (``max(1, budget // 100)`` SIGKILLed and resumed runs of each of ``collect``, ``eval``
  ``study`` and training): unresumable outputs, lost, duplicated or different records (target 0 of each);
* **soak** (``budget`` random targets per IK backend, Cartesian and joint-space, some inside
  obstacles): joint-limit violations, non-finite commands, the deepest penetration (targets 0, 0,
  ≤ 1 mm).

The CI runs the same campaigns at small fixed budgets (``tests/reliability``).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable, Sequence
from typing import Any

PENETRATION_TARGET_M = 0.001
CAUGHT_TARGET = 0.99
BACKENDS = ("pinocchio", "mink", "placo")
KILLED_COMMANDS = ("collect", "eval", "train", "study")


def run_reliability(
    budget: int, seed: int = 0, campaigns: Sequence[str] = ("fuzz", "corruption", "kills", "soak"),
    robot: str = "panda", progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Each campaign at ``budget`` (see the module docstring); its figures, targets and wall time."""
    out: dict[str, Any] = {"budget": budget, "seed": seed, "campaigns": {}, "targets": {}}
    with tempfile.TemporaryDirectory(prefix="clapmpc-reliability-") as tmp:
        for name in campaigns:
            if progress is not None:
                progress(name)
            t0 = time.perf_counter()
            figures = _CAMPAIGNS[name](budget, seed, tmp, robot)
            figures["wall_s"] = round(time.perf_counter() - t0, 1)
            out["campaigns"][name] = figures
            out["targets"].update(_targets(name, figures))
    return out


def _fuzz(budget: int, seed: int, tmp: str, robot: str) -> dict[str, Any]:
    from clapmpc.eval.reliability.fuzz import run_fuzz

    r = run_fuzz(budget, seed, tmp)
    caught = r["meaningless"]
    return {"trials": r["trials"], "outcomes": r["outcomes"], "failures": r["failures"],
            "meaningless_caught": caught["caught_fraction"], "meaningless": caught["total"]}  # fmt: skip


def _corruption(budget: int, seed: int, tmp: str, robot: str) -> dict[str, Any]:
    from clapmpc.eval.reliability.corruption import run_corruption

    r = run_corruption(tmp, budget, seed)
    return {k: r[k] for k in ("trials", "clean", "identical", "rebuilt", "failures")}


def _kills(budget: int, seed: int, tmp: str, robot: str) -> dict[str, Any]:
    from clapmpc.eval.reliability.kills import run_kills

    r = run_kills(f"{tmp}/kills", max(1, budget // 100), seed, commands=KILLED_COMMANDS)
    per = {name: {k: c[k] for k in ("kills", "items", "unresumable", "lost", "duplicated", "different",
                                    "before_output", "partial", "reference_s")}
           for name, c in r["commands"].items()}  # fmt: skip
    return {k: r[k] for k in ("kills", "unresumable", "lost", "duplicated", "different")} | {"commands": per}


def _soak(budget: int, seed: int, tmp: str, robot: str) -> dict[str, Any]:
    from clapmpc.eval.reliability.soak import soak

    rows = {}
    for backend in BACKENDS:
        r = soak(robot, backend, budget, seed)
        rows[backend] = {k: r[k] for k in ("targets", "refused", "failure_count", "joint_limit_violations",
                                           "non_finite_commands", "penetration", "statuses")}  # fmt: skip
    return {"backends": rows}


_CAMPAIGNS: dict[str, Callable[[int, int, str, str], dict[str, Any]]] = {
    "fuzz": _fuzz, "corruption": _corruption, "kills": _kills, "soak": _soak,
}  # fmt: skip


def _targets(name: str, f: dict[str, Any]) -> dict[str, dict[str, Any]]:
    def target(met: bool, measured: Any, bound: Any) -> dict[str, Any]:
        return {"met": bool(met), "measured": measured, "bound": bound}

    if name == "fuzz":
        caught = f["meaningless_caught"]
        return {
            "fuzz: 0 tracebacks or hangs": target(f["failures"] == 0, f["failures"], 0),
            "fuzz: >= 99 % of meaningless specs caught at load": target(caught >= CAUGHT_TARGET, caught, CAUGHT_TARGET),
        }
    if name == "corruption":
        return {"corruption: 0 raw errors or silent changes": target(f["failures"] == 0, f["failures"], 0)}
    if name == "kills":
        bad = f["unresumable"] + f["lost"] + f["duplicated"] + f["different"]
        return {"kills: 0 unresumable files, lost or duplicated records": target(bad == 0, bad, 0)}
    out = {}
    for backend, r in f["backends"].items():
        bad = r["joint_limit_violations"] + r["non_finite_commands"] + r["failure_count"]
        out[f"soak {backend}: 0 limit violations, NaN commands or errors"] = target(bad == 0, bad, 0)
        out[f"soak {backend}: penetration <= 1 mm"] = target(
            r["penetration"] <= PENETRATION_TARGET_M, round(1e3 * r["penetration"], 2), 1.0
        )
    return out
