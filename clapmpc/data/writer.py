"""Record demonstrations: the oracle's intents as labels, observations at every key frame."""

from __future__ import annotations

import json
import multiprocessing
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import TYPE_CHECKING

import h5py
import numpy as np

from clapmpc.errors import DatasetError
from clapmpc.schema import demo as S
from clapmpc.sim.env import KeyFrame

if TYPE_CHECKING:
    from clapmpc.robot.model import RobotModel


def _write_keyframe(group: h5py.Group, kf: KeyFrame) -> None:
    obs = group.create_group(S.OBS)
    obs["q"], obs["dq"], obs["gripper"] = kf.obs.q, kf.obs.dq, kf.obs.gripper
    cams = obs.create_group(S.CAMERAS)
    for name, cam in kf.obs.cameras.items():
        c = cams.create_group(name)
        c.create_dataset("rgb", data=cam.rgb, compression="gzip", compression_opts=1)
        c.create_dataset("depth", data=cam.depth.astype(np.float32), compression="gzip", compression_opts=1)
        c.create_dataset("segmentation", data=cam.segmentation, compression="gzip", compression_opts=1)
        c["K"], c["T_world_cam"] = cam.K, cam.T_world_cam
    it = group.create_group(S.INTENT)
    i = kf.intent
    it.attrs["primitive"] = i.primitive.value
    it.attrs["step_text"] = i.step_text
    it.attrs["memory"] = json.dumps(kf.memory)
    it.attrs["referred"] = str(i.metadata.get("referred", ""))
    it["T_world_tcp"] = np.asarray(i.T_world_tcp, dtype=float)
    it["gripper_width"] = np.nan if i.gripper_width is None else float(i.gripper_width)
    it["approach"], it["direction"], it["distance"] = np.asarray(i.approach), np.asarray(i.direction), i.distance
    it["roi"] = np.asarray(i.roi if i.roi is not None else np.full((2, 3), np.nan), dtype=float)


class DemoWriter:
    """Append episodes to a demonstration file; episodes are atomic and resumable."""

    def __init__(self, path: str | Path, robot: str):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.file = h5py.File(self.path, "a")
        except OSError as exc:
            raise DatasetError(f"{self.path}: cannot open as HDF5 ({exc})") from None
        data = self.file.require_group(S.DATA)
        if "robot" in data.attrs and data.attrs["robot"] != robot:
            raise DatasetError(f"{self.path}: holds demonstrations of {data.attrs['robot']!r}, not {robot!r}")
        data.attrs["robot"], data.attrs["format_version"] = robot, S.FORMAT_VERSION
        for name in [k for k in data if k.startswith(S.TMP_PREFIX)]:  # an interrupted episode: drop it
            del data[name]
        self.data = data

    def done(self) -> set[int]:
        """Indices of the episodes already in the file."""
        return {int(k.removeprefix(S.DEMO_PREFIX)) for k in self.data if k.startswith(S.DEMO_PREFIX)}

    def write(
        self, index: int, attrs: dict[str, object], keyframes: list[KeyFrame], proprio: dict[str, np.ndarray]
    ) -> None:
        tmp = f"{S.TMP_PREFIX}{index}"
        if tmp in self.data:
            del self.data[tmp]
        g = self.data.create_group(tmp)
        for key, value in attrs.items():
            g.attrs[key] = value
        kfs = g.create_group(S.KEYFRAMES)
        for k, kf in enumerate(keyframes):
            _write_keyframe(kfs.create_group(str(k)), kf)
        p = g.create_group(S.PROPRIO)
        for key, value in proprio.items():
            p[key] = value
        self.data.move(tmp, f"{S.DEMO_PREFIX}{index}")
        self.file.flush()

    def close(self) -> None:
        self.file.close()


def _record(family_name: str, robot_name: str, level: str, variation: int, seed: int) -> _Recorded:
    """One oracle episode with its key frames and proprioception (run in the parent or a worker)."""
    from clapmpc.robot.model import RobotModel
    from clapmpc.sim.episode import run_episode
    from clapmpc.sim.task_spec import find_family

    if robot_name not in _robots:
        _robots[robot_name] = RobotModel.from_name(robot_name)
    family = find_family(family_name)
    keyframes: list[KeyFrame] = []
    result = run_episode(family, _robots[robot_name], variation, seed, keyframes=keyframes, proprio_hz=S.PROPRIO_HZ)
    attrs = {
        "task": family.family,
        "variation": variation,
        "level": level,
        "seed": seed,
        "instruction": result.instruction,
        "success": result.success,
        "segments": json.dumps(result.segments or {}),
    }
    return attrs, keyframes, result.proprio or {}


_Recorded = tuple[dict[str, object], list[KeyFrame], dict[str, np.ndarray]]
_robots: dict[str, RobotModel] = {}  # built robots, per process


def collect(
    family_name: str,
    robot_name: str,
    level: str,
    episodes: int,
    out: str | Path,
    progress: Callable[[int, int, bool], None] | None = None,
    stop_after: int | None = None,
    workers: int = 1,
) -> dict[str, int]:
    """Record ``episodes`` oracle demonstrations of a family's level; resumes an existing file.

    Episode ``i`` is variation ``i mod V`` with seed ``i div V``, so a resumed collection repeats
    nothing and skips nothing. ``stop_after`` stops after that many new episodes (for tests).
    With ``workers`` > 1 the episodes run in that many processes; only this process writes,
    one whole episode at a time as each arrives, so the file stays atomic per episode and an
    interrupted collection resumes the same way.
    """
    from clapmpc.robot.spec import find_spec
    from clapmpc.sim.task_spec import find_family

    if workers < 1:
        raise DatasetError(f"workers must be at least 1, got {workers}")
    family = find_family(family_name)
    variations = family.variations_at(level)
    find_spec(robot_name)  # an unknown robot fails here, before any work
    writer = DemoWriter(out, robot_name)
    done = writer.done()
    todo = [i for i in range(episodes) if i not in done]
    if stop_after is not None:
        todo = todo[:stop_after]
    jobs = {i: (family_name, robot_name, level, variations[i % len(variations)], i // len(variations)) for i in todo}
    new = successes = 0

    def keep(i: int, recorded: _Recorded) -> None:
        nonlocal new, successes
        attrs, keyframes, proprio = recorded
        writer.write(i, attrs, keyframes, proprio)
        new += 1
        successes += bool(attrs["success"])
        if progress:
            progress(i + 1, episodes, bool(attrs["success"]))

    try:
        if workers == 1:
            for i, job in jobs.items():
                keep(i, _record(*job))
        else:
            # spawn, not fork: a forked child would inherit this process's offscreen GL state
            context = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
                futures = {pool.submit(_record, *job): i for i, job in jobs.items()}
                try:
                    for future in as_completed(futures):
                        keep(futures[future], future.result())
                except BaseException:
                    for future in futures:
                        future.cancel()
                    raise
    finally:
        writer.close()
    return {"written": new, "successes": successes, "already": len(done)}
