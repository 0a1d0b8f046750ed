"""`urbansim bench` measures what it says: the stages add up to the mission's wall time."""

from eval.bench import measure_mission, rss_mb
from eval.mission import MissionConfig


def test_measure_mission_reports_consistent_ratios():
    r = measure_mission(MissionConfig(city="tall-sparse", agents=3, planner="rectangular", points=500),
                        ticks=12, warmup=2, rounds=2)
    assert r["ticks"] == 12 and r["rtf"] > 0 and r["bare_rtf"] > 0
    assert r["cost_ratio"] == r["bare_rtf"] / r["rtf"] or abs(r["cost_ratio"] - r["bare_rtf"] / r["rtf"]) < 1e-9
    stages = r["per_tick_us"]
    assert set(stages) == {"planner", "control", "physics", "sensing", "metrics", "other"}
    total = sum(stages.values())
    wall_per_tick_us = 1e6 * 0.1 / r["rtf"]
    # the stage clocks cover the tick apart from a little loop overhead
    assert 0.7 * wall_per_tick_us <= total <= 1.01 * wall_per_tick_us
    assert rss_mb() > 10
