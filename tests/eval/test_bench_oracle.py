"""``bench oracle``: every variation of a family's levels, one row per (task, level)."""

from __future__ import annotations

from clapmpc.eval.bench_oracle import run_oracle_bench
from clapmpc.sim.task_spec import find_family


def test_one_seed_of_every_variation() -> None:
    family = find_family("press_button")
    result = run_oracle_bench("panda", 1, ["press_button"], workers=1)
    assert [(r["task"], r["level"]) for r in result["rows"]] == [("press_button", lv) for lv in family.levels()]
    assert len(result["records"]) == len(family.variations)
    assert all(r["success_rate"] == 1.0 and r["failures"] == {} for r in result["rows"])
    assert {rec["planner"] for rec in result["records"]} == {"oracle"}
