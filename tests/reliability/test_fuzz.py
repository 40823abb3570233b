"""Spec mutation fuzzing: mutated robot and task files are refused cleanly, or accepted and work."""

from __future__ import annotations

import time
import tomllib
from pathlib import Path

import numpy as np

from clapmpc.eval.reliability.fuzz import run_fuzz, summarize
from clapmpc.eval.reliability.fuzz_mutations import GENERIC, MEANINGLESS, change_number, toml_text
from clapmpc.eval.reliability.fuzz_specific import ROBOT, TASK

ROOT = Path(__file__).parents[2]
BUDGET = 150


def test_a_small_campaign_finds_no_traceback_hang_or_accepted_nonsense(tmp_path: Path) -> None:
    start = time.perf_counter()
    summary = run_fuzz(BUDGET, seed=0, tmp_dir=tmp_path)
    assert time.perf_counter() - start < 60
    assert summary["trials"] == BUDGET and set(summary["by_target"]) == {"robot", "task"}
    outcomes = summary["outcomes"]
    assert outcomes.get("traceback", 0) == 0 and outcomes.get("crash", 0) == 0, summary["worst"]
    assert outcomes.get("hang", 0) == 0 and outcomes.get("broken", 0) == 0, summary["worst"]
    meaningless = summary["meaningless"]
    assert meaningless["total"] >= 40 and meaningless["caught_fraction"] >= 0.99, summary["worst"]
    assert outcomes.get("accepted", 0) > 0  # harmless mutations still load and work


def test_mutated_specs_are_valid_toml_and_keep_the_rest() -> None:
    rng = np.random.default_rng(3)
    for path in [ROOT / "robots" / "panda" / "robot.toml", *sorted((ROOT / "tasks").glob("*.toml"))]:
        data = tomllib.loads(path.read_text())
        assert tomllib.loads(toml_text(data)) == data  # the writer round-trips
        catalogue = GENERIC + (ROBOT if "arm" in data else TASK)
        for mutate in catalogue:
            mutation = mutate(data, rng)
            if mutation is not None and mutation.data is not None:
                text = toml_text(mutation.data)
                if mutation.kind != "change_number":  # NaN never equals itself
                    assert tomllib.loads(text) == mutation.data
        assert tomllib.loads(path.read_text()) == data  # the base is untouched


def test_numbers_are_labelled_by_their_meaning() -> None:
    data = {"arm": {"home": [0.5]}, "horizon": 20.0}
    labels = {}
    for seed in range(60):
        m = change_number(data, np.random.default_rng(seed))
        assert m is not None and m.data is not None
        path = "home" if "home" in m.what else "horizon"
        value = m.data["arm"]["home"][0] if path == "home" else m.data["horizon"]
        labels[(path, str(value))] = m.label
    assert labels[("horizon", "-1")] == MEANINGLESS and labels[("horizon", "1e-300")] == MEANINGLESS
    assert labels[("home", "-1")] != MEANINGLESS and labels[("home", "nan")] == MEANINGLESS
    assert labels[("home", "True")] == MEANINGLESS


def test_summary_counts_and_orders_the_worst() -> None:
    trials = [
        {"outcome": "rejected", "target": "robot", "label": MEANINGLESS, "kinds": ["empty"]},
        {"outcome": "accepted_nonsense", "target": "task", "label": MEANINGLESS, "kinds": ["change_number"]},
        {"outcome": "traceback", "target": "task", "label": "either", "kinds": ["delete_key"]},
        {"outcome": "accepted", "target": "task", "label": "harmless", "kinds": ["rename"]},
    ]
    summary = summarize(trials)
    assert summary["failures"] == 2 and summary["meaningless"] == {
        "total": 2, "caught_at_load": 1, "caught_later": 0, "caught_fraction": 0.5,
    }  # fmt: skip
    assert [w["outcome"] for w in summary["worst"]] == ["traceback", "accepted_nonsense"]
    assert summary["harmless"]["accepted"] == 1
