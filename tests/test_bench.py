"""`urbansim bench` measures what it says, without changing what it measures."""

import json

from eval.bench import measure_mission, rss_mb
from eval.mission import MissionConfig, build_mission


def test_stage_clocks_partition_the_measured_tick():
    r = measure_mission(MissionConfig(city="tall-sparse", agents=3, planner="rectangular", points=500),
                        ticks=12, warmup=2, rounds=2)
    assert r["ticks"] == 12 and r["agents"] == 3 and r["planner"] == "rectangular"
    stages = r["per_tick_us"]
    assert set(stages) == {"planner", "control", "physics", "sensing", "metrics", "other"}
    assert all(v >= 0.0 for v in stages.values()) and stages["physics"] > 0.0
    # the stages are disjoint stretches of the same measured ticks: they cannot add up to more
    wall_per_tick_us = 1e6 * 0.1 / r["rtf"]
    assert sum(stages.values()) <= wall_per_tick_us * (1 + 1e-9)
    assert rss_mb() > 10


def test_profiling_does_not_change_the_flight():
    config = MissionConfig(city="tall-sparse", agents=3, planner="ergodic", points=500, steps=30)
    finals = []
    for profile in (False, True):
        mission = build_mission(config, profile=profile)
        mission.simulation.reset()
        mission.simulation.run(config.steps)
        finals.append(json.dumps(mission.metrics.final(), sort_keys=True))
        assert (mission.simulation.times is not None) == profile
    assert finals[0] == finals[1]
