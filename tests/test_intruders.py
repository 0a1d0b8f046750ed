"""Intruders against visit histories with known answers: a drone that holds still, a strictly
periodic patrol, walks across a watched strip, and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from eval.intruders import IntruderConfig, VisitRecorder, evaluate, straight_walks, wilson
from urbansim.city import Building, City
from urbansim.errors import ConfigError
from urbansim.protocols import Targets, TickState
from urbansim.sensing import DownwardCamera, sample_ground_points
from urbansim.spec import MissionSpec

TICK = 0.1
OPEN = City("open", (40.0, 40.0), ())


def state(ticks: int, seen: np.ndarray) -> TickState:
    z = np.zeros((1, 3))
    return TickState(ticks=ticks, time=ticks * TICK, positions=z, quaternions=np.array([[1.0, 0, 0, 0]]),
                     velocities=z, targets=Targets(z), observing=np.ones(1, dtype=bool), seen=seen,
                     rotor_thrust=np.zeros((1, 4)), impulse=np.zeros(1), failed=np.zeros(1, dtype=bool),
                     new_contacts=[], new_failures=[])


def history_of(masks: np.ndarray):
    recorder = VisitRecorder(masks.shape[1])
    for k, mask in enumerate(masks, start=1):
        recorder.on_tick(state(k, mask))
    return recorder.history()


def test_history_rebuilds_every_visit_exactly():
    rng = np.random.default_rng(3)
    masks = rng.random((200, 50)) < 0.3
    history = history_of(masks)
    for j in range(50):
        column = np.concatenate([[False], masks[:, j], [False]])
        starts = np.flatnonzero(column[1:] & ~column[:-1]) + 1
        ends = np.flatnonzero(~column[1:] & column[:-1]) + 1
        v = slice(history.ptr[j], history.ptr[j + 1])
        assert np.array_equal(history.starts[v], starts) and np.array_equal(history.ends[v], ends)
    first = rng.integers(1, 200, 500)
    last = np.minimum(first + rng.integers(0, 30, 500), 200)
    points = rng.integers(0, 50, 500)
    brute = np.array([masks[a - 1:b, j].any() for j, a, b in zip(points, first, last)])
    assert np.array_equal(history.seen_during(points, first, last), brute)


def test_a_drone_holding_still_catches_every_intruder_under_it_and_none_elsewhere():
    spec = MissionSpec(city=OPEN)
    points = sample_ground_points(OPEN, 4000, np.random.default_rng(0))
    camera = DownwardCamera(spec, points)
    _, seen = camera.observe(np.array([[20.0, 20.0, 4.0]]), np.array([[1.0, 0, 0, 0]]), np.ones(1, dtype=bool))
    radius = (4.0 - 0.16) * math.tan(math.radians(45.0))
    under = np.hypot(points[:, 0] - 20.0, points[:, 1] - 20.0) <= radius
    assert np.array_equal(seen, under) and 0 < under.sum() < len(points)
    history = history_of(np.tile(seen, (600, 1)))
    config = IntruderConfig(count=4000, dwells="5", strategies="random")
    # intruder by intruder: caught exactly where the disc is
    first = np.full(len(points), 301)
    assert np.array_equal(history.seen_during(np.arange(len(points)), first, first + 49), under)
    out = evaluate(history, points, TICK, config)
    p = out["capture"]["5"]["random"]["capture_probability"]
    share = under.mean()
    assert abs(p - share) < 4 * math.sqrt(share * (1 - share) / 4000)


def periodic_patrol(period: int, ticks: int, points: np.ndarray) -> np.ndarray:
    """Seen masks of one drone flying a 10 m radius circle around the map centre at constant
    speed, a loop taking `period` ticks: strictly periodic, real camera geometry, and each
    point's distance to the drone unimodal over a loop, so one visit per loop."""
    spec = MissionSpec(city=OPEN)
    camera = DownwardCamera(spec, points)
    one_period = []
    for k in range(period):
        a = 2 * math.pi * k / period
        xy = (20.0 + 10.0 * math.cos(a), 20.0 + 10.0 * math.sin(a))
        _, seen = camera.observe(np.array([[xy[0], xy[1], 4.0]]), np.array([[1.0, 0, 0, 0]]), np.ones(1, dtype=bool))
        one_period.append(seen)
    one = np.array(one_period)
    return np.array([one[k % period] for k in range(ticks)])


def test_a_periodic_patrol_is_beaten_by_timing_and_random_matches_the_exact_value():
    points = sample_ground_points(OPEN, 3000, np.random.default_rng(1))
    period, ticks, dwell = 200, 2400, 3.0   # a 20 s loop, 240 s mission, 3 s dwell
    masks = periodic_patrol(period, ticks, points)
    history = history_of(masks)
    watched = masks.any(axis=0)
    # the exact capture probability of a random intruder: every start of the test period,
    # every point, brute force over the masks
    d = int(round(dwell / TICK))
    starts = np.arange(ticks // 2 + 1, ticks - d + 2)
    caught = np.zeros((len(starts), len(points)), dtype=bool)
    for i, t0 in enumerate(starts):
        caught[i] = masks[t0 - 1:t0 - 1 + d].any(axis=0)
    exact = caught.mean()
    config = IntruderConfig(count=20000, dwells=f"{dwell:g}", strategies="random,informed", informed_share=0.2)
    out = evaluate(history, points, TICK, config)["capture"][f"{dwell:g}"]
    sigma = math.sqrt(exact * (1 - exact) / 20000)
    assert 0.05 < exact < 0.5 and abs(out["random"]["capture_probability"] - exact) < 4 * sigma
    # the informed intruder picks the points seen least: never watched at all here
    assert out["informed"]["capture_probability"] == 0.0 and (~watched).mean() > 0.2
    # every gap of this patrol is longer than the dwell: starting right after the drone
    # left, the timing intruder is gone before it comes back, wherever it stands
    gaps = [history.starts[v + 1] - history.ends[v] for j in np.flatnonzero(watched)
            for v in range(history.ptr[j], history.ptr[j + 1] - 1)]
    assert min(gaps) > d
    everywhere = IntruderConfig(count=20000, dwells=f"{dwell:g}", strategies="timing", informed_share=1.0)
    assert evaluate(history, points, TICK, everywhere)["capture"][f"{dwell:g}"]["timing"]["capture_probability"] == 0.0
    # a dwell longer than every gap the timing intruder can pick is always caught where watched
    long = IntruderConfig(count=20000, dwells=f"{(max(gaps) + 1) * TICK:g}", strategies="timing",
                          informed_share=1.0)
    timing = evaluate(history, points, TICK, long)["capture"][f"{(max(gaps) + 1) * TICK:g}"]["timing"]
    share = watched.mean()
    assert abs(timing["capture_probability"] - share) < 4 * math.sqrt(share * (1 - share) / 20000)


def test_walking_across_a_watched_strip_is_caught_and_around_it_is_not():
    points = sample_ground_points(OPEN, 8000, np.random.default_rng(2))
    strip = (points[:, 0] > 4.0) & (points[:, 0] < 6.0)
    history = history_of(np.tile(strip, (400, 1)))
    config = IntruderConfig(count=3000, dwells="2", strategies="random", walk_speed=1.5)
    walks = straight_walks(OPEN, points)
    # every point walks in from its nearest edge on open ground
    edge = np.minimum.reduce([points[:, 0], 40 - points[:, 0], points[:, 1], 40 - points[:, 1]])
    assert np.allclose(walks.distance, edge)
    out = evaluate(history, points, TICK, config, city=OPEN)["capture"]["2"]["random"]
    # caught: standing in the strip, or walking in across it from the x = 0 edge
    crosses = (walks.entry[:, 0] == 0.0) & (points[:, 0] > 4.0)
    feasible = np.ceil(walks.distance / (1.5 * TICK)) + 20 <= 200  # a walk and a dwell fit the test half
    expected = ((strip | crosses) & feasible).sum() / feasible.sum()
    assert abs(out["capture_probability"] - expected) < 4 * math.sqrt(expected * (1 - expected) / out["intruders"])


def test_a_point_no_straight_walk_reaches_is_unreachable():
    ring = City("ring", (40.0, 40.0), tuple(Building(f, 10.0) for f in (
        ((10.0, 10.0), (30.0, 10.0), (30.0, 14.0), (10.0, 14.0)), ((10.0, 26.0), (30.0, 26.0), (30.0, 30.0), (10.0, 30.0)),
        ((10.0, 14.0), (14.0, 14.0), (14.0, 26.0), (10.0, 26.0)), ((26.0, 14.0), (30.0, 14.0), (30.0, 26.0), (26.0, 26.0)))))
    walks = straight_walks(ring, np.array([[20.0, 20.0], [5.0, 20.0]]))
    assert math.isinf(walks.distance[0]) and walks.distance[1] == pytest.approx(5.0)


def test_wilson_interval():
    lo, hi = wilson(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-3) and hi == pytest.approx(0.5962, abs=1e-3)
    assert wilson(0, 1000)[0] == pytest.approx(0.0, abs=1e-12) and wilson(0, 1000)[1] == pytest.approx(0.00383, abs=1e-4)


@pytest.mark.parametrize("kwargs, field", [
    (dict(dwells="0"), "intruder_dwells"), (dict(dwells="10,-5"), "intruder_dwells"),
    (dict(dwells="ten"), "intruder_dwells"), (dict(strategies="random,lucky"), "intruder_strategies"),
    (dict(walk_speed=0.0), "walk_speed"), (dict(walk_speed=-1.0), "walk_speed"), (dict(count=0), "count"),
])
def test_bad_intruder_settings_name_the_field(kwargs, field):
    with pytest.raises(ConfigError) as err:
        IntruderConfig(**kwargs).validate()
    assert err.value.field == field


def test_the_visit_history_agrees_with_the_metrics_and_a_run_reports_intruders():
    from eval.mission import MissionConfig, build_mission, run_mission

    config = MissionConfig(city="tall-sparse", planner="ergodic", agents=3, steps=300, points=2000, seed=1)
    mission = build_mission(config, observers=[recorder := VisitRecorder(config.points)])
    mission.simulation.reset()
    mission.simulation.run(config.steps)
    history, final = recorder.history(), mission.metrics.final()
    visits = np.diff(history.ptr)
    assert int((visits > 0).sum()) == final["points_covered"] and visits.sum() == final["visits_mean"] * 2000
    result = run_mission(config.replace(intruders=True, intruder_count=500, intruder_dwells="2,5"))
    intruders = result.metrics["intruders"]
    assert set(intruders["capture"]) == {"2", "5"}
    for row in intruders["capture"].values():
        assert set(row) == {"random", "informed", "timing"}
        assert all(0.0 <= r["capture_probability"] <= 1.0 and r["intruders"] == 500 for r in row.values())
    # a longer dwell is caught at least as often by the same sampled random intruders' law
    assert intruders["capture"]["5"]["random"]["capture_probability"] >= \
        intruders["capture"]["2"]["random"]["capture_probability"] - 0.05


@pytest.mark.parametrize("lawnmower, verdict", [(0.2, "holds"), (0.9, "does not hold"), (0.45, "mixed")])
def test_the_adversarial_verdict_on_synthetic_tables(lawnmower, verdict):
    from eval.experiments.adversarial import section

    capture = {"lawnmower": lawnmower, "ergodic": 0.5, "biased-ergodic": 0.6, "avoiding-ergodic": 0.4}
    rows = [{"city": "tall-dense", "planner": planner, "agents": n, "trial": t, "capture_random_30s": 0.5,
             "capture_informed_30s": p, "capture_timing_30s": p, "gap_cov_mean": 1.0}
            for planner, p in capture.items() for n in (4, 10) for t in (0, 1)]
    text = "\n".join(section(rows, list(capture), None))
    assert f"**verdict:** {verdict}" in text and "| lawnmower | 4 |" in text
    assert section([{k: v for k, v in r.items() if not k.startswith("capture")} for r in rows], list(capture), None) == []


def test_intruders_recomputed_from_the_flight_log_equal_metrics_json(tmp_path):
    import json

    from eval.logs.reader import read_log, recompute_metrics
    from eval.mission import MissionConfig, run_mission

    out = tmp_path / "run"
    run_mission(MissionConfig(city="tall-sparse", planner="lawnmower", agents=3, steps=200, points=800,
                              intruders=True, intruder_count=300, intruder_dwells="1,3"), out_dir=out)
    written = json.loads((out / "metrics.json").read_text())["metrics"]
    assert "intruders" in written and "planner_report" in written
    assert recompute_metrics(read_log(out)) == written


def test_a_sweep_with_intruders_draws_the_adversarial_figure(tmp_path):
    from eval.experiments.figures import plot_all

    rows = [{"city": c, "planner": p, "agents": n, "trial": 0, "steps": 100, "capture_random_10s": 0.3,
             "capture_informed_10s": 0.2 + 0.01 * n, "capture_timing_10s": 0.1, "coverage_percent": 50.0,
             "observing_share": 0.5}
            for c in ("tall-dense", "short-sparse") for p in ("lawnmower", "ergodic") for n in (2, 4)]
    written = plot_all(tmp_path, rows, [])
    names = {w.name for w in written}
    assert {"adversarial.png", "adversarial.pdf"} <= names
    assert all(w.stat().st_size > 1000 for w in written)
