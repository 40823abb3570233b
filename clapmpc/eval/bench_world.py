"""``clapmpc bench world``: how fast the perceived collision world refreshes, how close it stays to
the true scene, and whether the fine stage avoiding it alone keeps out of the true objects.

On scenes of every task family (its levels in turn, a new seed per scene), the cloud is captured
once at the robot's start pose (``env.observe`` right after reset). Per scene:

* **refresh**: ``PerceivedWorld.update(obs)`` + the first ``obstacles(None)`` build [ms] (one
  planning tick), one torch thread; also as a ratio to the cameras' fusion alone
  (:func:`~clapmpc.world.perceived.fused_cloud`), timed on the same observation in the same run;
* **conservativeness**: random arm configurations near objects, queried only: per (robot link,
  configuration) with a true distance below :data:`NEAR`, is the distance to the perceived pieces
  (fixtures left out) at most the true one (table left out) + one voxel? And the worst excess [mm];
* **penetration**: the fine stage, given the perceived world alone (fixtures and pieces, no contact
  allowed), driven kinematically (its own command fed back) from home by REACH intents to the
  centres of true obstacles, TCP down; every :data:`CHECK_EVERY` ticks, the true penetration
  (−the smallest distance from a robot link to the true obstacles; the table, a calibrated
  fixture of the perceived world too, left out). The deepest [mm], and how each run ended.

The metrics are pure functions of obstacle lists (:func:`conservativeness`, :func:`penetration_run`),
so a world that misses an object can be checked directly.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import shlex
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from clapmpc.errors import TargetError
from clapmpc.fine.collision import CollisionModel
from clapmpc.fine.obstacles import Obstacle
from clapmpc.fine.stage import FineStage, RobotState, Status
from clapmpc.geometry.se3 import TCP_DOWN
from clapmpc.intent import Intent, Primitive
from clapmpc.robot.model import RobotModel

NEAR = 0.10  # [m] a (link, configuration) sample counts when its true distance is below this
REFRESH_TARGET_MS = 10.0  # [ms] update + first build per planning tick, one core (median)
WITHIN_TARGET = 0.99  # fraction of samples with perceived ≤ true + one voxel
PENETRATION_TARGET_MM = 2.0  # [mm] deepest true penetration while avoiding the perceived world
TIMEOUT = 4.0  # [s] the REACH intents' timeout
CHECK_EVERY = 5  # ticks between two true penetration checks
SEED = 0  # the configurations' and targets' random generator seed (per scene: SEED + its seed)
TRUE, PERCEIVED = "true", "perceived"
TABLE = "table"  # the simulator's table (the cell's calibrated fixture/table)
PIECE_PREFIX = "perceived/"


class LinkDistances:
    """The smallest distance from every robot link to each group of obstacles (``groups``: lists by
    name; renamed ``<group>/<name>``, so groups may share names), from one collision model."""

    def __init__(self, robot: RobotModel, groups: Mapping[str, Sequence[Obstacle]]):
        self.robot = robot
        self.groups = tuple(groups)
        renamed = [dataclasses.replace(o, name=f"{g}/{o.name}") for g, obs in groups.items() for o in obs]
        self.model = CollisionModel(robot, renamed, self_collision=False)
        self.links = tuple(sorted({a for a, _ in self.model.pair_names}))  # none without obstacles
        self._link = np.array([self.links.index(a) for a, _ in self.model.pair_names], dtype=int)
        self._group = np.array([self.groups.index(b.split("/")[1]) for _, b in self.model.pair_names], dtype=int)
        spec = robot.spec.gripper
        self.gripper = spec.open_width if spec is not None else None

    def __call__(self, q_arm: np.ndarray) -> np.ndarray:
        """(groups × links) smallest distances [m] at arm configuration ``q_arm`` (inf: no obstacle)."""
        out = np.full((len(self.groups), len(self.links)), np.inf)
        if len(self._link):
            d = self.model.distances(self.robot.full_q(np.asarray(q_arm, dtype=float), self.gripper))
            np.minimum.at(out, (self._group, self._link), d)
        return out


def near_configurations(
    robot: RobotModel, true_obstacles: Sequence[Obstacle], count: int, rng: np.random.Generator, near: float = NEAR
) -> tuple[list[np.ndarray], int]:
    """Random arm configurations with some link closer than ``near`` [m] to ``true_obstacles``.

    Draws ``robot.random_configuration(rng)`` until ``count`` are kept (at most 300 × ``count``
    draws). Returns the kept configurations and the number of draws.
    """
    if not true_obstacles or count < 1:
        return [], 0
    distances = LinkDistances(robot, {TRUE: true_obstacles})
    kept: list[np.ndarray] = []
    draws = 0
    while len(kept) < count and draws < 300 * count:
        q, draws = robot.random_configuration(rng), draws + 1
        if distances(q).min() < near:
            kept.append(q)
    return kept, draws


@dataclass(frozen=True)
class Conservativeness:
    """Perceived against true distances: ``samples`` (link, configuration) pairs closer than ``near``,
    ``within`` the tolerance of which, the largest perceived − true [mm] (−inf: no sample; inf: no
    perceived obstacle) and its link."""

    samples: int = 0
    within: int = 0
    worst_mm: float = -np.inf
    worst_link: str = ""

    @property
    def fraction(self) -> float:
        """within / samples (1.0 without samples: nothing was missed)."""
        return self.within / self.samples if self.samples else 1.0

    def __add__(self, other: Conservativeness) -> Conservativeness:
        worst = self if self.worst_mm >= other.worst_mm else other
        total = (self.samples + other.samples, self.within + other.within)
        return Conservativeness(*total, worst.worst_mm, worst.worst_link)


def conservativeness(
    robot: RobotModel, true_obstacles: Sequence[Obstacle], perceived_obstacles: Sequence[Obstacle],
    configurations: Sequence[np.ndarray], tolerance: float, near: float = NEAR,
) -> Conservativeness:  # fmt: skip
    """Each link's distance to ``perceived_obstacles`` against its distance to ``true_obstacles``.

    Over the (link, configuration [rad]) samples whose true distance is below ``near`` [m]; a
    perceived distance at most ``tolerance`` [m] (one voxel) beyond the true one is within.
    """
    distances = LinkDistances(robot, {TRUE: true_obstacles, PERCEIVED: perceived_obstacles})
    t, p = distances.groups.index(TRUE), distances.groups.index(PERCEIVED)
    total = Conservativeness()
    for q in configurations:
        d = distances(q)
        close = np.flatnonzero(d[t] < near)
        if not len(close):
            continue
        excess = d[p, close] - d[t, close]
        k = int(np.argmax(excess))
        within = int(np.count_nonzero(excess <= tolerance))
        total += Conservativeness(len(close), within, float(excess[k]) * 1e3, distances.links[close[k]])
    return total


@dataclass(frozen=True)
class PenetrationRun:
    """One REACH run towards a target inside an object.

    ``target``: the true obstacle at whose centre it aims; ``status``: how it ended (a fine-stage
    status, or ``rejected``: target refused); the deepest true penetration and smallest true distance
    seen [mm]; control ticks run."""

    target: str
    status: str
    max_penetration_mm: float
    min_distance_mm: float
    ticks: int


def reach_inside(center: np.ndarray, timeout: float = TIMEOUT) -> Intent:
    """A REACH intent to ``center`` [m], TCP pointing down, timing out after ``timeout`` [s]."""
    T = np.eye(4)
    T[:3, :3] = TCP_DOWN
    T[:3, 3] = center
    return Intent(Primitive.REACH, T, step_text="reach inside an object", timeout=timeout)


def penetration_run(
    stage: FineStage, truth: LinkDistances, target: Obstacle, timeout: float = TIMEOUT, check_every: int = CHECK_EVERY
) -> PenetrationRun:
    """Drive ``stage`` (a fine stage over the world under test) kinematically from the robot's home
    towards the centre of ``target`` [m], checking the true penetration.

    ``truth`` holds the true obstacles (one group). The run ends with a final status (reached,
    blocked, unreachable) or ``timeout`` + 1 s of ticks.
    """
    robot = stage.robot
    stage.reset(robot.home)
    try:
        stage.set_intent(reach_inside(np.asarray(target.T_world_obstacle)[:3, 3], timeout))
    except TargetError:
        return PenetrationRun(target.name, "rejected", 0.0, float(truth(robot.home).min()) * 1e3, 0)
    closest = float(truth(robot.home).min())
    done = (Status.REACHED, Status.BLOCKED, Status.UNREACHABLE)
    limit = int(np.ceil((timeout + 1.0) / stage.dt))
    command = None
    tick = 0
    for tick in range(1, limit + 1):
        state = None if command is None else RobotState(command.q, command.dq, command.gripper_width)
        command = stage.step(state)
        final = command.status in done
        if tick % check_every == 0 or final:
            closest = min(closest, float(truth(command.q).min()))
        if final:
            break
    status = "timeout" if command is None or command.status not in done else str(command.status)
    return PenetrationRun(target.name, status, max(0.0, -closest) * 1e3, closest * 1e3, tick)


@dataclass(frozen=True)
class Scene:
    """One scene of a family: its level, variation and seed."""

    family: str
    level: str
    variation: int
    seed: int


def scene_list(family: Any, count: int) -> list[Scene]:
    """``count`` scenes of ``family``: its levels in turn, each level's variations in turn, seeds 0, 1, …"""
    levels = family.levels()
    out = []
    for k in range(count):
        level = levels[k % len(levels)]
        variations = family.variations_of(level)
        out.append(Scene(family.family, level, variations[(k // len(levels)) % len(variations)], k))
    return out


@dataclass
class SceneResult:
    """The figures of one scene (times in ms, distances in mm)."""

    scene: Scene
    update_ms: list[float] = field(default_factory=list)
    build_ms: list[float] = field(default_factory=list)
    fuse_ms: list[float] = field(default_factory=list)
    pieces: int = 0
    true_obstacles: int = 0
    configs: int = 0
    draws: int = 0
    closeness: Conservativeness = field(default_factory=Conservativeness)
    runs: list[PenetrationRun] = field(default_factory=list)


def measure_scene(robot: RobotModel, scene: Scene, configs: int, targets: int, repeats: int) -> SceneResult:
    """Refresh times, conservativeness and penetration runs of one scene (see the module docstring)."""
    from clapmpc.sim.env import TaskEnv
    from clapmpc.sim.task_spec import find_family
    from clapmpc.world.perceived import PerceivedWorld, fused_cloud

    env = TaskEnv(find_family(scene.family), robot, scene.variation, scene.seed)
    obs = env.observe(cameras=True)  # the robot at its start pose
    world = PerceivedWorld(robot)
    out = SceneResult(scene)
    for _ in range(repeats):
        t0 = time.perf_counter()
        fused_cloud(obs, world.config.lo, world.config.hi)
        out.fuse_ms.append((time.perf_counter() - t0) * 1e3)
        world.update(obs)
        out.update_ms.append(world.update_ms[-1])
        perceived, _ = world.obstacles(None)
        out.build_ms.append(world.update_ms[-1])
    pieces = [o for o in perceived if o.name.startswith(PIECE_PREFIX)]
    true = [o for o in env.obstacles() if o.name != TABLE]
    out.pieces, out.true_obstacles = len(pieces), len(true)
    rng = np.random.default_rng(SEED + scene.seed)
    sampled, out.draws = near_configurations(robot, true, configs, rng)
    out.configs = len(sampled)
    out.closeness = conservativeness(robot, true, pieces, sampled, world.config.resolution)
    if targets and true:
        stage = FineStage(robot, perceived, dt=env.dt)
        truth = LinkDistances(robot, {TRUE: true})
        chosen = rng.choice(len(true), size=min(targets, len(true)), replace=False)
        out.runs = [penetration_run(stage, truth, true[int(k)]) for k in chosen]
    return out


def run_world_bench(
    families: Sequence[str] = (), scenes: int = 3, configs: int = 30, targets: int = 2, repeats: int = 3,
    robot: str = "panda", progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """``scenes`` scenes of each of ``families`` (empty: all), ``configs`` near-object configurations,
    ``targets`` REACH runs and ``repeats`` timed refreshes per scene; returns what ``--json`` writes.

    ``progress`` is called with a short message before each scene.
    """
    import torch

    from clapmpc.sim.task_spec import available_families, find_family

    names = list(families) or sorted(available_families())
    plan = [s for name in names for s in scene_list(find_family(name), scenes)]  # an unknown family fails here
    model = RobotModel.from_name(robot)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        if plan:  # the first refresh of a process pays for imports and caches: not timed
            measure_scene(model, plan[0], 0, 0, 1)
        results = []
        for k, scene in enumerate(plan):
            if progress is not None:
                progress(f"{scene.family} {scene.level} seed {scene.seed} ({k + 1}/{len(plan)})")
            results.append(measure_scene(model, scene, configs, targets, repeats))
    finally:
        torch.set_num_threads(threads)
    rows = [family_row(name, [r for r in results if r.scene.family == name]) for name in names]
    overall = family_row("all", results)
    settings = {"scenes_per_family": scenes, "configs": configs, "targets": targets, "repeats": repeats,
                "near_m": NEAR, "timeout_s": TIMEOUT, "check_every": CHECK_EVERY, "seed": SEED, "robot": robot,
                "torch_threads": 1}  # fmt: skip
    return {
        "rows": rows,
        "overall": overall,
        "targets": check_targets(overall),
        "scenes": [scene_json(r) for r in results],
        "settings": settings,
        "machine": machine(),
        "command": bench_command(families, scenes, configs, targets, repeats),
    }


def family_row(name: str, results: Sequence[SceneResult]) -> dict[str, Any]:
    """One row of the table: the figures of ``results`` (one family's scenes, or all)."""
    refresh = [u + b for r in results for u, b in zip(r.update_ms, r.build_ms, strict=True)]
    fuse = [x for r in results for x in r.fuse_ms]
    closeness = sum((r.closeness for r in results), Conservativeness())
    runs = [run for r in results for run in r.runs]
    statuses = Counter(run.status for run in runs)
    return {
        "family": name,
        "scenes": len(results),
        "update_ms_median": _round(np.median([x for r in results for x in r.update_ms]) if refresh else None, 2),
        "build_ms_median": _round(np.median([x for r in results for x in r.build_ms]) if refresh else None, 2),
        "refresh_ms_median": _round(np.median(refresh) if refresh else None, 2),
        "refresh_ms_max": _round(max(refresh) if refresh else None, 2),
        "fuse_ms_median": _round(np.median(fuse) if fuse else None, 2),
        "refresh_ratio_to_fuse": _round(np.median(refresh) / np.median(fuse) if fuse else None, 2),
        "pieces_median": _round(np.median([r.pieces for r in results]) if results else None, 1),
        "pieces_max": max((r.pieces for r in results), default=0),
        "configs": sum(r.configs for r in results),
        "draws": sum(r.draws for r in results),
        "samples": closeness.samples,
        "within_fraction": round(closeness.fraction, 4),
        "worst_excess_mm": _round(closeness.worst_mm if closeness.samples else None, 1),
        "worst_link": closeness.worst_link,
        "runs": len(runs),
        "max_penetration_mm": _round(max((run.max_penetration_mm for run in runs), default=0.0), 2),
        "statuses": dict(sorted(statuses.items())),
    }


def _round(value: Any, digits: int) -> float | None:
    """``value`` rounded; None for None, NaN or ±inf (JSON has no infinity)."""
    if value is None or not np.isfinite(value):
        return None
    return round(float(value), digits)


REFRESH = f"refresh <= {REFRESH_TARGET_MS:g} ms per planning tick (median, one core)"
WITHIN = f"perceived <= true + 1 voxel for >= {WITHIN_TARGET:.0%} of near samples"
PENETRATION = f"true penetration <= {PENETRATION_TARGET_MM:g} mm"
TARGETS = {
    REFRESH: ("refresh_ms_median", REFRESH_TARGET_MS, False),
    WITHIN: ("within_fraction", WITHIN_TARGET, True),
    PENETRATION: ("max_penetration_mm", PENETRATION_TARGET_MM, False),
}
"""Each target: (the overall row's key, the bound, whether the figure must be at least the bound)."""


def check_targets(overall: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Each target's measured figure and whether it is met (a figure not measured misses it)."""
    out = {}
    for name, (key, bound, at_least) in TARGETS.items():
        value = overall.get(key)
        met = value is not None and (value >= bound if at_least else value <= bound)
        out[name] = {"met": bool(met), "measured": value, "bound": bound}
    return out


def scene_json(result: SceneResult) -> dict[str, Any]:
    """One scene's figures (for the JSON's ``scenes``; times rounded to 0.01 ms)."""
    out = dataclasses.asdict(result)
    out.update(out.pop("scene"), **out.pop("closeness"))
    for key in ("update_ms", "build_ms", "fuse_ms"):
        out[key] = [round(x, 2) for x in out[key]]
    out["worst_mm"] = _round(result.closeness.worst_mm if result.closeness.samples else None, 1)
    return out


def machine() -> dict[str, Any]:
    return {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(), "load_average": [round(x, 2) for x in os.getloadavg()]}  # fmt: skip


def bench_command(families: Sequence[str], scenes: int, configs: int, targets: int, repeats: int) -> str:
    """The ``clapmpc bench world`` command line of these settings."""
    args = ["clapmpc", "bench", "world"]
    if families:
        args += ["--families", ",".join(families)]
    args += ["--scenes", str(scenes), "--configs", str(configs), "--targets", str(targets), "--repeats", str(repeats)]
    return shlex.join(args)
