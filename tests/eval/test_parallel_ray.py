"""The parallel seam's Ray backend on a local Ray of 2 CPUs: the records of the process backend."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from clapmpc.eval.harness import EPISODES_FILE, EvalConfig, read_records, run_eval
from clapmpc.eval.parallel import run_jobs
from tests.eval.test_parallel import _fail, _init, _square
from tests.helpers import strip_timings

ray = pytest.importorskip("ray")
ROOT = Path(__file__).parents[2]
CONFIG = EvalConfig(tasks=("press_button",), levels=("L1",), episodes=2, seeds=1, workers=2, videos=0)


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    """One local Ray for the module; its workers import this checkout's tests too."""
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    before = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = path
    os.environ.pop("RAY_ADDRESS", None)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield
    finally:
        ray.shutdown()
        if before is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = before


def test_every_job_once_on_initialized_actors(local_ray: None) -> None:
    results = dict((job, out[0]) for job, out in run_jobs(_square, list(range(5)), _init, (7,), 2, "ray"))
    assert results == {x: x * x + 7 for x in range(5)}
    with pytest.raises(RuntimeError, match=r"^job \d$"):  # the job's own error, as the process backend raises it
        list(run_jobs(_fail, [1, 2], workers=2, backend="ray"))


def test_an_evaluation_gives_the_records_of_the_process_backend(local_ray: None, tmp_path: Path) -> None:
    run_eval(CONFIG, tmp_path / "process")
    ray_config = EvalConfig(**{**CONFIG.__dict__, "backend": "ray"})
    summary = run_eval(ray_config, tmp_path / "ray")
    assert summary["episodes"] == 2
    assert strip_timings(read_records(tmp_path / "ray")) == strip_timings(read_records(tmp_path / "process"))


@pytest.mark.slow
def test_a_killed_ray_evaluation_resumes_without_lost_or_duplicated_records(tmp_path: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("RAY_ADDRESS", None)
    args = [sys.executable, "-m", "clapmpc.cli", "eval", "--tasks", "press_button", "--levels", "L1,L2",
            "--episodes", "2", "--seeds", "1", "--workers", "2", "--videos", "0", "--backend", "ray"]  # fmt: skip
    run = subprocess.Popen([*args, "--out", str(tmp_path / "killed")], env=env, start_new_session=True,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    episodes = tmp_path / "killed" / EPISODES_FILE
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and (not episodes.is_file() or not episodes.read_text().strip()):
        time.sleep(0.5)
    os.killpg(run.pid, signal.SIGKILL)  # the driver and its Ray with it
    run.wait()
    first = read_records(tmp_path / "killed")
    assert 1 <= len(first) < 4
    done = subprocess.run([*args, "--out", str(tmp_path / "killed")], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    subprocess.run([*args, "--out", str(tmp_path / "whole")], env=env, check=True, capture_output=True)
    resumed = read_records(tmp_path / "killed")
    keys = [(r["level"], r["index"]) for r in resumed]
    assert len(keys) == len(set(keys)) == 4
    assert strip_timings(resumed) == strip_timings(read_records(tmp_path / "whole"))
    assert json.loads((tmp_path / "killed" / "summary.json").read_text())["episodes"] == 4
