"""``bench tick``: the loop's parts per tick, next to bench fine's rows in the same run."""

from __future__ import annotations

import pytest

from clapmpc.eval import bench_tick
from clapmpc.eval.episode import LOOP_PARTS


def test_the_loop_parts_add_up_and_ratios_are_stated(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(bench_tick, "TICK_TASKS", ("press_button", "stack_three"))  # an L4-only family too
    report = bench_tick.run_tick_bench(seeds=1, bench_ticks=100)
    assert report.episodes == 2 and report.successes == 2 and report.ticks > 0
    assert set(report.loop_us_per_tick) == set(LOOP_PARTS)
    assert abs(sum(report.loop_us_per_tick.values()) - report.tick_us) < 0.1
    assert report.fine_us_median < report.loop_us_per_tick["act"] * 2
    assert set(report.bench_fine_us) == {"free", "contact", "contact_matched"} and report.realtime_factor > 0
    # the matched row has the episodes' pair count, to within half an obstacle's pairs (when they have more)
    per_obstacle = (report.bench_pairs["contact"] - report.bench_pairs["free"]) / 2  # two blocks more than free space
    matched = max(report.episode_pairs, report.bench_pairs["contact"])
    assert abs(report.bench_pairs["contact_matched"] - matched) <= per_obstacle / 2
    for k, v in report.bench_fine_us.items():
        assert abs(report.fine_ratio_to_bench[k] - report.fine_us_median / v) < 1e-2
