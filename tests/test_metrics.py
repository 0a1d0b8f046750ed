"""Coverage metrics against independent computation: scripted paths, hand counts, brute force."""

import itertools
import json
import math
import tracemalloc

import numpy as np
import pytest

from eval.metrics import CoverageMetrics
from urbansim.errors import ConfigError
from urbansim.city import City
from urbansim.protocols import ContactEvent, FailureEvent, Targets, TickState
from urbansim.spec import MissionSpec

DT = 0.1
SPEC = MissionSpec(city=City("open", (20.0, 20.0), ()), tick=DT)


def tick_state(tick, seen, n=1, positions=None, observing=None, failed=None, impulse=None,
               contacts=(), failures=()):
    """A real `TickState` with only what the metrics read filled in meaningfully."""
    positions = np.zeros((n, 3)) if positions is None else np.asarray(positions, dtype=float)
    return TickState(
        ticks=tick, time=tick * DT, positions=positions, quaternions=np.tile([1.0, 0, 0, 0], (n, 1)),
        velocities=np.zeros((n, 3)), targets=Targets(positions.copy()),
        observing=np.ones(n, dtype=bool) if observing is None else np.asarray(observing, dtype=bool),
        seen=seen, rotor_thrust=np.zeros((n, 4)),
        impulse=np.zeros(n) if impulse is None else np.asarray(impulse, dtype=float),
        failed=np.zeros(n, dtype=bool) if failed is None else np.asarray(failed, dtype=bool),
        new_contacts=list(contacts), new_failures=list(failures))


def feed(masks, points=None, log_every=10, n=1):
    """Run the metrics over a (T, m) sequence of seen masks, ticks 1..T."""
    masks = np.asarray(masks, dtype=bool)
    m = masks.shape[1]
    metrics = CoverageMetrics(np.zeros((m, 2)) if points is None else points, SPEC, n_agents=n,
                              log_every=log_every)
    for k, mask in enumerate(masks, start=1):
        metrics.on_tick(tick_state(k, mask.copy(), n=n))
    return metrics


# -- a scripted periodic path ----------------------------------------------------------

def circle_masks(period, laps, w, radius=10.0, phases=(0.0,)):
    """Drones circling at constant angular speed; points on the circle between samples.

    Tick k puts a drone at angle (k / period + phase) 2 pi. Point i sits at angle
    (i + 1/2) / period 2 pi, so its angular distance to a drone is a half-integer number of
    steps; the footprint's half-width is w + 1/4 steps, so a pass sees each point for
    exactly 2w consecutive ticks. Points close to angle 0 are left out so that every lap
    holds whole passes.
    """
    step = 2 * math.pi / period
    r_foot = 2 * radius * math.sin((w + 0.25) * step / 2)
    idx = np.arange(w, period - w - 1)
    ang = (idx + 0.5) * step
    pts = radius * np.column_stack([np.cos(ang), np.sin(ang)])
    masks = np.zeros((period * laps, len(pts)), dtype=bool)
    for k in range(1, period * laps + 1):
        for phase in phases:
            a = (k / period + phase) * 2 * math.pi
            drone = radius * np.array([math.cos(a), math.sin(a)])
            masks[k - 1] |= np.linalg.norm(pts - drone, axis=1) <= r_foot
    return pts, masks


def test_periodic_path_visits_gaps_and_time_spent():
    period, laps, w = 100, 7, 3
    dwell = 2 * w
    pts, masks = circle_masks(period, laps, w)
    # the construction does what it says: every point in view 2w ticks per lap, in one run
    assert (masks.sum(axis=0) == laps * dwell).all()
    out = feed(masks, pts).final()
    assert out["coverage_percent"] == 100.0
    assert out["visits_mean"] == pytest.approx(laps)
    assert out["revisit_time_mean"] == pytest.approx((period - dwell) * DT)
    assert out["revisit_time_std"] == pytest.approx(0.0, abs=1e-9)
    assert out["revisit_time_mean_paper"] == pytest.approx((period - dwell) * DT)
    assert out["time_spent_mean"] == pytest.approx(dwell * laps * DT)
    assert out["revisits"] == len(pts) * (laps - 1)


def test_two_drones_half_a_lap_apart_halve_the_gap():
    period, laps, w = 120, 4, 2
    dwell = 2 * w
    pts, masks = circle_masks(period, laps, w, phases=(0.0, 0.5))
    # keep the points whose two passes per lap both fall inside the mission
    half = period // 2
    idx = np.arange(w, period - w - 1)
    keep = (idx >= half + w) | (idx < half - w - 1)
    pts, masks = pts[keep], masks[:, keep]
    out = feed(masks, pts).final()
    visits = np.array([len([g for g, _ in itertools.groupby(col) if g]) for col in masks.T])
    assert (visits == 2 * laps).all()
    assert out["visits_mean"] == pytest.approx(visits.mean())
    assert out["revisit_time_mean"] == pytest.approx((half - dwell) * DT)
    assert out["revisit_time_std"] == pytest.approx(0.0, abs=1e-9)
    assert out["time_spent_mean"] == pytest.approx(visits.mean() * dwell * DT)


# -- hand counts -----------------------------------------------------------------------

def test_unvisited_and_once_visited_points_count_zero_in_the_paper_mean():
    #            ticks 1 2 3 4 5 6 7 8 9 10 11 12
    runs = ["............",   # never seen
            "..####......",   # one visit
            "##...##.....",   # gap 3
            "#..#......##",   # gaps 2, 6
            "############"]   # one long visit
    masks = np.array([[c == "#" for c in r] for r in runs]).T
    out = feed(masks).final()
    assert out["coverage_percent"] == pytest.approx(80.0)
    assert out["visits_mean"] == pytest.approx((0 + 1 + 2 + 3 + 1) / 5)
    assert out["revisit_time_mean_paper"] == pytest.approx((0 + 0 + 3 + (2 + 6) / 2 + 0) * DT / 5)
    assert out["revisit_time_mean"] == pytest.approx(np.mean([3, 2, 6]) * DT)
    assert out["revisit_time_std"] == pytest.approx(np.std([3, 2, 6]) * DT)
    assert out["time_spent_mean"] == pytest.approx((0 + 4 + 4 + 4 + 12) * DT / 5)
    assert out["points_revisited"] == 2 and out["revisits"] == 3


def test_nothing_seen_yet():
    out = feed(np.zeros((5, 4), dtype=bool)).final()
    assert out["coverage_percent"] == 0.0 and out["visits_mean"] == 0.0
    assert out["revisit_time_mean_paper"] == 0.0
    assert out["revisit_time_mean"] is None and out["revisit_time_std"] is None
    metrics = CoverageMetrics(np.zeros((3, 2)), SPEC, log_every=10, n_agents=2)
    metrics.on_tick(tick_state(1, None, n=2))  # no sensor: nothing seen
    assert metrics.final()["coverage_percent"] == 0.0


def test_coverage_is_the_exact_share_seen():
    m = 200
    rng = np.random.default_rng(0)
    ever = np.zeros(m, dtype=bool)
    ever[rng.choice(m, 37, replace=False)] = True
    masks = np.zeros((30, m), dtype=bool)
    for j in np.flatnonzero(ever):
        masks[rng.integers(30), j] = True
    out = feed(masks).final()
    assert out["coverage_percent"] == pytest.approx(100 * 37 / 200)
    assert out["points_covered"] == 37


def brute_force(masks):
    """Per point run-lengths, straight from the definitions."""
    visits, spent, per_point_gap, gaps = [], [], [], []
    for col in masks.T:
        runs = [(g, len(list(it))) for g, it in itertools.groupby(col)]
        v = sum(1 for g, _ in runs if g)
        own = [length for i, (g, length) in enumerate(runs) if not g and 0 < i < len(runs) - 1]
        visits.append(v)
        spent.append(int(col.sum()))
        gaps += own
        per_point_gap.append(np.mean(own) if own else 0.0)
    return np.array(visits), np.array(spent), np.array(per_point_gap), np.array(gaps)


def test_random_masks_against_brute_force_and_the_time_series():
    rng = np.random.default_rng(1)
    T, m = 400, 300
    # sticky on/off chains with per-point rates: a spread of dwell and gap lengths
    p_on = rng.uniform(0.0, 0.2, m)
    p_off = rng.uniform(0.05, 0.6, m)
    masks = np.zeros((T, m), dtype=bool)
    state = np.zeros(m, dtype=bool)
    for k in range(T):
        u = rng.random(m)
        state = np.where(state, u > p_off, u < p_on)
        masks[k] = state
    metrics = feed(masks, log_every=25)
    out = metrics.final()
    visits, spent, per_point, gaps = brute_force(masks)
    assert out["coverage_percent"] == pytest.approx(100 * (visits > 0).mean())
    assert out["visits_mean"] == pytest.approx(visits.mean())
    assert out["time_spent_mean"] == pytest.approx(spent.mean() * DT)
    assert out["revisit_time_mean_paper"] == pytest.approx(per_point.mean() * DT)
    assert out["revisit_time_mean"] == pytest.approx(gaps.mean() * DT)
    assert out["revisit_time_std"] == pytest.approx(gaps.std() * DT)
    pp = metrics.per_point()
    assert np.array_equal(pp["visits"], visits)
    assert np.allclose(pp["revisit_time"], per_point * DT)
    assert np.allclose(pp["time_spent"], spent * DT)
    # the time series: one row every 25 ticks, each equal to the brute force on the prefix
    rows = metrics.timeseries
    assert [r["ticks"] for r in rows] == list(range(25, T + 1, 25))
    for r in rows[::4]:
        v, s, pp_gap, g = brute_force(masks[:r["ticks"]])
        assert r["time"] == pytest.approx(r["ticks"] * DT)
        assert r["coverage_percent"] == pytest.approx(100 * (v > 0).mean())
        assert r["visits_mean"] == pytest.approx(v.mean())
        assert r["revisit_time_mean_paper"] == pytest.approx(pp_gap.mean() * DT)
        assert r["time_spent_mean"] == pytest.approx(s.mean() * DT)
    assert all(isinstance(v, (int, float, type(None))) for r in rows for v in r.values())
    assert len({tuple(r) for r in rows}) == 1  # same columns in every row


# -- flight accounting -----------------------------------------------------------------

def test_contacts_failures_distance_time_above_band_and_energy():
    n = 3
    metrics = CoverageMetrics(np.zeros((4, 2)), SPEC, n_agents=n, log_every=5)
    seen = np.zeros(4, dtype=bool)
    events = {
        2: dict(contacts=[ContactEvent(0.18, 1, "building", 4)]),
        3: dict(contacts=[ContactEvent(0.26, 0, "agent", 2), ContactEvent(0.29, 1, "building", 0)]),
        5: dict(contacts=[ContactEvent(0.45, 2, "ground", -1)],
                failures=[FailureEvent(2, 0.5, "left the world")]),
        7: dict(contacts=[ContactEvent(0.61, 1, "agent", 0)]),
    }
    impulse = np.zeros(n)
    for k in range(1, 11):
        # drone 0: 3-4-5 steps at 4 m; drone 1: 1 m steps up from 4.2 m (above 4.5 from tick 2);
        # drone 2: 2 m steps at 6 m (above the band) until it fails at tick 5, then teleported
        pos = np.array([[3.0 * k, 4.0 * k, 4.0], [0.0, 0.0, 4.2 + (k - 1)], [2.0 * k, 0.0, 6.0]])
        failed = np.array([False, False, k >= 5])
        if k >= 5:
            pos[2] = (0.0, 0.0, -52.0)
        impulse += np.array([1.5, 2.0, 0.0 if k >= 5 else 1.0])
        metrics.on_tick(tick_state(k, seen, n=n, positions=pos, failed=failed, impulse=impulse.copy(),
                                   **events.get(k, {})))
    out = metrics.final()
    assert out["building_contacts"] == 2 and out["first_building_contact_time"] == pytest.approx(0.18)
    assert out["agent_contacts"] == 2 and out["first_agent_contact_time"] == pytest.approx(0.26)
    assert out["ground_contacts"] == 1 and out["first_ground_contact_time"] == pytest.approx(0.45)
    assert out["building_contacts_by_agent"] == [0, 2, 0]
    assert out["agent_contacts_by_agent"] == [2, 1, 1]
    assert out["failed_agents"] == [{"agent": 2, "time": 0.5, "reason": "left the world"}]
    # distance: 9 steps of 5 m; 9 steps of 1 m; 3 steps of 2 m before failing (ticks 1..4)
    assert out["distance_flown"] == pytest.approx([45.0, 9.0, 6.0])
    assert out["distance_flown_mean"] == pytest.approx(60.0 / 3)
    # above 4.5 m: drone 1 from tick 2 (5.2 m) on = 9 ticks; drone 2 ticks 1..4
    assert out["time_above_band"] == pytest.approx([0.0, 0.9, 0.4])
    assert out["time_above_band_mean"] == pytest.approx(1.3 / 3)
    assert out["energy_proxy"] == pytest.approx([15.0, 20.0, 4.0])
    assert out["energy_proxy_total"] == pytest.approx(39.0)
    rows = metrics.timeseries
    assert [r["ticks"] for r in rows] == [5, 10]
    assert rows[0]["building_contacts"] == 2 and rows[0]["failed_count"] == 1
    assert rows[0]["distance_flown_mean"] == pytest.approx((20 + 4 + 6) / 3)
    json.dumps(out)
    assert json.loads(json.dumps(out)) == out


def test_start_positions_count_the_first_tick():
    metrics = CoverageMetrics(np.zeros((1, 2)), SPEC, log_every=10, n_agents=1, start_positions=np.zeros((1, 3)))
    metrics.on_tick(tick_state(1, np.zeros(1, dtype=bool), positions=[[0.0, 0.0, 2.0]]))
    assert metrics.final()["distance_flown"] == [2.0]


def test_reset_forgets_everything():
    masks = np.ones((3, 5), dtype=bool)
    metrics = feed(masks, log_every=1)
    metrics.reset()
    assert metrics.timeseries == [] and metrics.final()["visits_mean"] == 0.0


@pytest.mark.parametrize("kwargs, field", [(dict(n_agents=0), "agents"), (dict(n_agents=2.5), "agents"),
                                           (dict(log_every=0), "log_every"),
                                           (dict(points=np.zeros((0, 2))), "points"),
                                           (dict(points=np.zeros(5)), "points")])
def test_bad_config_is_a_config_error(kwargs, field):
    args = dict(points=np.zeros((3, 2)), spec=SPEC, n_agents=2, log_every=10)
    args.update(kwargs)
    with pytest.raises(ConfigError) as err:
        CoverageMetrics(**args)
    assert err.value.field == field


def test_seen_of_the_wrong_size_is_refused():
    metrics = CoverageMetrics(np.zeros((3, 2)), SPEC, log_every=10, n_agents=1)
    with pytest.raises(ValueError):
        metrics.on_tick(tick_state(1, np.zeros(4, dtype=bool)))


def test_memory_stays_flat_with_mission_length():
    m, n = 10000, 25
    metrics = CoverageMetrics(np.zeros((m, 2)), SPEC, n_agents=n, log_every=10 ** 9)
    rng = np.random.default_rng(0)
    masks = rng.random((8, m)) < 0.05
    pos = np.zeros((n, 3))
    states = [tick_state(1, masks[k], n=n, positions=pos) for k in range(8)]

    def run(k0, k1):
        for k in range(k0, k1):
            s = states[k % 8]
            s.ticks = k
            metrics.on_tick(s)

    run(1, 200)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    run(200, 3200)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(st.size_diff for st in after.compare_to(before, "filename"))
    assert grown < 20_000, f"{grown} bytes grew over 3000 ticks"


# -- inside the simulation loop ----------------------------------------------------------

class _Hold:
    """Planner: every drone holds its start position."""

    def reset(self, spec, start_positions, rng):
        self.start = start_positions.copy()

    def plan(self, t, positions, velocities):
        return Targets(self.start.copy())


class _Hover:
    """Controller: hover thrust on every rotor, no feedback."""

    def reset(self, vehicle, timestep, qpos, qvel):
        self.command = np.full((len(qpos), 4), vehicle.hover_rotor_thrust)

    def set_targets(self, targets):
        pass

    def step(self, step_index, qpos, qvel):
        return self.command


class _Union:
    def __init__(self, m):
        self.ever = np.zeros(m, dtype=bool)
        self.ticks = 0

    def on_tick(self, state):
        self.ever |= state.seen
        self.ticks += 1


def test_metrics_follow_a_simulated_mission():
    from urbansim.citygen import preset_city
    from urbansim.sensing import DownwardCamera, sample_ground_points
    from urbansim.sim import Simulation
    from urbansim.world import WorldConfig, build_world

    city = preset_city("tall-sparse", 0)
    world = build_world(MissionSpec(city=city), WorldConfig(n_agents=4, seed=3))
    points = sample_ground_points(city, 3000, np.random.default_rng(0))
    metrics = CoverageMetrics(points, world.spec, n_agents=4, log_every=5)
    union = _Union(len(points))
    sim = Simulation(world, _Hold(), _Hover(), np.random.default_rng(0),
                     sensor=DownwardCamera(world.spec, points), observers=[metrics, union])
    sim.run(20)
    out = metrics.final()
    assert out["ticks"] == union.ticks == 20
    assert out["coverage_percent"] == pytest.approx(100 * union.ever.mean())
    assert 0 < out["coverage_percent"] < 100
    assert out["energy_proxy_total"] == pytest.approx(float(world.rotors.impulse.sum()))
    assert out["energy_proxy_total"] == pytest.approx(4 * world.vehicle.weight * 20 * DT, rel=1e-6)
    assert len(metrics.timeseries) == 4


# -- flight modes, observing share, slowest windows ------------------------------------

def test_mode_shares_observing_share_and_slowest_window():
    from urbansim.protocols import MODES

    n, ticks = 2, 1500            # 150 s at 0.1 s
    metrics = CoverageMetrics(np.zeros((1, 2)), SPEC, n_agents=n, log_every=100, window=60.0, settle=60.0,
                              start_positions=np.zeros((n, 3)))
    x = np.zeros(n)
    for k in range(1, ticks + 1):
        # drone 0 flies at 1.5 m/s throughout; drone 1 at 2 m/s, except at rest from 80 to 110 s
        resting = 800 < k <= 1100
        x += np.array([1.5, 0.0 if resting else 2.0]) * DT
        pos = np.column_stack([x, np.zeros(n), np.full(n, 4.0)])
        state = tick_state(k, np.zeros(1, dtype=bool), n=n, positions=pos, observing=[k % 4 == 0, True])
        # drone 0 alternates free / crossing tick by tick; drone 1 is holding while at rest
        state.targets.mode = np.array([0 if k % 2 else 2, 5 if resting else 0])
        metrics.on_tick(state)
    out = metrics.final()
    assert out["mode_names"] == list(MODES)
    agent = out["mode_share_by_agent"]
    assert agent[0][MODES.index("free")] == pytest.approx(0.5) and agent[0][MODES.index("crossing")] == pytest.approx(0.5)
    assert agent[1][MODES.index("holding")] == pytest.approx(300 / ticks)
    assert sum(agent[1]) == pytest.approx(1.0)
    assert out["mode_share"]["holding"] == pytest.approx(300 / (2 * ticks))
    assert out["observing_share"] == pytest.approx((ticks // 4 + ticks) / (2 * ticks))
    assert out["observing_share_by_agent"] == pytest.approx([0.25, 1.0])
    # drone 0's every 60 s window: 1.5 m/s; drone 1's slowest holds the 30 s rest: 30 s x 2 m/s / 60 s
    slow = out["slowest_window_speed"]
    assert slow[0] == pytest.approx(1.5)
    assert slow[1] == pytest.approx(1.0)
    assert out["slowest_window_speed_min"]["agent"] == 1
    rows = metrics.timeseries
    assert rows[-1]["mode_crossing"] == pytest.approx(0.25) and rows[-1]["observing_share"] == pytest.approx(
        out["observing_share"])


def test_slowest_window_waits_for_the_first_minute():
    metrics = CoverageMetrics(np.zeros((1, 2)), SPEC, log_every=10, n_agents=1)   # the 60 s defaults
    for k in range(1, 1200):   # still at rest, but no window starts after 60 s and ends by 119.9 s
        metrics.on_tick(tick_state(k, np.zeros(1, dtype=bool), positions=[[0.0, 0.0, 4.0]]))
    assert metrics.final()["slowest_window_speed"] == [None]
    metrics.on_tick(tick_state(1200, np.zeros(1, dtype=bool), positions=[[0.0, 0.0, 4.0]]))
    assert metrics.final()["slowest_window_speed"] == [0.0]
    assert metrics.final()["slowest_window_speed_min"]["window_s"] == pytest.approx(60.0)


# -- per-drone accounting against sums written out -------------------------------------------

def test_five_drones_distance_observing_and_energy_against_hand_sums():
    n, ticks = 5, 40
    rng = np.random.default_rng(11)
    path = np.cumsum(rng.normal(0.0, 0.7, (ticks, n, 3)), axis=0) + [10.0, 10.0, 4.0]
    path[17, 3, 0] = np.nan                      # a drone's x not finite for a tick: that tick is skipped
    observing = rng.random((ticks, n)) < 0.4
    impulse = np.cumsum(rng.uniform(0.0, 3.0, (ticks, n)), axis=0)
    metrics = CoverageMetrics(np.zeros((2, 2)), SPEC, n_agents=n, log_every=100)
    for k in range(ticks):
        metrics.on_tick(tick_state(k + 1, np.zeros(2, dtype=bool), n=n, positions=path[k],
                                   observing=observing[k], impulse=impulse[k]))
    out = metrics.final()
    expected = []
    for i in range(n):
        finite = path[np.isfinite(path[:, i]).all(axis=1), i]
        expected.append(np.linalg.norm(np.diff(finite, axis=0), axis=1).sum())
    assert out["distance_flown"] == pytest.approx(expected, rel=1e-12)
    assert math.isfinite(out["distance_flown"][3])
    assert out["time_observing_mean"] == pytest.approx(observing.sum() * DT / n, rel=1e-12)
    assert out["observing_share_by_agent"] == pytest.approx(observing.mean(axis=0).tolist(), rel=1e-12)
    assert out["energy_proxy_mean"] == pytest.approx(impulse[-1].sum() / n, rel=1e-12)


def modes_state(tick, modes, failed):
    state = tick_state(tick, np.zeros(1, dtype=bool), n=len(modes), failed=failed)
    state.targets.mode = np.asarray(modes)
    return state


def test_failed_drones_and_unknown_modes_are_not_counted():
    from urbansim.protocols import MODES

    metrics = CoverageMetrics(np.zeros((1, 2)), SPEC, log_every=10, n_agents=3)
    free, crossing = MODES.index("free"), MODES.index("crossing")
    for k in range(1, 11):
        # drone 0 a mode past the known ones every tick; drone 1 free, with no mode (-1) on odd
        # ticks; drone 2 crossing, failed from tick 6
        metrics.on_tick(modes_state(k, [len(MODES), free if k % 2 == 0 else -1, crossing], [False, False, k >= 6]))
    agent = metrics.final()["mode_share_by_agent"]
    assert sum(agent[0]) == 0.0                                 # never counted
    assert agent[1][free] == 1.0 and sum(agent[1]) == 1.0      # 5 counted ticks, all free
    assert agent[2][crossing] == 1.0 and sum(agent[2]) == 1.0
    assert metrics._mode_ticks.sum(axis=1).tolist() == [0, 5, 5]   # one count a drone-tick
    assert metrics._mode_ticks[1, free] == 5
    # without failures given, every drone's known mode counts
    plain = CoverageMetrics(np.zeros((1, 2)), SPEC, log_every=10, n_agents=2)
    plain.update(1, DT, None, mode=np.array([free, crossing]))
    assert plain.final()["mode_share"]["free"] == 0.5


def test_one_counted_drone_tick_gives_shares():
    from urbansim.protocols import MODES

    metrics = CoverageMetrics(np.zeros((1, 2)), SPEC, log_every=10, n_agents=2)
    state = modes_state(1, [MODES.index("raised"), -1], [False, False])
    state.observing[:] = [True, False]
    metrics.on_tick(state)
    out = metrics.final()
    agent = out["mode_share_by_agent"]
    assert agent[0][MODES.index("raised")] == 1.0 and sum(agent[1]) == 0.0
    assert out["observing_share_by_agent"] == [1.0, 0.0]


def test_final_before_any_tick_is_finite_json_without_row_columns():
    metrics = CoverageMetrics(np.zeros((3, 2)), SPEC, log_every=10, n_agents=2)
    out = metrics.final()
    assert out["observing_share_by_agent"] == [0.0, 0.0] and out["observing_share"] == 0.0
    assert out["mode_share_by_agent"] is None and out["time"] == 0.0
    json.dumps(out, allow_nan=False)
    # the final record holds the mode shares as one dict, not the time series' columns
    assert {k for k in out if k.startswith("mode_")} == {"mode_names", "mode_share", "mode_share_by_agent"}


def test_slowest_window_against_brute_force():
    n, ticks, w, settle = 12, 240, 20, 7          # window 2 s, settle 0.7 s
    rng = np.random.default_rng(5)
    speed = rng.uniform(0.0, 3.0, (ticks, n)) * (rng.random((ticks, n)) < 0.8)
    start = np.zeros((n, 3))
    x = np.cumsum(speed * DT, axis=0)
    metrics = CoverageMetrics(np.zeros((1, 2)), SPEC, log_every=10, n_agents=n, window=w * DT, settle=settle * DT,
                              start_positions=start)
    for k in range(ticks):
        pos = np.column_stack([x[k], np.zeros(n), np.full(n, 4.0)])
        metrics.on_tick(tick_state(k + 1, np.zeros(1, dtype=bool), n=n, positions=pos))
    d = np.vstack([np.zeros(n), x])               # distance after tick t, t = 0..ticks
    t = np.arange(w + settle, ticks + 1)           # windows (t - w, t] starting after the settle
    mean_speed = (d[t] - d[t - w]) / (w * DT)
    out = metrics.final()
    assert out["slowest_window_speed"] == pytest.approx(mean_speed.min(axis=0).tolist(), rel=1e-9)
    worst = int(np.argmin(mean_speed.min(axis=0)))
    assert out["slowest_window_speed_min"]["agent"] == worst
    assert out["slowest_window_speed_min"]["window_end_time"] == pytest.approx(t[np.argmin(mean_speed[:, worst])] * DT)


@pytest.mark.parametrize("kwargs, field", [(dict(window=0.0), "window"), (dict(window=-1.0), "window"),
                                           (dict(window=float("inf")), "window"), (dict(window="60"), "window"),
                                           (dict(settle="60"), "settle"),
                                           (dict(settle=-1.0), "settle"), (dict(settle=-0.01), "settle"),
                                           (dict(settle=float("nan")), "settle")])
def test_window_and_settle_out_of_range_are_refused(kwargs, field):
    with pytest.raises(ConfigError) as err:
        CoverageMetrics(np.zeros((1, 2)), SPEC, log_every=10, n_agents=1, **kwargs)
    assert err.value.field == field


def test_settle_may_be_zero_or_under_a_second_and_a_window_under_a_tick_is_one_tick():
    for settle in (0.0, 0.5):
        assert CoverageMetrics(np.zeros((1, 2)), SPEC, log_every=10, n_agents=1, settle=settle).settle_ticks == round(settle / DT)
    metrics = CoverageMetrics(np.zeros((1, 2)), SPEC, log_every=10, n_agents=1, window=0.01, settle=0.0,
                              start_positions=np.zeros((1, 3)))
    for k, x in enumerate([1.0, 1.5, 3.5], start=1):     # 10, 5, 20 m/s
        metrics.on_tick(tick_state(k, np.zeros(1, dtype=bool), positions=[[x, 0.0, 4.0]]))
    out = metrics.final()
    assert out["slowest_window_speed_min"]["window_s"] == pytest.approx(DT)
    assert out["slowest_window_speed"] == [pytest.approx(5.0)]


def test_seen_given_as_integers_counts_like_booleans():
    metrics = CoverageMetrics(np.zeros((2, 2)), SPEC, log_every=10, n_agents=1)
    for k, seen in enumerate([[0, 2], [2, 2], [2, 0], [0, 3]], start=1):
        metrics.on_tick(tick_state(k, np.array(seen)))
    per = metrics.per_point()
    assert per["visits"].tolist() == [1, 2]
    assert per["time_spent"] == pytest.approx([0.2, 0.3])


def test_failed_drones_stop_everything_they_accrue():
    # drone 0 fails at tick 1, before any window; drones 1 and 2 after it keep accruing
    n = 3
    metrics = CoverageMetrics(np.zeros((1, 2)), SPEC, log_every=10, n_agents=n, window=1.0, settle=0.0,
                              start_positions=np.tile([0.0, 0.0, 4.0], (n, 1)))
    for k in range(1, 31):
        pos = np.column_stack([np.full(n, 0.2 * k), np.zeros(n), np.full(n, 4.0)])
        metrics.on_tick(tick_state(k, np.zeros(1, dtype=bool), n=n, positions=pos, failed=[True, False, False]))
    out = metrics.final()
    assert out["distance_flown"] == pytest.approx([0.0, 6.0, 6.0])
    assert out["slowest_window_speed"] == [None, pytest.approx(2.0), pytest.approx(2.0)]
    # the same flight through update() without failures: every drone accrues
    plain = CoverageMetrics(np.zeros((1, 2)), SPEC, log_every=10, n_agents=n, window=1.0, settle=0.0,
                            start_positions=np.tile([0.0, 0.0, 4.0], (n, 1)))
    for k in range(1, 31):
        plain.update(k, k * DT, None, positions=np.column_stack([np.full(n, 0.2 * k), np.zeros(n), np.full(n, 4.0)]))
    assert plain.final()["slowest_window_speed"] == [pytest.approx(2.0)] * n


def test_a_drone_exactly_at_the_band_top_is_not_above_it():
    metrics = CoverageMetrics(np.zeros((1, 2)), SPEC, log_every=10, n_agents=2)
    top = SPEC.above_band
    for k in range(1, 6):
        metrics.on_tick(tick_state(k, np.zeros(1, dtype=bool), n=2, positions=[[0.0, 0.0, top], [5.0, 0.0, top + 1e-9]]))
    assert metrics.final()["time_above_band"] == pytest.approx([0.0, 0.5])


def test_the_slowest_window_is_the_first_one_that_slow():
    metrics = CoverageMetrics(np.zeros((1, 2)), SPEC, log_every=10, n_agents=1, window=1.0, settle=0.5,
                              start_positions=np.zeros((1, 3)))
    for k in range(1, 41):                      # 1 m/s throughout: every window ties
        metrics.on_tick(tick_state(k, np.zeros(1, dtype=bool), positions=[[0.1 * k, 0.0, 4.0]]))
    worst = metrics.final()["slowest_window_speed_min"]
    # the first window starts after 0.5 s and ends 1 s later; ties elsewhere, summed in floats,
    # differ only in the last bits, so the test lets the first tie window be a tick or two late
    assert worst["speed"] == pytest.approx(1.0) and worst["window_end_time"] <= 1.5 + 2 * DT + 1e-9


@pytest.mark.parametrize("other", [-1, 3])
def test_an_agent_contact_with_no_known_other_drone_counts_one_drone(other):
    metrics = CoverageMetrics(np.zeros((1, 2)), SPEC, log_every=10, n_agents=3)
    metrics.on_tick(tick_state(1, np.zeros(1, dtype=bool), n=3, contacts=[ContactEvent(0.1, 0, "agent", other)]))
    assert metrics.final()["agent_contacts_by_agent"] == [1, 0, 0]
