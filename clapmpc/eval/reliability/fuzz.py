"""Spec mutation fuzzing: the project's own robot and task files, mutated at random, through its loaders.

Each trial takes a base file (``robots/panda/robot.toml``, ``robots/ur5/robot.toml`` with its
gripper URDF, or one of ``tasks/*.toml``), applies a mutation (sometimes two) from
:mod:`~clapmpc.eval.reliability.fuzz_mutations` and :mod:`~clapmpc.eval.reliability.fuzz_specific`,
writes the result into a folder of its own and loads it as the project does: a robot through
``RobotModel.from_spec(load_spec(path))`` (the spec, then the URDF cross-checks), a task through
``load_family(path)``. What loads is then used, cheaply: a robot holds its home pose in MuJoCo for
25 steps, its FK is evaluated and it is placed in an empty tabletop scene; a task builds one
variation's scene with the panda (``TaskEnv``), asks the oracle for its first intent, steps the
scene 10 times and judges its success.

Outcomes, per trial:

* ``rejected``: a clean :class:`~clapmpc.errors.ClapmpcError` at load (good);
* ``accepted``: loaded and worked (good, unless the mutation made the spec meaningless:
  ``accepted_nonsense``, a FAILURE);
* ``rejected_late``: loaded, then a clean error on use (not a failure, but a meaningless
  mutation seen only then counts as missed at load);
* FAILURES: ``traceback`` (any other exception, at load or on use), ``broken`` (accepted, then
  non-finite joints or FK, or an unrendered instruction), ``crash`` (the worker process died) and
  ``hang`` (no answer within ``timeout_s``; the worker is killed and restarted).

Trials run in one worker process (restarted after a crash or a hang), so that neither stops the
campaign. Run a campaign with ``python -m clapmpc.eval.reliability.fuzz --budget 2000 --seed 0``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import shutil
import tempfile
import time
import tomllib
import traceback
from collections import Counter
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from clapmpc.eval.reliability.fuzz_mutations import EITHER, GENERIC, HARMLESS, MEANINGLESS, Mutation, pick, toml_text
from clapmpc.eval.reliability.fuzz_specific import ROBOT, TASK, path_outside

ROOT = Path(__file__).resolve().parents[3]
ROBOT_BASES = ("panda", "ur5")
FAILURES = ("crash", "hang", "traceback", "broken", "accepted_nonsense")
SEVERITY = {name: k for k, name in enumerate((*FAILURES, "rejected_late"))}
STARTUP_S = 180.0  # [s] for a fresh worker to import the simulators and build the panda
SECOND_MUTATION = 0.2  # the share of trials that stack a second mutation on the first


# -- the worker process -------------------------------------------------------------------------
def _worker(conn: Any) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from clapmpc.robot.model import RobotModel

    panda = RobotModel.from_name("panda")
    conn.send("ready")
    while True:
        job = conn.recv()
        if job is None:
            return
        conn.send(_trial(job, panda))


def _failure(stage: str, exc: BaseException) -> dict[str, Any]:
    from clapmpc.errors import ClapmpcError

    frames = traceback.extract_tb(exc.__traceback__)
    where = f"{Path(frames[-1].filename).name}:{frames[-1].lineno}" if frames else ""
    return {"stage": stage, "clean": isinstance(exc, ClapmpcError), "error": f"{type(exc).__name__}: "
            f"{' '.join(str(exc).split())[:300]}", "where": where}  # fmt: skip


def _trial(job: tuple[str, str, int], panda: Any) -> dict[str, Any]:
    """Load the spec at ``path`` (``target``: robot or task), then use it; what happened."""
    from clapmpc.robot.model import RobotModel
    from clapmpc.robot.spec import load_spec
    from clapmpc.sim.task_spec import load_family

    target, path, pick_variation = job
    try:
        loaded: Any = RobotModel.from_spec(load_spec(path)) if target == "robot" else load_family(path)
    except Exception as exc:  # everything is classified: a clean error, or a traceback
        return _failure("load", exc)
    try:
        problem = _use_robot(loaded) if target == "robot" else _use_task(loaded, panda, pick_variation)
    except Exception as exc:
        return _failure("use", exc)
    return {"stage": "use", "clean": True, "broken": problem} if problem else {"stage": "ok"}


def _use_robot(robot: Any) -> str | None:
    import mujoco

    from clapmpc.robot.mujoco_robot import MujocoRobot
    from clapmpc.sim.scene import SceneBuilder

    sim = MujocoRobot(robot)
    sim.set_state(robot.home)
    for _ in range(25):
        sim.command_arm(robot.home)
        mujoco.mj_step(sim.model, sim.data)
    if not np.all(np.isfinite(sim.q_arm)) or not np.all(np.isfinite(robot.tcp_pose(robot.home))):
        return "non-finite joints or TCP pose at home"
    SceneBuilder(robot).build()
    return None


def _use_task(family: Any, panda: Any, pick_variation: int) -> str | None:
    from clapmpc.sim.env import TaskEnv
    from clapmpc.sim.oracle import OraclePlanner

    env = TaskEnv(family, panda, pick_variation % len(family.variations), 0)
    oracle = OraclePlanner(env)
    oracle.reset(env.task.instruction)
    oracle.plan(env.observe())  # the first intent: the scene's entities as the oracle reads them
    for _ in range(10):
        env.step(panda.home, None, None)
    env.success()
    env.obstacles()
    texts = (env.task.instruction, *env.task.step_texts)
    if any("{" in t or "}" in t or not t.strip() for t in texts) or not np.all(np.isfinite(env.sim.q_arm)):
        return f"unrendered or empty texts {texts}, or non-finite joints"
    return None


class _Runner:
    """One worker process that runs trials; it is killed and restarted after a hang or a crash."""

    def __init__(self, timeout_s: float):
        self.timeout_s = timeout_s
        self.context = mp.get_context("spawn")
        self.process: Any = None
        self.conn: Any = None

    def _start(self) -> None:
        self.conn, child = self.context.Pipe()
        self.process = self.context.Process(target=_worker, args=(child,), daemon=True)
        self.process.start()
        child.close()
        if not self.conn.poll(STARTUP_S) or self.conn.recv() != "ready":
            raise RuntimeError("the fuzzing worker did not start")

    def _stop(self) -> None:
        if self.process is not None:
            self.process.kill()  # the worker this runner started, by its own handle
            self.process.join()
        self.process = None

    def run(self, job: tuple[str, str, int]) -> dict[str, Any]:
        if self.process is None or not self.process.is_alive():
            self._start()
        self.conn.send(job)
        if not self.conn.poll(self.timeout_s):
            self._stop()
            return {"stage": "hang", "error": f"no answer within {self.timeout_s} s"}
        try:
            return dict(self.conn.recv())
        except (EOFError, OSError):
            code = self.process.exitcode if self.process is not None else None
            self._stop()
            return {"stage": "crash", "error": f"the worker died (exit code {code})"}

    def close(self) -> None:
        if self.process is not None and self.process.is_alive():
            self.conn.send(None)
            self.process.join(10)
        self._stop()


# -- the campaign -------------------------------------------------------------------------------
def _bases() -> dict[str, list[tuple[str, dict[str, Any], Path]]]:
    robots = [(n, tomllib.loads((ROOT / "robots" / n / "robot.toml").read_text()), ROOT / "robots" / n)
              for n in ROBOT_BASES]  # fmt: skip
    tasks = [(p.stem, tomllib.loads(p.read_text()), p.parent) for p in sorted((ROOT / "tasks").glob("*.toml"))]
    return {"robot": robots, "task": tasks}


def _outside() -> dict[str, str]:
    """Real files outside any trial folder, for paths that point out of the spec's folder."""
    from clapmpc.robot.urdf import package_file

    found = package_file("example-robot-data", "robots/panda_description/urdf/panda.urdf")
    urdf = str(found[1]) if found else "/etc/hosts"
    return {"urdf": urdf, "attach": str(ROOT / "robots" / "ur5" / "gripper.urdf")}


def _mutate(target: str, data: dict[str, Any], rng: np.random.Generator, outside: dict[str, str]) -> list[Mutation]:
    extra: list[Callable[[dict[str, Any], np.random.Generator], Mutation | None]]
    extra = [*ROBOT, partial(path_outside, outside=outside)] if target == "robot" else list(TASK)
    catalogue = GENERIC + extra
    done: list[Mutation] = []
    while not done or (len(done) == 1 and done[0].data is not None and rng.random() < SECOND_MUTATION):
        current = done[-1].data if done else data
        for _ in range(50):
            try:
                mutation = catalogue[int(rng.integers(len(catalogue)))](current or data, rng)
            except (LookupError, TypeError, AttributeError, ValueError):
                mutation = None  # a specific mutation that does not apply to an already mutated spec
            if mutation is not None:
                done.append(mutation)
                break
        else:
            break
    return done


def _label(mutations: list[Mutation], base: dict[str, Any]) -> str:
    """The label of a stack: the last mutation's if meaningless (it sees the final spec), else the safest.

    A stack that gives the base spec back (a swap undone) is harmless.
    """
    if mutations[-1].data is not None and mutations[-1].data == base:
        return HARMLESS
    if mutations[-1].label == MEANINGLESS:
        return MEANINGLESS
    return HARMLESS if all(m.label == HARMLESS for m in mutations) else EITHER


def _write(folder: Path, target: str, base: str, base_dir: Path, mutations: list[Mutation], outside: dict[str, str]
           ) -> Path:  # fmt: skip
    folder.mkdir(parents=True)
    last = mutations[-1]
    text = last.text if last.text is not None else toml_text(last.data or {})
    path = folder / ("robot.toml" if target == "robot" else f"{base}.toml")
    path.write_text(text)
    if target == "robot":
        for extra in base_dir.iterdir():
            if extra.is_file() and extra.suffix != ".toml":
                shutil.copy(extra, folder / extra.name)
    if any(m.link_outside for m in mutations):
        (folder / "link.urdf").symlink_to(outside["attach" if target == "robot" and "attach" in text else "urdf"])
    return path


def _outcome(result: dict[str, Any], label: str) -> str:
    stage = result["stage"]
    if stage in ("hang", "crash"):
        return stage
    if not result.get("clean", True):
        return "traceback"
    if result.get("broken"):
        return "broken"
    if stage == "load":
        return "rejected"
    if stage == "use":
        return "rejected_late"
    return "accepted_nonsense" if label == MEANINGLESS else "accepted"


def run_fuzz(
    budget: int,
    seed: int,
    tmp_dir: str | Path,
    targets: tuple[str, ...] = ("robot", "task"),
    timeout_s: float = 30.0,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Run ``budget`` mutated specs (round robin over ``targets``) from ``seed``; the counts and worst examples.

    Trial folders are written in a new folder under ``tmp_dir``; those of failures (and of meaningless specs not
    refused at load) are kept for inspection, the others removed.
    """
    Path(tmp_dir).mkdir(parents=True, exist_ok=True)
    tmp_dir = Path(tempfile.mkdtemp(prefix=f"fuzz-seed{seed}-", dir=tmp_dir))  # a campaign's own folder
    rng = np.random.default_rng(seed)
    bases, outside = _bases(), _outside()
    runner = _Runner(timeout_s)
    trials: list[dict[str, Any]] = []
    start = time.perf_counter()
    try:
        for k in range(budget):
            target = targets[k % len(targets)]
            base, data, base_dir = pick(rng, bases[target])
            mutations = _mutate(target, data, rng, outside)
            label = _label(mutations, data)
            folder = tmp_dir / f"{k:05d}_{target}_{base}"
            path = _write(folder, target, base, base_dir, mutations, outside)
            result = runner.run((target, str(path), int(rng.integers(1 << 30))))
            outcome = _outcome(result, label)
            trials.append({"outcome": outcome, "target": target, "base": base, "label": label,
                           "kinds": [m.kind for m in mutations], "what": "; ".join(m.what for m in mutations)[:300],
                           "error": result.get("error") or result.get("broken"), "where": result.get("where"),
                           "folder": str(folder)})  # fmt: skip
            if outcome not in FAILURES and not (label == MEANINGLESS and outcome != "rejected"):
                shutil.rmtree(folder, ignore_errors=True)
            if progress is not None:
                progress(k + 1, budget)
    finally:
        runner.close()
    return summarize(trials, budget=budget, seed=seed, seconds=time.perf_counter() - start)


def summarize(trials: list[dict[str, Any]], **about: Any) -> dict[str, Any]:
    """Counts per outcome (overall, per target, per mutation kind), the meaningless and harmless tallies, the worst."""
    meaningless = [t for t in trials if t["label"] == MEANINGLESS]
    caught = sum(t["outcome"] == "rejected" for t in meaningless)
    harmless = [t for t in trials if t["label"] == HARMLESS]
    worst = sorted((t for t in trials if t["outcome"] in SEVERITY and (t["outcome"] != "rejected_late"
                                                                        or t["label"] == MEANINGLESS)),
                   key=lambda t: SEVERITY[t["outcome"]])  # fmt: skip
    by_kind: dict[str, Counter[str]] = {}
    for t in trials:
        by_kind.setdefault(t["kinds"][-1], Counter())[t["outcome"]] += 1
    targets = sorted({t["target"] for t in trials})
    by_target = {g: dict(Counter(t["outcome"] for t in trials if t["target"] == g)) for g in targets}
    return {
        **about,
        "trials": len(trials),
        "outcomes": dict(Counter(t["outcome"] for t in trials)),
        "by_target": by_target,
        "by_kind": {k: dict(v) for k, v in sorted(by_kind.items())},
        "failures": sum(t["outcome"] in FAILURES for t in trials),
        "meaningless": {
            "total": len(meaningless),
            "caught_at_load": caught,
            "caught_later": sum(t["outcome"] == "rejected_late" for t in meaningless),
            "caught_fraction": round(caught / len(meaningless), 4) if meaningless else 1.0,
        },
        "harmless": {
            "total": len(harmless),
            "accepted": sum(t["outcome"] == "accepted" for t in harmless),
            "refused": [t for t in harmless if t["outcome"] != "accepted"][:5],
        },
        "worst": worst[:12],
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Spec mutation fuzzing of the robot and task files.")
    parser.add_argument("--budget", type=int, default=2000, help="mutated specs, round robin over the targets")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--targets", default="robot,task", help="robot, task or both (comma-separated)")
    parser.add_argument("--timeout", type=float, default=30.0, help="seconds before a trial counts as a hang")
    parser.add_argument("--out", type=Path, default=None, help="keep the trial folders here (default: a temp folder)")
    parser.add_argument("--json", type=Path, default=None, help="also write the summary here")
    args = parser.parse_args(argv)
    if args.budget < 1 or args.seed < 0 or not args.timeout > 0:
        parser.error("--budget ≥ 1, --seed ≥ 0 and --timeout > 0 expected")
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        summary = run_fuzz(args.budget, args.seed, out, tuple(args.targets.split(",")), args.timeout)
    text = json.dumps(summary, indent=2)
    if args.json is not None:
        args.json.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
