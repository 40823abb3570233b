"""``bench world``: a tiny run through the command, and the metrics on worlds known to be right or wrong."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from clapmpc.eval.bench_world import (
    TARGETS,
    WITHIN,
    Conservativeness,
    LinkDistances,
    check_targets,
    conservativeness,
    near_configurations,
    penetration_run,
)
from clapmpc.fine.obstacles import Obstacle
from clapmpc.fine.stage import FineStage
from clapmpc.robot.model import RobotModel
from tests.helpers import clapmpc

ROW_KEYS = {"family", "scenes", "update_ms_median", "build_ms_median", "refresh_ms_median", "refresh_ms_max",
            "fuse_ms_median", "refresh_ratio_to_fuse", "pieces_median", "pieces_max", "configs", "samples",
            "within_fraction", "worst_excess_mm", "runs", "max_penetration_mm", "statuses"}  # fmt: skip
BLOCK = Obstacle.box("obj/block", (0.06, 0.06, 0.06), (0.5, 0.0, 0.03))
POST = Obstacle.box("obj/post", (0.05, 0.05, 0.30), (0.45, -0.25, 0.15))
VOXEL = 0.01


@pytest.fixture(scope="module")
def near(panda: RobotModel) -> list[np.ndarray]:
    """Configurations near the block or the post."""
    kept, draws = near_configurations(panda, [BLOCK, POST], 8, np.random.default_rng(0))
    assert len(kept) == 8 and draws >= 8
    return kept


def test_a_tiny_run_writes_rows_targets_and_json(tmp_path: Path) -> None:
    path = tmp_path / "world.json"
    out = clapmpc("bench", "world", "--families", "press_button", "--scenes", "1", "--configs", "3", "--targets",
                  "1", "--repeats", "1", "--tick-seeds", "0", "--json", str(path))  # fmt: skip
    assert out.returncode in (0, 1), out.stdout + out.stderr  # 1: a target missed (the refresh on a slow machine)
    saved = json.loads(path.read_text())
    assert {"rows", "overall", "targets", "machine", "command"} <= set(saved)
    assert [r["family"] for r in saved["rows"]] == ["press_button"] and saved["overall"]["family"] == "all"
    for row in (*saved["rows"], saved["overall"]):
        assert set(row) >= ROW_KEYS
        assert 0.0 <= row["within_fraction"] <= 1.0 and row["configs"] == 3 and row["samples"] >= 3
        assert row["refresh_ms_median"] > 0 and row["pieces_max"] >= 1 and row["runs"] == 1
        assert row["max_penetration_mm"] >= 0 and sum(row["statuses"].values()) == 1
    assert set(saved["targets"]) == set(TARGETS)
    assert all(isinstance(t["met"], bool) for t in saved["targets"].values())
    assert saved["command"].startswith("clapmpc bench world --families press_button --scenes 1")
    assert "missed" in out.stdout or "met" in out.stdout
    assert (out.returncode == 0) == all(t["met"] for t in saved["targets"].values())


def test_the_true_world_is_conservative(panda: RobotModel, near: list[np.ndarray]) -> None:
    same = conservativeness(panda, [BLOCK, POST], [BLOCK, POST], near, VOXEL)
    assert same.samples >= len(near) and same.fraction == 1.0
    assert abs(same.worst_mm) < 1e-6  # the same geometry under other names


def test_a_world_missing_an_object_is_flagged(panda: RobotModel, near: list[np.ndarray]) -> None:
    full = conservativeness(panda, [BLOCK, POST], [BLOCK, POST], near, VOXEL)
    missing = conservativeness(panda, [BLOCK, POST], [BLOCK], near, VOXEL)  # the post not perceived
    assert missing.samples == full.samples
    assert missing.fraction < 0.99 and missing.worst_mm > 50.0
    nothing = conservativeness(panda, [BLOCK, POST], [], near, VOXEL)
    assert nothing.fraction == 0.0 and nothing.worst_mm == np.inf
    shrunk = Obstacle.box("obj/post", (0.01, 0.01, 0.30), (0.45, -0.25, 0.15))  # 2 cm thinner on each side
    thin = conservativeness(panda, [BLOCK, POST], [BLOCK, shrunk], near, VOXEL)
    assert thin.worst_mm > 1e3 * VOXEL
    assert check_targets({"within_fraction": missing.fraction})[WITHIN]["met"] is False
    assert (Conservativeness(2, 1, 5.0, "a") + Conservativeness(3, 3, 9.0, "b")) == Conservativeness(5, 4, 9.0, "b")


def test_a_world_missing_the_target_lets_the_arm_in(panda: RobotModel) -> None:
    """The metric catches a penetration: with nothing to avoid, a reach to the block's centre goes inside."""
    big = Obstacle.box("obj/big", (0.16, 0.16, 0.16), (0.5, 0.0, 0.30))  # in the air: the fingers reach its centre
    truth = LinkDistances(panda, {"true": [big]})
    blind = penetration_run(FineStage(panda, []), truth, big, timeout=2.0)
    assert blind.max_penetration_mm > 20.0 and blind.status == "reached"
    seen = penetration_run(FineStage(panda, [big]), truth, big, timeout=2.0)
    assert seen.max_penetration_mm <= 2.0 and seen.status in ("blocked", "unreachable")


def test_the_tick_comparison_runs_the_same_episodes_in_both_worlds(panda: RobotModel) -> None:
    from clapmpc.eval.bench_world_tick import tick_comparison

    out = tick_comparison(panda, families=("press_button",), seeds=1)
    assert out["episodes"] == 1 and out["success"] == {"privileged": 1, "perceived": 1}
    us = out["fine_us_median"]
    assert us["privileged"] > 0 and us["perceived"] > 0
    assert out["ratio"] == pytest.approx(us["perceived"] / us["privileged"], rel=1e-2)
    assert out["target"]["met"] == (out["ratio"] <= 1.5) and out["perceived_refresh_ms_mean"] > 0
