"""Planners without physics: the contract over the whole registry, each method's own
property, flyOverBuildings, the avoidance guard, separation and bad input.

Flights here are kinematic: a point agent moves toward its target at most u_max per
second horizontally and at the climb / descent limits vertically (`fly`), or, for the
ergodic metric, exactly along the commanded velocity (`positions += velocity * dt`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from helpers import assert_documented_ranges
from planners import PLANNERS, make_planner, planner_config, planner_names
from planners.base import MISSION_QUANTITIES
from planners.geometry import pack_buildings, signed_distance
from planners.flyover import FlyOver, repair_path, required_altitude_raster
from planners.lawnmower import boustrophedon
from planners.rectangular import rectangles, rows_for
from planners.voronoi import cell_centroids, coverage_energy, lloyd_step, voronoi_cells
from urbansim.city import Building, City
from urbansim.citygen import preset_city
from urbansim.errors import ConfigError
from urbansim.protocols import Planner, Targets
from urbansim.spec import FlightLimits, MissionSpec
from urbansim.world import WorldConfig, sample_start_positions

DT = 0.1
HALF_WIDTH = 0.5  # m, half the 1 m body
NAMES = ["lawnmower", "ergodic", "biased-ergodic", "avoiding-ergodic", "voronoi", "rectangular"]
FLYOVER_NAMES = [n for n in NAMES if n != "avoiding-ergodic"]


def starts(city: City, n: int, seed: int = 0, separation: float = 3.0) -> np.ndarray:
    config = WorldConfig(n_agents=n, seed=seed, start_separation=separation)
    return sample_start_positions(MissionSpec(city=city), config, np.random.default_rng(seed))


def fly(planner, city: City, start: np.ndarray, ticks: int, seed: int = 0, on_tick=None,
        u: float = 3.0, climb: float = 2.5, descent: float = 1.5):
    """Kinematic flight: each tick every drone moves toward target + velocity x dt."""
    spec = MissionSpec(city=city, limits=FlightLimits(u_max=u, climb_rate=climb, descent_rate=descent))
    planner.reset(spec, start.copy(), np.random.default_rng(seed))
    pos = start.copy()
    vel = np.zeros_like(pos)
    for k in range(ticks):
        tg = planner.plan(k * DT, pos.copy(), vel.copy())
        goal = tg.position + (tg.velocity if tg.velocity is not None else 0.0) * DT
        step = goal - pos
        h = np.hypot(step[:, 0], step[:, 1])
        scale = np.minimum(1.0, u * DT / np.maximum(h, 1e-12))
        new = pos.copy()
        new[:, :2] += step[:, :2] * scale[:, None]
        new[:, 2] += np.clip(step[:, 2], -descent * DT, climb * DT)
        vel = (new - pos) / DT
        if on_tick is not None:
            on_tick(k, pos, tg)
        pos = new
    return pos


def box(x0, y0, x1, y1, h) -> Building:
    return Building(((x0, y0), (x1, y0), (x1, y1), (x0, y1)), h)


def empty_city(extent=(50.0, 40.0)) -> City:
    return City("empty", extent, ())


# -- registry, config, bad input -----------------------------------------------------------
def test_registry_has_exactly_the_papers_six():
    assert planner_names() == NAMES
    assert PLANNERS.kind == "planner" and PLANNERS.field == "planner"


@pytest.mark.parametrize("name", NAMES)
def test_configs_are_frozen_documented_and_valid(name):
    config = planner_config(name)
    config.validate()
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.yaw = 1.0
    for info in type(config).describe():
        assert info.doc, f"{name}.{info.name} has no documentation"
        assert not hasattr(config, "altitude") and info.name not in MISSION_QUANTITIES
    assert config.separation is True


def test_unknown_planner_names_the_field():
    with pytest.raises(ConfigError) as err:
        make_planner("spiral")
    assert err.value.field == "planner" and "lawnmower" in str(err.value)


@pytest.mark.parametrize("name, override, field", [
    ("lawnmower", {"overlap": 1.0}, "overlap"),
    ("lawnmower", {"overlap": -0.1}, "overlap"),
    ("lawnmower", {"axis": "z"}, "axis"),
    ("lawnmower", {"schedule_speed": 1.2}, "schedule_speed"),
    ("ergodic", {"K": 0}, "K"),
    ("ergodic", {"K": 2.5}, "K"),
    ("biased-ergodic", {"lookahead": -3.0}, "lookahead"),
    ("avoiding-ergodic", {"accel": float("nan")}, "accel"),
    ("avoiding-ergodic", {"influence": 0.4}, "influence"),
    ("voronoi", {"refresh_ticks": 0}, "refresh_ticks"),
    ("voronoi", {"free_space_targets": "yes"}, "free_space_targets"),
    ("rectangular", {"separation": 1}, "separation"),
    ("rectangular", {"flyover_margin": 0.0}, "flyover_margin"),
    ("ergodic", {"colour": "red"}, "colour"),
])
def test_out_of_range_options_name_the_field(name, override, field):
    with pytest.raises(ConfigError) as err:
        make_planner(name, **override)
    assert err.value.field == field


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("key", sorted(MISSION_QUANTITIES))
def test_mission_quantities_are_no_planner_options(name, key):
    with pytest.raises(ConfigError) as err:
        make_planner(name, **{key: 6.0})
    assert err.value.field == f"planner option {key}"
    assert "MissionConfig" in err.value.detail or "gains" in err.value.detail


@pytest.mark.parametrize("name, override, field", [
    ("rectangular", {"flyover_margin": 0.6}, "flyover_margin"),   # below the 0.71 m half-diagonal
    ("avoiding-ergodic", {"influence": 0.9, "wall_margin": 0.5}, "influence"),  # inside the 1.0 m wall distance
    ("voronoi", {"separation_radius": 1.4}, "separation_radius"),
])
def test_options_that_contradict_the_vehicle_are_refused(name, override, field):
    planner = make_planner(name, **override)  # valid on its own ...
    city = empty_city()
    with pytest.raises(ConfigError) as err:    # ... but not for this vehicle
        planner.reset(MissionSpec(city=city), starts(city, 2), np.random.default_rng(0))
    assert err.value.field == field


@pytest.mark.parametrize("name", NAMES)
def test_bad_team_size_and_starts(name):
    city = preset_city("tall-sparse", 0)
    planner = make_planner(name)
    spec = MissionSpec(city=city)
    for bad in (np.zeros((0, 3)), np.zeros((2, 2)), np.full((2, 3), np.nan), np.zeros(3)):
        with pytest.raises(ConfigError) as err:
            planner.reset(spec, bad, np.random.default_rng(0))
        assert err.value.field == "start_positions"
    with pytest.raises(ConfigError) as err:
        planner.reset(spec, np.zeros((2, 3)), 0)
    assert err.value.field == "rng"


# -- the contract, over the whole registry ---------------------------------------------------
@pytest.mark.parametrize("n", [1, 2, 25, 100])
@pytest.mark.parametrize("name", NAMES)
def test_contract(name, n):
    city = preset_city("tall-dense", 0)
    start = starts(city, n, seed=n, separation=1.5)
    runs = []
    for _ in range(2):
        planner = make_planner(name)
        assert isinstance(planner, Planner)
        got = []

        def check(k, pos, tg, got=got):
            assert tg.position.shape == (n, 3) and np.isfinite(tg.position).all()
            assert tg.velocity is not None and tg.velocity.shape == (n, 3) and np.isfinite(tg.velocity).all()
            assert tg.yaw is not None and tg.yaw.shape == (n,) and np.isfinite(tg.yaw).all()
            assert tg.observing is not None and tg.observing.shape == (n,) and tg.observing.dtype == bool
            got.append(np.hstack([tg.position, tg.velocity, tg.observing[:, None]]))

        fly(planner, city, start, 30, seed=7, on_tick=check)
        runs.append(np.stack(got))
    np.testing.assert_array_equal(runs[0], runs[1])  # same seed, same targets


@pytest.mark.parametrize("name", NAMES)
def test_a_drone_out_of_the_sensing_band_is_never_marked_observing(name):
    # the camera sees nothing out of the band; the planner's targets must not claim it does
    city = empty_city()
    spec = MissionSpec(city=city)
    start = starts(city, 5)
    planner = make_planner(name)
    planner.reset(spec, start.copy(), np.random.default_rng(0))
    lo, hi = spec.altitude - spec.band, spec.altitude + spec.band
    z = np.array([lo - 0.05, lo - 1.0, spec.altitude, hi + 0.05, lo + 0.05])
    pos = start.copy()
    for k in range(40):
        pos[:, 2] = z
        observing = planner.plan(k * DT, pos.copy(), np.zeros_like(pos)).observing
        assert observing is not None
        assert not observing[:2].any() and not observing[3], k
    assert observing[[2, 4]].all()  # in the band, over open ground: observing


@pytest.mark.parametrize("name", ["lawnmower"])   # its team phase is drawn from the rng
def test_seed_changes_randomised_planners(name):
    city = preset_city("tall-sparse", 0)
    start = starts(city, 4)
    out = []
    for seed in (1, 2):
        got = []
        fly(make_planner(name), city, start, 5, seed=seed,
            on_tick=lambda k, pos, tg: got.append(tg.position.copy()))
        out.append(np.stack(got))
    assert not np.allclose(out[0], out[1])


# -- lawnmower -------------------------------------------------------------------------------
@pytest.mark.parametrize("extent", [(50.96, 39.33), (96.67, 62.92), (147.0, 59.0), (20.0, 60.0), (7.0, 5.0)])
@pytest.mark.parametrize("overlap", [0.05, 0.1, 0.3, 0.6])
def test_boustrophedon_sweeps_the_rectangle(extent, overlap):
    radius = 4.0
    cycle = boustrophedon(extent, radius, overlap)
    assert np.allclose(cycle[0], cycle[-1])
    rect = shapely.box(0, 0, *extent)
    band = shapely.LineString(cycle).buffer(radius)
    assert band.intersection(rect).area >= 0.99 * rect.area


@settings(max_examples=150, deadline=None, derandomize=True)
@given(l1=st.floats(6.0, 160.0), l2=st.floats(6.0, 160.0), overlap=st.floats(0.0, 0.8),
       axis=st.sampled_from(["auto", "x", "y"]), phase=st.one_of(st.none(), st.floats(0.0, 1.0)))
# 22 x 1.6 m lands 1e-14 m short of the far half-swath line: an edge lane was added beside it
@example(l1=6.0, l2=36.0, overlap=0.8, axis="x", phase=0.0)
def test_every_boustrophedon_leg_runs_along_the_sweep_or_turns_at_a_pass_end(l1, l2, overlap, axis, phase):
    # the cycle is passes along the sweep axis joined by short turns across it at the pass
    # ends; an odd pass count would have to close with a diagonal back to the start
    cycle = boustrophedon((l1, l2), 4.0, overlap, axis=axis, phase=phase)
    along_x = l1 >= l2 if axis == "auto" else axis == "x"
    u, v = (cycle[:, 0], cycle[:, 1]) if along_x else (cycle[:, 1], cycle[:, 0])
    du, dv = np.diff(u), np.diff(v)
    legs = np.hypot(du, dv) > 1e-9
    passes = legs & (np.abs(dv) <= 1e-9)
    turns = legs & (np.abs(du) <= 1e-9)
    assert (passes | turns)[legs].all(), cycle       # no diagonal leg
    lanes = np.unique(np.round(v[:-1][passes], 9))
    if len(lanes) > 1:
        assert passes.sum() % 2 == 0 and len(lanes) == passes.sum()  # an even count, each lane once
        ends = np.unique(np.round(u, 9))
        assert len(ends) == 2                        # turns only at the two pass ends
    assert np.allclose(cycle[0], cycle[-1])


def test_lawnmower_offsets_are_i_over_n_of_the_cycle():
    city = preset_city("tall-dense", 0)
    for n in (1, 3, 10, 25):
        planner = make_planner("lawnmower")
        planner.reset(MissionSpec(city=city), starts(city, n, separation=1.5), np.random.default_rng(n))
        core = planner.core
        length = core.cycle_length
        rel = np.mod(core.phases - core.phases[0], length)
        rel[np.isclose(rel, length, rtol=0, atol=1e-9 * length)] = 0.0
        np.testing.assert_allclose(rel, np.arange(n) * length / n, rtol=0, atol=1e-9 * length)
        # the schedule's arc-length positions are exactly those phases at t = 0
        assert np.allclose(core.cycle.arc_at(core.time_offsets), core.phases, atol=1e-6)


@pytest.mark.parametrize("placement", ["seeded", "paper"])
def test_lawnmower_drones_join_their_schedule(placement):
    # the joining logic alone: with separation on, the cycle's return leg (along the map
    # edge, over the lane turns) brings scheduled drones head to head, and the separation
    # layer lawfully puts one off schedule for a while
    city = empty_city((50.0, 40.0))
    n = 5
    planner = make_planner("lawnmower", placement=placement, separation=False)
    pos = fly(planner, city, starts(city, n), 900)
    sched, _ = planner.core.schedule(899 * DT)
    assert planner.core.on_schedule.all()
    assert np.linalg.norm(pos - sched, axis=1).max() < 1.5


# -- ergodic -----------------------------------------------------------------------------
def kinematic_ergodic(name: str, city: City, n: int, ticks: int, seed: int = 0):
    planner = make_planner(name, flyover=False, separation=False, accel=100.0)
    start = starts(city, n, seed)
    planner.reset(MissionSpec(city=city), start.copy(), np.random.default_rng(seed))
    pos = start.copy()
    vel = np.zeros_like(pos)
    polys = pack_buildings(city)
    first = None
    free = 0
    for k in range(ticks):
        tg = planner.plan(k * DT, pos, vel)
        if first is None:
            first = planner.core.metric()
        speed = np.linalg.norm(planner.core.velocity, axis=1)
        assert np.allclose(speed, planner.spec.u_max)  # the law's constant speed u_max
        vel = tg.velocity
        pos = pos + vel * DT
        d, _ = signed_distance(pos[:, :2], polys)
        free += int((d > 0).sum())
    return first, planner.core.metric(), free / (ticks * n)


@pytest.mark.parametrize("name", ["ergodic", "biased-ergodic"])
def test_ergodic_metric_falls(name):
    first, last, _ = kinematic_ergodic(name, preset_city("tall-dense", 0), 10, 2000)
    assert last < 0.1 * first


def test_biased_ergodic_spends_more_time_over_free_space():
    city = preset_city("tall-dense", 0)
    _, _, plain = kinematic_ergodic("ergodic", city, 10, 3000, seed=3)
    _, _, biased = kinematic_ergodic("biased-ergodic", city, 10, 3000, seed=3)
    assert biased > plain + 0.02


def test_free_space_coefficients_match_a_grid_quadrature():
    from planners.ergodic import normalisers, target_coefficients, wavenumbers

    tilted = Building(((12.0, 8.0), (20.0, 12.0), (16.0, 20.0), (8.0, 16.0)), 10.0)
    city = City("two", (40.0, 30.0), (box(25.0, 5.0, 33.0, 12.0, 8.0), tilted))
    K = 6
    mu = target_coefficients(city, K, "free", quadrature=0.02)
    step = 0.05
    xs = np.arange(step / 2, 40.0, step)
    ys = np.arange(step / 2, 30.0, step)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    free = ~shapely.contains_xy(city.footprints, gx.ravel(), gy.ravel())
    k1, k2 = wavenumbers(city.extent, K)
    h = normalisers(city.extent, K)
    px, py = gx.ravel()[free], gy.ravel()[free]
    ref = (np.cos(np.outer(k1, px)) @ np.cos(np.outer(py, k2))) / len(px) / h
    np.testing.assert_allclose(mu, ref, atol=2e-4 * abs(ref[0, 0]))


def test_sobolev_weights_and_ergodic_metric_are_the_documented_formula_by_hand():
    # Lambda_k = (1 + |k|^2)^(-(d+1)/2), d = 2: on a 20 x 10 m map with K = 2 the wavenumbers
    # are k1 in {0, pi/20}, k2 in {0, pi/10}
    from planners.ergodic import sobolev_weights

    a, b = math.pi / 20, math.pi / 10
    lam = np.array([[1.0, (1 + b * b) ** -1.5],
                    [(1 + a * a) ** -1.5, (1 + a * a + b * b) ** -1.5]])
    np.testing.assert_allclose(sobolev_weights((20.0, 10.0), 2), lam, rtol=1e-12)
    # the metric sum_k Lambda_k (C_k / (N t) - mu_k)^2 for one drone seen at two points, one
    # tick each: C_k / (N t) is the mean of f_k over the two, mu uniform over the map is
    # 1 / h_0 at k = 0 and zero elsewhere; h_k = sqrt(l1 c1 l2 c2), c = 1 at k = 0 and 1/2 else
    h = np.sqrt(np.outer([20.0, 10.0], [10.0, 5.0]))
    def f(x, y):
        return np.outer([1.0, math.cos(a * x)], [1.0, math.cos(b * y)]) / h
    p1, p2 = (6.0, 3.0), (13.0, 8.0)
    mean = (f(*p1) + f(*p2)) / 2
    mu = np.zeros((2, 2))
    mu[0, 0] = 1.0 / math.sqrt(200.0)
    expected = float(np.sum(lam * (mean - mu) ** 2))
    city = empty_city((20.0, 10.0))
    planner = make_planner("ergodic", K=2, flyover=False, separation=False)
    spec = MissionSpec(city=city)
    planner.reset(spec, np.array([[*p1, 4.0]]), np.random.default_rng(0))
    planner.plan(0.0, np.array([[*p1, 4.0]]), np.zeros((1, 3)))
    planner.plan(spec.tick, np.array([[*p2, 4.0]]), np.zeros((1, 3)))
    assert planner.core.metric() == pytest.approx(expected, rel=1e-9)
    assert expected > 1e-4  # the two points are far from ergodic: the metric is not ~0 by luck
    # and the law steers along -B, B = sum_k Lambda_k S_k grad f_k at the drone, S_k = C_k - N t mu_k
    t = 2 * spec.tick
    S = spec.tick * (f(*p1) + f(*p2)) - t * mu
    x, y = p2
    gx = np.outer([0.0, -a * math.sin(a * x)], [1.0, math.cos(b * y)]) / h
    gy = np.outer([1.0, math.cos(a * x)], [0.0, -b * math.sin(b * y)]) / h
    B = np.array([np.sum(lam * S * gx), np.sum(lam * S * gy)])
    np.testing.assert_allclose(planner.core.direction[0], -B / np.linalg.norm(B), atol=1e-9)


# -- avoiding-ergodic ------------------------------------------------------------------------
@pytest.mark.parametrize("preset", ["tall-dense", "short-dense", "mixed"])
def test_avoiding_ergodic_never_enters_a_footprint(preset):
    city = preset_city(preset, 1)
    tall = pack_buildings(city, min_height=4.0 - 2.0)
    for seed in range(3):
        planner = make_planner("avoiding-ergodic")
        n = 10
        start = starts(city, n, seed)
        planner.reset(MissionSpec(city=city), start.copy(), np.random.default_rng(seed))
        pos = start.copy()
        vel = np.zeros_like(pos)
        for k in range(800):
            tg = planner.plan(k * DT, pos, vel)
            d_target, _ = signed_distance(tg.position[:, :2], tall)
            assert d_target.min() > HALF_WIDTH, f"target inside a footprint at tick {k}"
            assert np.allclose(tg.position[:, 2], 4.0)
            vel = tg.velocity
            pos = pos + vel * DT
            d_pos, _ = signed_distance(pos[:, :2], tall)
            assert d_pos.min() > HALF_WIDTH, f"drone inside a footprint at tick {k}"


# -- voronoi ---------------------------------------------------------------------------------
@settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(1, 30), seed=st.integers(0, 10 ** 6))
def test_voronoi_cells_partition_the_map(n, seed):
    extent = (50.96, 39.33)
    pts = np.random.default_rng(seed).uniform((0, 0), extent, size=(n, 2))
    cells = voronoi_cells(pts, extent)
    areas = shapely.area(cells)
    assert np.isclose(areas.sum(), extent[0] * extent[1], rtol=1e-9)
    assert np.isclose(shapely.union_all(cells).area, extent[0] * extent[1], rtol=1e-9)  # no overlap
    assert shapely.contains_xy(cells, pts[:, 0], pts[:, 1]).all() or n == 1
    assert np.allclose(cell_centroids(pts, extent), shapely.get_coordinates(shapely.centroid(cells)))


def test_voronoi_generators_stay_inside_and_stacked_drones_are_pulled_apart():
    # drones stacked in z share an (x, y); drones off or on the map's edge; Qhull needs
    # distinct generators strictly inside, and the planner wants them moved as little as that
    from planners.voronoi import _condition

    extent, size = (50.0, 40.0), 50.0
    pts = np.array([[10.0, 5.0]] * 4                        # four drones stacked over one point
                   + [[30.0, 5.0], [20.0, 5.0]]              # the same y: between the repeats in y
                   + [[-3.0, 20.0], [55.0, 41.0], [25.0, 40.0], [0.0, 0.0]]   # outside, on the edges
                   + [[33.0, 33.0]])
    p = _condition(pts, extent)
    assert ((p > 0.0) & (p < extent)).all()                  # strictly inside
    assert np.array_equal(p[[4, 5, 10]], pts[[4, 5, 10]])    # distinct inside points untouched
    edge = np.clip(pts[6:10], 0.0, extent)
    assert np.allclose(p[6:10], edge, rtol=0.0, atol=1.01e-6 * size) and not np.array_equal(p[6:10], edge)
    moved = np.sort(np.linalg.norm(p[:4] - pts[:4], axis=1))
    assert moved[0] == 0.0 and np.allclose(moved[1:], 1e-4 * size)   # one stays, three move 5 mm
    gaps = np.linalg.norm(p[:4, None] - p[None, :4], axis=2)[np.triu_indices(4, 1)]
    assert gaps.min() > 1e-5 * size                           # to four distinct places
    assert np.array_equal(_condition(pts, extent), p)         # the same every time
    alone = _condition(pts[6:], extent)                       # the edge points with no stack about
    assert ((alone > 0.0) & (alone < extent)).all() and np.array_equal(alone, p[6:])
    eps = 1e-6 * size                                         # how far inside the edge
    assert p[9].tolist() == [eps, eps] and p[7].tolist() == [extent[0] - eps, extent[1] - eps]
    # a stack in the far corner: nudged apart and still inside; a pair 1 um apart counts as a
    # stack; two drones alone on one point; a stack interleaved with a point of the same y
    corner = _condition([[50.0, 40.0]] * 4 + [[7.0, 7.0], [7.0 + 1e-6, 7.0]], extent)
    assert ((corner > 0.0) & (corner < extent)).all()
    assert len(np.unique(corner[:4], axis=0)) == 4 and np.linalg.norm(corner[5] - corner[4]) > 1e-5 * size
    pair = _condition([[12.0, 9.0], [12.0, 9.0]], extent)
    assert np.isclose(np.linalg.norm(pair[1] - pair[0]), 1e-4 * size)
    mixed = _condition([[10.0, 5.0], [20.0, 5.0], [10.0, 5.0], [10.0, 5.0]], extent)
    assert len(np.unique(mixed, axis=0)) == 4 and mixed[1].tolist() == [20.0, 5.0]
    cells = voronoi_cells(pts, extent)
    assert np.isclose(shapely.area(cells).sum(), extent[0] * extent[1], rtol=1e-9)
    assert (shapely.area(cells) > 0.0).all()
    assert shapely.contains_xy(cells, p[:, 0], p[:, 1]).all()   # each drone's cell holds its generator


def test_voronoi_repartitions_every_ten_ticks_by_default_and_every_k_when_asked():
    # the core recomputes its goals from the drones' positions only on its refresh ticks;
    # in between, drones that moved keep the goals of the last partition
    from planners.voronoi import VoronoiConfig, VoronoiCore

    city = empty_city((50.0, 40.0))
    spec = MissionSpec(city=city)
    rng = np.random.default_rng(3)
    for refresh, expected in ((None, [0, 10, 20]), (4, [0, 4, 8, 12, 16, 20, 24])):
        config = VoronoiConfig() if refresh is None else VoronoiConfig(refresh_ticks=refresh)
        core = VoronoiCore(config)
        core.reset(spec, starts(city, 6, seed=1), np.random.default_rng(0))
        changed, last = [], None
        for k in range(25):
            xy = rng.uniform((1.0, 1.0), (49.0, 39.0), (6, 2))
            core.plan(k * DT, np.column_stack([xy, np.full(6, 4.0)]), np.zeros((6, 3)))
            if last is None or not np.array_equal(core.goals, last):
                changed.append(k)
                assert np.allclose(core.goals, cell_centroids(xy, city.extent))
            last = core.goals.copy()
        assert changed == expected


def test_voronoi_reachable_region_leaves_out_only_what_is_too_tall_to_cross():
    from planners.voronoi import VoronoiConfig, reachable_region

    tall, short = box(10.0, 10.0, 20.0, 20.0, 12.0), box(30.0, 10.0, 40.0, 20.0, 1.5)
    # 3 m: too tall to cross at 4 m with 2 m of clearance, though below the sensing altitude
    middling = box(10.0, 26.0, 20.0, 34.0, 3.0)
    spec = MissionSpec(city=City("three", (50.0, 40.0), (tall, short, middling)))
    config = VoronoiConfig()
    region = reachable_region(spec, config)
    keep_out = config.flyover_margin + 0.3          # the flyover margin and the hull's half width
    assert spec.altitude - spec.clearance < tall.height and short.height < spec.altitude - spec.clearance
    assert spec.altitude - spec.clearance < middling.height < spec.altitude
    assert not region.contains(shapely.Point(15.0, 30.0))
    # a roof exactly the clearance below the sensing altitude is crossed with that clearance kept
    level = box(30.0, 26.0, 40.0, 34.0, spec.altitude - spec.clearance)
    assert reachable_region(MissionSpec(city=City("level", (50.0, 40.0), (level,))), config).contains(
        shapely.Point(35.0, 30.0))
    x0, y0, x1, y1 = spec.map_box
    expected = shapely.box(x0, y0, x1, y1).difference(tall.polygon.buffer(keep_out)).difference(
        middling.polygon.buffer(keep_out))
    assert region.symmetric_difference(expected).area < 1e-9
    assert region.contains(shapely.Point(35.0, 15.0))           # over the short roof
    assert not region.contains(shapely.Point(15.0, 15.0))
    assert not region.contains(shapely.Point(20.0 + keep_out - 0.05, 15.0))
    assert region.contains(shapely.Point(20.0 + keep_out + 0.05, 15.0))


def test_voronoi_conditioning_finds_repeats_wherever_they_sort_and_mirrors_nudges_into_every_corner():
    from planners.voronoi import _condition

    extent, size = (50.0, 40.0), 50.0
    eps, nudge = 1e-6 * size, 1e-4 * size
    # a repeat with a point of the same x between the two in the input: sorting on x alone
    # would keep the repeats apart and never see them
    between = _condition([[10.0, 5.0], [10.0, 8.0], [10.0, 5.0]], extent)
    assert len(np.unique(between, axis=0)) == 3 and between[1].tolist() == [10.0, 8.0]
    # a repeat in the middle of the sorted order: the repeat moves, its neighbours do not
    middle = _condition([[1.0, 1.0], [2.0, 2.0], [2.0, 2.0], [3.0, 3.0]], extent)
    assert len(np.unique(middle, axis=0)) == 4 and middle[[0, 3]].tolist() == [[1.0, 1.0], [3.0, 3.0]]
    # a pair stacked in each corner: the repeat's golden-angle nudge (cos 2.4, sin 2.4) times
    # 1e-4 of the map, mirrored back in across an edge it would cross, never clipped onto its twin
    step = nudge * np.array([math.cos(2.4), math.sin(2.4)])
    for corner in ([0.0, 0.0], [50.0, 0.0], [0.0, 40.0], [50.0, 40.0]):
        p = _condition([corner, corner], extent)
        twin = np.clip(corner, eps, np.array(extent) - eps)
        expected = twin + step
        for axis, top in ((0, extent[0]), (1, extent[1])):
            if expected[axis] > top - eps:
                expected[axis] = 2.0 * (top - eps) - expected[axis]
            if expected[axis] < eps:
                expected[axis] = 2.0 * eps - expected[axis]
        assert np.array_equal(np.sort(p, axis=0), np.sort(np.array([twin, expected]), axis=0)), corner
        assert ((p >= eps) & (p <= np.array(extent) - eps)).all()
        assert np.linalg.norm(p[0] - p[1]) == pytest.approx(nudge)
    # a column of 162 drones stacked on the top edge: the 161st repeat's nudge runs nearly
    # along the edge (sin(2.4 * 161) = 0.016: 1.6 eps up), and it too is mirrored back inside
    column = _condition([[25.0, 40.0]] * 162, extent)
    assert ((column >= eps) & (column <= np.array(extent) - eps)).all()
    assert len(np.unique(column, axis=0)) == 162


def test_voronoi_refresh_ticks_take_every_value_from_1_to_1000():
    from planners.voronoi import VoronoiConfig

    for ticks in (1, 1000):
        assert make_planner("voronoi", refresh_ticks=ticks).config.refresh_ticks == ticks
    for ticks in (0, 1001):
        with pytest.raises(ConfigError) as err:
            make_planner("voronoi", refresh_ticks=ticks)
        assert err.value.field == "refresh_ticks" and "1" in str(err.value) and "1000" in str(err.value)
    assert VoronoiConfig().refresh_ticks == 10   # the paper's partition update: once a second


def test_voronoi_free_space_goals_leave_the_keep_outs_and_keep_a_small_free_part():
    from planners.voronoi import VoronoiConfig, free_space_goals, reachable_region

    config = VoronoiConfig(free_space_targets=True)
    # two drones, two halves; a tall tower at the middle of each half: the free part's
    # centroid is the tower's centre, so both goals must be moved out to reachable ground
    towers = (box(4.0, 9.0, 6.0, 11.0, 12.0), box(14.0, 9.0, 16.0, 11.0, 12.0))
    spec = MissionSpec(city=City("towers", (20.0, 20.0), towers))
    cells = voronoi_cells(np.array([[5.0, 10.0], [15.0, 10.0]]), spec.city.extent)
    region = reachable_region(spec, config)
    goals = free_space_goals(cells, spec.city, region)
    keep_out = config.flyover_margin + 0.3
    for goal, tower, cell in zip(goals, towers, cells):
        assert tower.polygon.distance(shapely.Point(goal)) >= keep_out - 1e-9
        assert region.distance(shapely.Point(goal)) < 1e-9 and cell.distance(shapely.Point(goal)) < 1e-9
        # the nearest reachable point: no reachable point of the cell is nearer the centroid
        assert np.linalg.norm(goal - np.array(tower.polygon.centroid.coords[0])) == pytest.approx(
            keep_out + 1.0, abs=1e-6)
    # a cell whose free part is small (0.5 m2, a strip along the top) but not empty: its
    # goal is that strip's centroid, not the cell's
    roof = box(0.0, 0.0, 10.0, 9.95, 1.0)
    strip_city = City("strip", (10.0, 10.0), (roof,))
    cell = voronoi_cells(np.array([[5.0, 5.0]]), strip_city.extent)
    whole = shapely.box(0.0, 0.0, 10.0, 10.0)
    goal = free_space_goals(cell, strip_city, whole)
    assert goal[0] == pytest.approx([5.0, 9.975])
    # a cell that meets free space along an edge only (its free part is a line, no area):
    # it has no free part, so its goal is the cell's own centroid
    left = box(0.0, 0.0, 5.0, 10.0, 1.0)
    halves = voronoi_cells(np.array([[2.5, 5.0], [7.5, 5.0]]), (10.0, 10.0))
    edge_goals = free_space_goals(halves, City("half", (10.0, 10.0), (left,)), whole)
    assert edge_goals.tolist() == [[2.5, 5.0], [7.5, 5.0]]
    # nowhere reachable at all (every goal is out, there is nothing to move it to): the goals
    # stay the free parts' centroids, and nothing fails
    nowhere = free_space_goals(cells, spec.city, shapely.Polygon())
    assert np.allclose(nowhere, [[5.0, 10.0], [15.0, 10.0]])


@pytest.mark.parametrize("seed", range(5))
def test_lloyd_steps_never_increase_the_coverage_energy(seed):
    extent = (64.26, 53.8)
    pts = np.random.default_rng(seed).uniform((0, 0), extent, size=(12, 2))
    energy = [coverage_energy(pts, extent)]
    for _ in range(40):
        pts = lloyd_step(pts, extent)
        energy.append(coverage_energy(pts, extent))
    assert np.all(np.diff(energy) <= 1e-9 * energy[0])
    assert energy[-1] < energy[0]


def test_coverage_energy_matches_a_grid_quadrature():
    extent = (30.0, 20.0)
    pts = np.random.default_rng(3).uniform((0, 0), extent, size=(6, 2))
    step = 0.05
    gx, gy = np.meshgrid(np.arange(step / 2, 30, step), np.arange(step / 2, 20, step), indexing="ij")
    q = np.column_stack([gx.ravel(), gy.ravel()])
    d2 = ((q[:, None, :] - pts[None, :, :]) ** 2).sum(axis=2).min(axis=1)
    assert np.isclose(coverage_energy(pts, extent), d2.sum() * step * step, rtol=1e-3)


def test_voronoi_drones_settle_on_their_centroids():
    city = empty_city((50.96, 39.33))
    n = 10
    planner = make_planner("voronoi")
    pos = fly(planner, city, starts(city, n, seed=2), 2500)
    centroids = cell_centroids(pos[:, :2], city.extent)
    assert np.linalg.norm(pos[:, :2] - centroids, axis=1).max() < 0.1


def test_voronoi_paper_default_hovers_over_a_roof_and_free_space_variant_does_not():
    # one drone: its cell is the whole map, whose centroid is inside the building
    city = City("one", (40.0, 30.0), (box(15.0, 10.0, 25.0, 20.0, 12.0),))
    start = np.array([[5.0, 5.0, 4.0]])
    paper = make_planner("voronoi")
    pos = fly(paper, city, start, 600)
    assert np.allclose(pos[0, :2], (20.0, 15.0), atol=0.05) and pos[0, 2] >= 12.0 + 2.0 - 0.5
    tg = paper.plan(600 * DT, pos, np.zeros((1, 3)))
    assert not tg.observing[0] and tg.position[0, 2] >= 14.0
    free = make_planner("voronoi", free_space_targets=True)
    pos = fly(free, city, start, 600)
    d, _ = signed_distance(pos[:, :2], pack_buildings(city))
    assert d[0] > 1.0 and abs(pos[0, 2] - 4.0) < 0.1


# -- rectangular -----------------------------------------------------------------------------
@pytest.mark.parametrize("extent", [(50.96, 39.33), (56.25, 53.03), (147.0, 59.0), (20.0, 80.0)])
def test_rectangles_partition_the_map(extent):
    area = extent[0] * extent[1]
    for n in range(1, 26):
        rects = rectangles(n, extent)
        assert rects.shape == (n, 4)
        polys = shapely.box(rects[:, 0], rects[:, 1], rects[:, 2], rects[:, 3])
        assert np.isclose(shapely.area(polys).sum(), area, rtol=1e-12)
        assert np.isclose(shapely.union_all(polys).area, area, rtol=1e-9)   # no overlap, no gap
        assert np.allclose(shapely.area(polys), area / n, rtol=1e-9)        # equal shares
        cols = rows_for(n, extent)
        assert sum(cols) == n and max(cols) - min(cols) <= 1


@pytest.mark.parametrize("extent, n", [((60.0, 60.0), k * k) for k in range(1, 6)]
                         + [((200.0, 100.0), 2), ((200.0, 100.0), 8), ((300.0, 100.0), 3), ((100.0, 300.0), 12)])
def test_rectangles_are_squares_wherever_the_map_allows(extent, n):
    rects = rectangles(n, extent)
    side = math.sqrt(extent[0] * extent[1] / n)
    assert np.allclose(rects[:, 2] - rects[:, 0], side, rtol=1e-9)
    assert np.allclose(rects[:, 3] - rects[:, 1], side, rtol=1e-9)


def test_rectangle_rows_tie_to_fewer_rows():
    # two drones on a square map: two columns (1:2 each) or two rows (2:1 each) are as square;
    # the fewer rows win
    assert rows_for(2, (50.0, 50.0)) == [2]
    assert rows_for(2, (50.0, 100.0)) == [1, 1]                  # two squares, one above the other


@pytest.mark.parametrize("extent", [(50.96, 39.33), (56.25, 53.03), (20.0, 80.0), (100.3, 70.7)])
def test_rectangles_end_exactly_on_the_map_edges(extent):
    # summed row heights can miss the top edge by rounding; the last row and column end on it
    for n in range(1, 26):
        rects = rectangles(n, extent)
        assert rects[:, 3].max() == extent[1] and rects[:, 2].max() == extent[0]
        assert rects[:, 1].min() == 0.0 and rects[:, 0].min() == 0.0


def test_rectangular_free_space_goal_lies_in_the_drones_own_rectangle():
    city = preset_city("tall-dense", 0)
    n = 10
    planner = make_planner("rectangular", free_space_targets=True)
    fly(planner, city, starts(city, n, seed=2), 1)
    core = planner.core
    cells = shapely.box(core.rects[:, 0], core.rects[:, 1], core.rects[:, 2], core.rects[:, 3])
    goals = shapely.points(core.goals[:, 0], core.goals[:, 1])
    own = cells[core.assignment]
    assert (shapely.distance(own, goals) < 1e-9).all()
    footprints = shapely.union_all([b.polygon for b in city.buildings])
    moved = ~np.isclose(core.goals, np.column_stack([(core.rects[core.assignment, 0] + core.rects[core.assignment, 2]) / 2,
                                                     (core.rects[core.assignment, 1] + core.rects[core.assignment, 3]) / 2])).all(axis=1)
    assert moved.any()                                          # some centre was in a building
    assert not shapely.contains(footprints, goals).any()        # no goal is


def test_rectangular_goals_are_the_rectangle_centres_by_default_as_in_the_paper():
    # the same city and drones as above, where some centres lie in buildings: by default
    # every goal is still its rectangle's centre (the planner flies over what covers it)
    city = preset_city("tall-dense", 0)
    planner = make_planner("rectangular")
    fly(planner, city, starts(city, 10, seed=2), 1)
    core = planner.core
    rects = core.rects[core.assignment]
    centres = np.column_stack([(rects[:, 0] + rects[:, 2]) / 2, (rects[:, 1] + rects[:, 3]) / 2])
    assert np.allclose(core.goals[:, :2], centres)
    footprints = shapely.union_all([b.polygon for b in city.buildings])
    assert shapely.contains(footprints, shapely.points(centres[:, 0], centres[:, 1])).any()


def test_rectangular_assigns_one_rectangle_each_and_holds_its_centre():
    city = empty_city((50.0, 40.0))
    n = 7
    planner = make_planner("rectangular")
    pos = fly(planner, city, starts(city, n, seed=4), 400)
    core = planner.core
    assert sorted(core.assignment) == list(range(n))
    centres = np.column_stack([(core.rects[:, 0] + core.rects[:, 2]) / 2, (core.rects[:, 1] + core.rects[:, 3]) / 2])
    assert np.allclose(pos[:, :2], centres[core.assignment], atol=0.05)
    # the assignment minimises the total distance from the starts
    from scipy.optimize import linear_sum_assignment

    start = starts(city, n, seed=4)
    cost = np.linalg.norm(start[:, None, :2] - centres[None], axis=2)
    r, c = linear_sum_assignment(cost)
    assert np.isclose(cost[np.arange(n), core.assignment].sum(), cost[r, c].sum())


# -- flyOverBuildings ------------------------------------------------------------------------
@pytest.mark.parametrize("name", FLYOVER_NAMES)
@pytest.mark.parametrize("preset", ["tall-dense", "short-dense"])
def test_targets_over_tall_footprints_are_above_the_roof(name, preset):
    city = preset_city(preset, 0)
    tall = pack_buildings(city, min_height=4.0 - 2.0)
    roofs = tall.heights
    body = pack_buildings(city)
    crossed = [0]

    def check(k, pos, tg):
        d, b = signed_distance(tg.position[:, :2], tall)
        over = d <= 0
        if over.any():
            crossed[0] += int(over.sum())
            assert (tg.position[over, 2] >= roofs[b[over]] + 2.0 - 1e-9).all(), f"low target at tick {k}"
        # and no drone is ever inside a footprint (with its half-width) below the roof
        dp, bp = signed_distance(pos[:, :2], body)
        inside = dp < HALF_WIDTH
        assert (pos[inside, 2] > body.heights[bp[inside]]).all(), f"drone in a building at tick {k}"

    fly(make_planner(name), city, starts(city, 10, seed=5), 1200, on_tick=check)
    if name in ("ergodic", "lawnmower"):
        assert crossed[0] > 0  # the check did bite


def test_low_buildings_are_not_detoured():
    city = City("low", (40.0, 30.0), (box(10.0, 10.0, 30.0, 20.0, 1.5),))   # <= h~ - clearance
    raster = required_altitude_raster(MissionSpec(city=city), planner_config("ergodic"))
    assert (raster.z == 4.0).all()
    planner = make_planner("rectangular")
    heights = []
    fly(planner, city, np.array([[5.0, 15.0, 4.0]]), 200,
        on_tick=lambda k, pos, tg: heights.append(tg.position[0, 2]))
    assert np.allclose(heights, 4.0)


def test_repaired_lawnmower_cycle_is_high_wherever_it_is_near_a_tall_building():
    city = preset_city("tall-sparse", 0)
    config = planner_config("lawnmower")
    raster = required_altitude_raster(MissionSpec(city=city), config)
    planar = boustrophedon(city.extent, 4.0, 0.1)
    path = repair_path(planar, raster, 4.0, ahead=3.0)
    assert np.allclose(path[0], path[-1])
    for a, b in zip(path[:-1], path[1:]):
        horiz = np.hypot(*(b[:2] - a[:2]))
        assert horiz < 1e-9 or abs(b[2] - a[2]) < 1e-9   # level legs and vertical legs only
        if horiz > 0:
            pts = a[:2] + np.linspace(0, 1, max(int(horiz / 0.1), 2))[:, None] * (b[:2] - a[:2])
            assert (raster.lookup(pts) <= a[2] + 1e-9).all()


@settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(x0=st.floats(8.0, 20.0), y0=st.floats(8.0, 14.0), w=st.floats(2.0, 10.0), d=st.floats(2.0, 8.0),
       h=st.floats(2.5, 30.0), sx=st.floats(1.5, 38.5), gx=st.floats(1.5, 38.5))
def test_rectangular_drone_crosses_any_building_without_entering_it(x0, y0, w, d, h, sx, gx):
    city = City("one", (40.0, 30.0), (box(x0, y0, x0 + w, y0 + d, h),))
    # start below, goal above the building: the straight way crosses it for many draws
    start = np.array([[sx, 2.0, 4.0]])
    tall = pack_buildings(city)
    planner = make_planner("rectangular", free_space_targets=False)
    planner.reset(MissionSpec(city=city), start, np.random.default_rng(0))
    planner.core.goals = np.array([[gx, 28.0]])
    pos = start.copy()
    vel = np.zeros((1, 3))
    for k in range(700):
        tg = planner.plan(k * DT, pos, vel)
        step = tg.position - pos
        hstep = np.hypot(*step[0, :2])
        new = pos.copy()
        new[0, :2] += step[0, :2] * min(1.0, 3.0 * DT / max(hstep, 1e-12))
        new[0, 2] += np.clip(step[0, 2], -0.15, 0.25)
        vel = (new - pos) / DT
        pos = new
        dist, _ = signed_distance(pos[:, :2], tall)
        if dist[0] < HALF_WIDTH:
            assert pos[0, 2] > h + 0.5
    assert np.hypot(*(pos[0, :2] - (gx, 28.0))) < 0.1 and abs(pos[0, 2] - 4.0) < 0.2


# -- separation ------------------------------------------------------------------------------
@pytest.mark.parametrize("separation", [True, False])
def test_separation_keeps_head_on_drones_apart(separation):
    city = empty_city((40.0, 30.0))
    start = np.array([[5.0, 15.0, 4.0], [35.0, 15.0, 4.0]])
    planner = make_planner("rectangular", separation=separation)
    planner.reset(MissionSpec(city=city), start, np.random.default_rng(0))
    planner.core.goals = np.array([[35.0, 15.0], [5.0, 15.0]])   # swap places, head on
    closest = [np.inf]

    def watch(k, pos, tg):
        closest[0] = min(closest[0], float(np.hypot(*(pos[0, :2] - pos[1, :2]))))

    pos = start.copy()
    vel = np.zeros_like(pos)
    for k in range(300):
        tg = planner.plan(k * DT, pos, vel)
        watch(k, pos, tg)
        step = tg.position - pos
        h = np.hypot(step[:, 0], step[:, 1])
        new = pos.copy()
        new[:, :2] += step[:, :2] * np.minimum(1.0, 3.0 * DT / np.maximum(h, 1e-12))[:, None]
        vel = (new - pos) / DT
        pos = new
    if separation:
        assert closest[0] > 1.5
        assert np.allclose(pos[:, :2], [[35.0, 15.0], [5.0, 15.0]], atol=0.1)   # and they still pass
    else:
        assert closest[0] < 1.0


def _stacked_pair(city, lower, upper, lower_goal, goal_z=None):
    """One separation pass over a stacked pair: the lower drone must climb over a building
    to reach its goal, the upper one descends onto the lower one's column."""
    from types import SimpleNamespace

    from planners.geometry import AltitudeRaster
    from planners.separation import Separation

    spec = MissionSpec(city=city)
    keep_out = SimpleNamespace(raster=AltitudeRaster(city, spec.altitude, 2.0, 1.5),
                               roofs=AltitudeRaster(city, spec.altitude, 0.0, 0.0))
    layer = Separation(keep_out=keep_out)
    layer.reset(spec, 2)
    pos = np.array([lower, upper], dtype=float)
    required = float(keep_out.raster.lookup(np.array(lower_goal[:2]))[0]) if goal_z is None else goal_z
    targets = Targets(position=np.array([[*lower_goal[:2], required], [*upper[:2], lower[2]]], dtype=float),
                      velocity=np.zeros((2, 3)), acceleration=np.zeros((2, 3)), yaw=np.zeros(2),
                      observing=np.zeros(2, dtype=bool))
    layer.apply(0.0, pos, np.zeros((2, 3)), targets)
    return keep_out, targets


@pytest.mark.parametrize("goal, goal_z", [((30.0, 10.0), None),    # its way on is over the east block
                                          ((12.0, 10.0), 30.0)])   # it climbs in place (a crossing's start)
def test_a_lower_drone_blocked_under_another_steps_out_of_its_column(goal, goal_z):
    city = City("street", (40.0, 30.0), (box(22.0, 2.0, 38.0, 28.0, 20.0),))
    keep_out, tg = _stacked_pair(city, lower=(12.0, 10.0, 4.0), upper=(12.3, 10.0, 6.0), lower_goal=goal,
                                 goal_z=goal_z)
    lower = tg.position[0]
    assert np.hypot(*(lower[:2] - [12.3, 10.0])) >= 2.4                     # out of the upper one's column
    assert keep_out.raster.lookup(lower[:2])[0] <= 4.0 + 1e-9                # onto ground it is high enough for
    assert lower[2] <= 4.0 + 1e-9                                           # and not climbing while stacked
    assert tg.position[1, 2] >= 4.0 + 1.5 - 1e-9                            # the upper one keeps its gap


def test_a_lower_drone_with_no_room_to_step_aside_waits_where_it_is():
    # a 4 x 4 m pocket at the map's east edge: every step of 2.5 m ends on a wall or past the edge
    city = City("pocket", (40.0, 30.0), (box(0.0, 0.0, 40.0, 8.0, 20.0), box(0.0, 12.0, 40.0, 30.0, 20.0),
                                         box(0.0, 8.0, 36.0, 12.0, 20.0)))
    keep_out, tg = _stacked_pair(city, lower=(38.5, 10.0, 4.0), upper=(38.5, 10.2, 6.0), lower_goal=(20.0, 20.0))
    assert keep_out.raster.lookup(np.array([38.5, 10.0]))[0] <= 4.0     # (the pocket itself is open)
    assert np.allclose(tg.position[0, :2], [38.5, 10.0])


def test_separation_is_a_layer_that_can_be_switched_off():
    from planners.separation import Separation

    on = make_planner("ergodic")
    off = make_planner("ergodic", separation=False)
    assert on.layer(Separation) is not None and off.layer(Separation) is None
    assert make_planner("avoiding-ergodic").layer(FlyOver) is None
    assert all(make_planner(n).layer(FlyOver) is not None for n in FLYOVER_NAMES)


# -- lawnmower placement -----------------------------------------------------------------------
@pytest.mark.parametrize("width", [39.33, 53.8, 20.0, 9.0])
@pytest.mark.parametrize("phase", [0.0, 0.13, 0.5, 0.77, 0.999])
def test_shifted_lanes_cover_the_sweep(width, phase):
    from planners.lawnmower import lane_offsets

    swath = 7.2
    lanes = lane_offsets(width, swath, phase)
    assert len(lanes) % 2 == 0 and (np.diff(lanes) > 0).all() and (np.diff(lanes) <= swath + 1e-9).all()
    assert lanes[0] >= 1.0 - 1e-9 and lanes[-1] <= width - 1.0 + 1e-9
    ys = np.linspace(0.0, width, 2001)
    assert (np.abs(ys[:, None] - lanes[None, :]).min(axis=1) <= swath / 2 + 1e-9).all()
    cycle = boustrophedon((60.0, width), 4.0, 0.1, "x", phase)
    rect = shapely.box(0, 0, 60.0, width)
    assert shapely.LineString(cycle).buffer(4.0).intersection(rect).area >= 0.99 * rect.area


def _share_by_sampling(path: np.ndarray, ceiling: float) -> float:
    """Share of a 3D polyline's length at or below `ceiling`, from 5 cm samples."""
    low = total = 0.0
    for a, b in zip(path[:-1], path[1:]):
        length = float(np.linalg.norm(b - a))
        if length == 0:
            continue
        k = max(int(length / 0.05), 1)
        z = a[2] + (np.arange(k) + 0.5) / k * (b[2] - a[2])
        low += length * float((z <= ceiling + 1e-9).mean())
        total += length
    return low / total


@pytest.mark.parametrize("preset", ["tall-dense", "tall-sparse", "short-dense", "short-sparse", "mixed"])
def test_default_lawnmower_cycle_keeps_half_the_best_placements_share_in_the_band(preset):
    from planners.flyover import lead_distance

    city = preset_city(preset, 0)
    spec = MissionSpec(city=city)
    config = planner_config("lawnmower")
    raster = required_altitude_raster(spec, config)
    ahead = lead_distance(spec, config.schedule_speed * spec.u_max)
    ceiling = spec.altitude + 0.5
    best = max(_share_by_sampling(repair_path(boustrophedon(city.extent, spec.footprint_radius, config.overlap,
                                                            axis, phase), raster, spec.altitude, ahead=ahead),
                                  ceiling)
               for axis in ("x", "y") for phase in np.arange(24) / 24)
    assert best > 0.2   # there is something to keep
    for seed in range(4):
        planner = make_planner("lawnmower")
        planner.reset(spec, starts(city, 4, seed), np.random.default_rng(seed))
        flown = _share_by_sampling(planner.core.cycle.vertices, ceiling)
        assert flown >= 0.5 * best, f"{preset} seed {seed}: {flown:.3f} of a best {best:.3f}"
        assert planner.core.report()["cycle_observing_share"] == pytest.approx(flown, abs=0.01)


def test_lawnmower_placement_is_drawn_from_the_seed_and_best_is_best():
    city = preset_city("short-dense", 0)
    picks = set()
    for seed in range(6):
        planner = make_planner("lawnmower")
        planner.reset(MissionSpec(city=city), starts(city, 3, seed), np.random.default_rng(seed))
        r = planner.core.report()
        picks.add((r["sweep_axis"], r["lane_phase"]))
    assert len(picks) > 1
    best = make_planner("lawnmower", placement="best")
    best.reset(MissionSpec(city=city), starts(city, 3), np.random.default_rng(0))
    paper = make_planner("lawnmower", placement="paper")
    paper.reset(MissionSpec(city=city), starts(city, 3), np.random.default_rng(0))
    r_best, r_paper = best.core.report(), paper.core.report()
    assert r_best["cycle_observing_share"] == r_best["best_placement_observing_share"]
    assert r_paper["lane_phase"] is None and r_paper["cycle_observing_share"] < 0.05   # every pass on a roof row


# -- avoiding-ergodic: the local minima of the blend ----------------------------------------------
def _blend(city: City, xy, law, paper: bool, vel=None, side=1.0, stuck=0.0, escape=0.0, dt=0.1):
    from planners.ergodic import ErgodicCore, _avoid_blend

    config = planner_config("avoiding-ergodic", paper_blend=paper)
    core = ErgodicCore(config, "free", avoid=True)
    core.reset(MissionSpec(city=city), np.array([[*xy, 4.0]]), np.random.default_rng(0))
    o = core.obstacles
    out = np.zeros((1, 2))
    v = np.zeros((1, 3)) if vel is None else np.asarray(vel, dtype=float).reshape(1, 3)
    law = np.asarray(law, dtype=float).reshape(1, 2) / np.linalg.norm(law)
    st_, es = np.array([stuck]), np.array([escape])
    _avoid_blend(np.array([xy], dtype=float), v, law, o.vertices, o.counts, o.bounds, core.d_wall, config.influence,
                 core.extent, core._edge, core._vanish, dt, 0.3, core._stuck_time, config.escape_time,
                 np.array([side]), st_, es, out)
    return out[0], st_[0], es[0]


def test_map_edge_is_part_of_the_field():
    # a drone 1 m from the west edge and 1 m from a wall to its east, the law pointing along x:
    # the paper's blend points out of the map (which the map bounds cancel: pinned); with the
    # edge in the field, the two pushes cancel and the law's direction is kept
    city = City("edge", (40.0, 30.0), (box(2.2, 5.0, 20.0, 25.0, 20.0),))
    paper, _, _ = _blend(city, (1.2, 15.0), (0.3, 1.0), paper=True)
    fixed, _, _ = _blend(city, (1.2, 15.0), (0.3, 1.0), paper=False)
    assert paper[0] < -0.9                     # straight out of the map
    assert abs(fixed[0]) < 0.5 and fixed[1] > 0.8
    # far from every wall and edge the law is untouched
    alone, _, _ = _blend(city, (30.0, 15.0), (0.6, 0.8), paper=False)
    np.testing.assert_allclose(alone, [0.6, 0.8], atol=1e-12)


def test_blend_never_vanishes_in_front_of_a_wall():
    # law straight at a wall, at the distance where alpha = 1/2: the paper's blend is zero
    city = City("wall", (40.0, 30.0), (box(20.0, 5.0, 30.0, 25.0, 20.0),))
    config = planner_config("avoiding-ergodic")
    d_half = 0.5 * (config.influence + 0.5 + config.wall_margin)
    out, _, _ = _blend(city, (20.0 - d_half, 15.0), (1.0, 0.0), paper=False)
    assert np.linalg.norm(out) == pytest.approx(1.0) and abs(out[1]) > 0.9   # slides along the wall
    # a law leaning to one side slides that way
    lean, _, _ = _blend(city, (20.0 - d_half, 15.0), (1.0, -0.05), paper=False)
    assert lean[1] < -0.5


def test_a_stuck_drone_escapes_along_the_nearest_wall():
    city = City("wall", (40.0, 30.0), (box(20.0, 5.0, 30.0, 25.0, 20.0),))
    out, stuck, escape = _blend(city, (18.5, 15.0), (1.0, 0.0), paper=False, stuck=1.95, side=1.0)
    assert escape > 0 and stuck == 0.0
    assert out[0] <= 0.0 and out[1] > 0.2                # off the wall and along it, on its side
    plain, _, _ = _blend(city, (18.5, 15.0), (1.0, 0.0), paper=False)
    assert abs(plain[1]) < 1e-9                          # not stuck: the blend is straight off the wall
    _, stuck_paper, escape_paper = _blend(city, (18.5, 15.0), (1.0, 0.0), paper=True, stuck=1.95)
    assert escape_paper == 0.0


def test_the_lawnmower_return_leg_flies_above_the_turns_it_runs_along():
    city = empty_city((50.0, 40.0))
    planner = make_planner("lawnmower", placement="paper")
    planner.reset(MissionSpec(city=city), starts(city, 2), np.random.default_rng(0))
    v = planner.core.cycle.vertices
    planar = planner.core.planar
    lanes = v[:-3]
    assert np.allclose(lanes[:, 2], 4.0)                       # every pass and turn at h~
    # the return leg 6 m above them (planners/README.md), beyond the separation layer's 5 m stacked band
    assert np.allclose(v[-3:-1, 2], 4.0 + 6.0)
    assert np.allclose(v[-4, :2], planar[-2]) and np.allclose(v[-1], v[0])


def test_lawnmower_drones_waiting_for_their_schedule_wait_apart():
    city = empty_city((50.0, 40.0))
    planner = make_planner("lawnmower", separation=False)
    spot = np.array([[25.0, 20.0, 4.0]])
    starts_ = np.repeat(spot, 5, axis=0) + np.array([[0.0, 0.0, 0.0], [0.3, 0, 0], [0, 0.3, 0], [0.3, 0.3, 0], [0.1, 0.2, 0]])
    planner.reset(MissionSpec(city=city), starts_, np.random.default_rng(0))
    planner.plan(0.0, starts_, np.zeros_like(starts_))
    intercepts = planner.core.intercept[:, :2]
    d = np.linalg.norm(intercepts[:, None] - intercepts[None], axis=2) + np.eye(5) * 99
    assert d.min() >= 4.0   # five drones off schedule at one spot: five separate waiting points


def test_the_ergodic_law_is_mirrored_back_into_the_map_at_its_edge():
    from planners.ergodic import EDGE_REFLECT, _reflect_at_box

    box = np.array([1.0, 1.0, 49.0, 39.0])
    xy = np.array([[1.2, 20.0], [25.0, 38.9], [25.0, 20.0], [48.9, 1.1]])
    direction = np.array([[-0.8, 0.6], [0.6, 0.8], [-0.6, -0.8], [0.6, -0.8]])
    out = direction.copy()
    _reflect_at_box(xy, out, box, EDGE_REFLECT)
    # at the edge the outward part turns inward, the part along the edge is kept; inside nothing changes
    assert np.allclose(out, [[0.8, 0.6], [0.6, -0.8], [-0.6, -0.8], [-0.6, 0.8]])
    assert np.allclose(np.linalg.norm(out, axis=1), 1.0)


def test_a_lawnmower_grid_lane_on_the_half_swath_line_serves_the_edge_itself():
    from planners.lawnmower import lane_offsets

    # phase 0.5 of a 4 m swath puts grid lanes at 2, 6, 10, 14, 18 on a 20 m sweep: the
    # outer two lie exactly swath / 2 in, so no edge lane (at 1 m) is added; the odd count
    # gets one lane in the widest gap next to the map edge walls at 1 and 19 (2..6)
    np.testing.assert_allclose(lane_offsets(20.0, 4.0, 0.5), [2.0, 4.0, 6.0, 10.0, 14.0, 18.0], atol=1e-12)
    # shifted by 0.04 m, the first grid lane (2.04) leaves the low edge uncovered: an edge
    # lane joins at 1 m; the last (18.04) is within swath / 2 of the high edge, which gets none
    lanes = lane_offsets(20.0, 4.0, 0.51)
    np.testing.assert_allclose(lanes, [1.0, 2.04, 6.04, 10.04, 14.04, 18.04], atol=1e-12)


def test_the_lawnmower_cycle_times_level_legs_at_the_level_speed_and_vertical_legs_at_the_climb_limits():
    from planners.lawnmower import Cycle

    path = np.array([[0.0, 0.0, 5.0], [10.0, 0.0, 5.0], [10.0, 0.0, 8.0], [0.0, 0.0, 8.0], [0.0, 0.0, 5.0]])
    cycle = Cycle(path, level_speed=2.0, climb_speed=1.0, descent_speed=0.5)
    # 10 m at 2 m/s, 3 m up at 1 m/s, 10 m at 2 m/s, 3 m down at 0.5 m/s
    np.testing.assert_allclose(cycle.times, [0.0, 5.0, 8.0, 13.0, 19.0])
    assert cycle.length == pytest.approx(26.0) and cycle.period == pytest.approx(19.0)
    pos, vel = cycle.state_at(np.array([6.5, 16.0, 19.0 + 2.5]))
    np.testing.assert_allclose(pos, [[10.0, 0.0, 6.5], [0.0, 0.0, 6.5], [5.0, 0.0, 5.0]])
    np.testing.assert_allclose(vel, [[0.0, 0.0, 1.0], [0.0, 0.0, -0.5], [2.0, 0.0, 0.0]])
    arcs, times = np.array([0.0, 5.0, 10.0, 11.5, 23.0, 24.5]), np.array([0.0, 2.5, 5.0, 6.5, 13.0, 16.0])
    np.testing.assert_allclose(cycle.time_at(arcs), times)
    np.testing.assert_allclose(cycle.arc_at(times), arcs)


@pytest.mark.parametrize("axis", [0, 1])
def test_lawnmower_drones_due_in_one_call_get_intercepts_apart_from_each_other(axis):
    from planners.lawnmower import INTERCEPT_APART, _intercepts

    # three drones on one spot with one schedule time: alone, each would wait at the same point
    table = np.full((200, 3), 4.0)
    table[:, 1 - axis] = 0.0
    table[:, axis] = np.arange(200) * 0.5            # a straight schedule at 2.5 m/s, 0.2 s a row
    pos = np.zeros((3, 3))
    pos[:, axis] = 10.0
    base = np.zeros(3)
    taken = np.empty((3, 2))
    index = np.zeros(3, dtype=np.int64)
    wait = np.zeros(3)
    _intercepts(pos, base, table, 0.2, 5.0, 0.5, taken, 0, INTERCEPT_APART, index, wait)
    # each is the first row in reach in time (0.5 m slack) that lies 4 m (beyond the 3 m
    # separation radius) from the intercepts chosen before it
    reach = np.abs(table[:, axis] - 10.0) - 0.5 <= 5.0 * np.arange(200) * 0.2
    expected: list[int] = []
    for _ in range(3):
        clear = [j for j in np.flatnonzero(reach)
                 if all(np.linalg.norm(table[j, :2] - table[e, :2]) >= 4.0 for e in expected)]
        expected.append(clear[0])
    np.testing.assert_array_equal(index, expected)
    np.testing.assert_allclose(wait, index * 0.2)


# Every numeric planner option's range and default, as the planner docs give them:
# "[" / "]" a bound that is allowed, "(" / ")" one that is not. Ticks are 0.1 s.
OPTION_RANGES = {
    "yaw": ("[", -math.pi, math.pi, "]", 0.0),            # any heading, one turn
    "separation_radius": ("(", 0.0, 20.0, "]", 3.0),      # reset also asks for 3 vehicle half-widths
    "flyover_margin": ("(", 0.0, 10.0, "]", 1.0),
    "climb_lead": ("[", 0.5, 50.0, "]", 2.0),
    "wall_margin": ("[", 0.0, 5.0, "]", 0.5),
    "lookahead": ("[", 0.0, 5.0, "]", 0.05),              # half a tick
    "K": ("[", 1, 64, "]", 10),                           # the paper's 10 terms per axis
    "accel": ("(", 0.0, 100.0, "]", 4.0),
    "leash": ("[", 0.0, 10.0, "]", 0.2),
    "quadrature": ("[", 0.005, 1.0, "]", 0.05),
    "influence": ("[", 0.5, 50.0, "]", 3.5),
    "vanish": ("[", 0.0, 1.0, "]", 0.5),
    "stuck_time": ("[", 0.1, 600.0, "]", 2.0),
    "escape_time": ("[", 0.1, 600.0, "]", 3.0),
    "overlap": ("[", 0.0, 1.0, ")", 0.1),                 # a share of the footprint; all of it is no sweep
    "schedule_speed": ("[", 0.1, 1.0, ")", 0.9),          # below u_max, so late drones catch up
    "placement_floor": ("[", 0.0, 1.0, "]", 0.6),         # a share of the best placement's share
    "placement_candidates": ("[", 1, 256, "]", 12),
    "chase_refresh": ("[", 1, 1000, "]", 10),             # once a second
    "refresh_ticks": ("[", 1, 1000, "]", 10),             # the paper's partition update: once a second
}


def _option_configs() -> list[type]:
    from planners import AvoidanceConfig

    # in the registry's order: a set's differs between processes, and xdist workers must agree
    return [*dict.fromkeys(type(planner_config(name)) for name in NAMES), AvoidanceConfig]


@pytest.mark.parametrize("config_type", _option_configs(), ids=lambda c: c.__name__)
def test_each_numeric_planner_option_takes_its_documented_range_and_default(config_type):
    assert_documented_ranges(config_type, OPTION_RANGES)


@pytest.mark.parametrize("phase", [None, 0.0, 0.3, 0.5, 0.99])
def test_a_lawnmower_sweep_one_swath_wide_is_one_pass_down_its_middle(phase):
    from planners.lawnmower import lane_offsets

    np.testing.assert_allclose(lane_offsets(7.2, 7.2, phase), [3.6])
    assert len(lane_offsets(7.3, 7.2, phase)) == 2


def test_lawnmower_passes_end_at_least_a_metre_inside_the_map_without_overlap():
    # overlap 0: the footprint reaches the edge from the pass end itself, but no pass comes
    # nearer the map edge than 1 m (EDGE_IN)
    for extent in ((60.0, 40.0), (40.0, 60.0), (10.0, 3.0)):
        cycle = boustrophedon(extent, 4.0, 0.0, "auto")
        assert (cycle >= 1.0 - 1e-12).all() and (cycle <= np.array(extent) - 1.0 + 1e-12).all(), cycle


def test_a_lawnmower_cycle_time_a_hair_before_a_whole_period_is_the_closing_vertex():
    from planners.lawnmower import Cycle

    path = np.array([[0.0, 0.0, 5.0], [10.0, 0.0, 5.0], [10.0, 0.0, 8.0], [0.0, 0.0, 8.0], [0.0, 0.0, 5.0]])
    cycle = Cycle(path, level_speed=2.0, climb_speed=1.0, descent_speed=0.5)
    # -1e-20 wraps to the period itself in floating point: the end of the last segment
    pos, vel = cycle.state_at(np.array([-1e-20]))
    np.testing.assert_allclose(pos, [[0.0, 0.0, 5.0]])
    np.testing.assert_allclose(vel, [[0.0, 0.0, -0.5]])


def test_the_lawnmower_cycle_flies_level_at_0_9_u_max_and_climbs_and_descends_at_0_8_of_the_limits():
    spec = MissionSpec(city=empty_city())
    planner = make_planner("lawnmower", separation=False, flyover=False)
    planner.reset(spec, starts(spec.city, 3, separation=4.0), np.random.default_rng(0))
    cycle = planner.core.cycle
    step = np.diff(cycle.vertices, axis=0)
    duration = np.diff(cycle.times)
    vertical = np.hypot(step[:, 0], step[:, 1]) < 1e-9
    up, down = vertical & (step[:, 2] > 0), vertical & (step[:, 2] < 0)
    assert up.any() and down.any()     # the lifted return leg: a climb onto it, a descent off it
    np.testing.assert_allclose(duration[up], step[up, 2] / (0.8 * spec.climb_rate))
    np.testing.assert_allclose(duration[down], -step[down, 2] / (0.8 * spec.descent_rate))
    level = ~vertical
    np.testing.assert_allclose(duration[level], np.linalg.norm(step[level], axis=1) / (0.9 * spec.u_max))


class _RecordingRng:
    """A Generator that notes each uniform draw's bounds."""

    def __init__(self, seed: int) -> None:
        self.rng, self.uniform_bounds = np.random.default_rng(seed), []

    def uniform(self, low=0.0, high=1.0, size=None):
        self.uniform_bounds.append((low, high))
        return self.rng.uniform(low, high, size)

    def __getattr__(self, name):
        return getattr(self.rng, name)


def test_the_lawnmower_team_phase_is_drawn_on_the_whole_cycle_once():
    city = empty_city()
    from planners.lawnmower import LawnmowerConfig, LawnmowerCore

    rng = _RecordingRng(3)
    core = LawnmowerCore(LawnmowerConfig(separation=False))
    core.reset(MissionSpec(city=city), starts(city, 4, separation=4.0), rng)
    length = core.cycle_length
    assert rng.uniform_bounds == [(0.0, length)]     # phi_0 uniform on [0, L)


def _open_map_lawnmower(starts_=((25.0, 20.0, 4.0),), **options):
    """The lawnmower's core, reset without separation on an empty 50 x 40 m map."""
    planner = make_planner("lawnmower", separation=False, **options)
    planner.reset(MissionSpec(city=empty_city((50.0, 40.0))), np.array(starts_, dtype=float), np.random.default_rng(0))
    return planner.core


def test_a_map_too_small_for_a_lawnmower_pass_is_refused_not_flown_as_a_bounce():
    # 2.5 m across: the one pass ends 1.25 m in from both ends, so it is a point; lifting
    # a return leg off it would leave a cycle that only climbs and descends
    city = City("tiny", (2.5, 2.5), ())
    planner = make_planner("lawnmower", separation=False)
    with pytest.raises(ConfigError) as err:
        planner.reset(MissionSpec(city=city), np.array([[1.25, 1.25, 0.2]]), np.random.default_rng(0))
    assert err.value.field == "extent" and "too small" in err.value.detail


@pytest.mark.parametrize("extent, axis, placement", [((60.0, 40.0), "auto", "paper"), ((40.0, 60.0), "auto", "paper"),
                                                     ((50.0, 50.0), "auto", "paper"),
                                                     ((60.0, 40.0), "y", "seeded"), ((40.0, 60.0), "any", "best")])
def test_the_lawnmower_reports_the_sweep_axis_its_passes_run_along(extent, axis, placement):
    city = empty_city(extent)
    planner = make_planner("lawnmower", separation=False, axis=axis, placement=placement)
    planner.reset(MissionSpec(city=city), starts(city, 2, separation=4.0), np.random.default_rng(1))
    report = planner.core.report()
    planar = planner.core.planar
    first_pass = np.abs(planar[1] - planar[0])     # the cycle starts down its first pass
    assert report["sweep_axis"] == ("x" if first_pass[0] > first_pass[1] else "y")
    if placement == "paper":
        assert report["sweep_axis"] == ("x" if extent[0] >= extent[1] else "y") and report["lane_phase"] is None
    elif axis in ("x", "y"):
        assert report["sweep_axis"] == axis and 0.0 <= report["lane_phase"] < 1.0


def test_a_chasing_lawnmower_drone_gets_a_new_intercept_every_chase_refresh_ticks():
    city = empty_city((50.0, 40.0))
    planner = make_planner("lawnmower", separation=False, chase_refresh=10)
    far = np.array([[25.0, 20.0, 30.0]])          # 26 m above the lanes: a long chase
    planner.reset(MissionSpec(city=city), far, np.random.default_rng(0))
    planner.plan(0.0, far, np.zeros_like(far))
    first, due = planner.core.intercept.copy(), planner.core.intercept_time[0]
    assert due > 1.0                               # the first intercept is still ahead at tick 10
    moved = np.array([[5.0, 5.0, 4.0]])            # the drone is somewhere else now, off schedule
    for k in range(1, 10):
        planner.plan(0.1 * k, moved, np.zeros_like(moved))
        np.testing.assert_array_equal(planner.core.intercept, first)   # kept between refreshes
    targets = planner.core.plan(1.0, moved, np.zeros_like(moved))   # the core's own targets, before flying over
    assert not np.allclose(planner.core.intercept, first)            # recomputed from where it is
    np.testing.assert_array_equal(targets.position, planner.core.intercept)
    np.testing.assert_array_equal(targets.velocity, 0.0)              # it waits there if early
    second = planner.core.intercept.copy()
    assert planner.core.intercept_time[0] > 2.0                      # still ahead when the next refresh is due
    moved_again = np.array([[45.0, 35.0, 4.0]])
    for k in range(11, 20):
        planner.core.plan(0.1 * k, moved_again, np.zeros_like(moved_again))
        np.testing.assert_array_equal(planner.core.intercept, second)  # ten ticks between refreshes, every time
    planner.core.plan(2.0, moved_again, np.zeros_like(moved_again))
    assert not np.allclose(planner.core.intercept, second)


def test_with_no_clear_intercept_a_lawnmower_drone_takes_the_first_it_can_reach_or_else_the_last_row():
    from planners.lawnmower import INTERCEPT_APART, _intercepts

    table = np.full((20, 3), 4.0)
    table[:, 0], table[:, 1] = np.arange(20) * 0.5, 0.0       # 0 .. 9.5 m along x, 0.2 s a row
    taken = np.zeros((3, 2))
    taken[:2, 0] = (2.5, 7.5)                                  # every row within 4 m of one of these
    index, wait = np.zeros(1, dtype=np.int64), np.zeros(1)
    # from x = 8 at 5 m/s (less 0.5 m slack) the first row in reach is x = 2.5 after 1 s
    _intercepts(np.array([[8.0, 0.0, 4.0]]), np.zeros(1), table, 0.2, 5.0, 0.5, taken, 2, INTERCEPT_APART,
                index, wait)
    assert index[0] == 5 and wait[0] == pytest.approx(1.0)
    # on the schedule's own point, that is the row of now
    _intercepts(np.array([[0.0, 0.0, 4.0]]), np.zeros(1), table, 0.2, 5.0, 0.5, taken, 2, INTERCEPT_APART,
                index, wait)
    assert index[0] == 0 and wait[0] == 0.0
    # 100 m away nothing is in reach within the table: the last row, as late as the table goes
    _intercepts(np.array([[8.0, 100.0, 4.0]]), np.zeros(1), table, 0.2, 5.0, 0.5, taken, 2, INTERCEPT_APART,
                index, wait)
    assert index[0] == 19 and wait[0] == pytest.approx(19 * 0.2)


def test_a_lawnmower_drone_on_schedule_starts_chasing_only_past_four_metres_off_it():
    core = _open_map_lawnmower()

    def plan_at(t, offset):
        scheduled, _ = core.schedule(t)
        at = scheduled + np.array([[offset, 0.0, 0.0]])
        return core.plan(t, at, np.zeros_like(at)), scheduled      # before flying over leads them

    # 1.4 m off joins the schedule; from then on up to 4 m off it is kept (hysteresis)
    for k, offset in enumerate([1.4, 3.9, -3.9, 2.0]):
        targets, scheduled = plan_at(0.1 * k, offset)
        assert core.on_schedule[0], offset
        np.testing.assert_allclose(targets.position, scheduled)
    targets, scheduled = plan_at(0.4, 4.1)
    assert not core.on_schedule[0] and not np.allclose(targets.position, scheduled)
    # chasing, it joins again only within 1.5 m
    plan_at(0.5, 2.0)
    assert not core.on_schedule[0]
    plan_at(0.6, 1.4)
    assert core.on_schedule[0]


def test_a_lawnmower_path_that_never_passes_the_last_pass_end_keeps_its_return_leg_as_it_is():
    from planners.lawnmower import lift_return_leg

    path = np.array([[0.0, 0.0, 4.0], [10.0, 0.0, 4.0], [10.0, 5.0, 4.0], [0.0, 0.0, 4.0]])
    planar = np.array([[0.0, 0.0], [20.0, 0.0], [0.0, 0.0]])       # its last pass ends at (20, 0)
    np.testing.assert_array_equal(lift_return_leg(path, planar, 6.0), path)
    passing = np.array([[0.0, 0.0], [10.0, 5.0], [0.0, 0.0]])
    np.testing.assert_array_equal(lift_return_leg(path, passing, 0.0), path)       # no lift: nothing added
    np.testing.assert_allclose(lift_return_leg(path, passing, 0.5)[:, 2], [4.0, 4.0, 4.0, 4.5, 4.5, 4.0])
    lifted = lift_return_leg(path, passing, 6.0)
    np.testing.assert_allclose(lifted[:, 2], [4.0, 4.0, 4.0, 10.0, 10.0, 4.0])


def test_a_lawnmower_path_of_no_length_has_no_share_in_the_band():
    from planners.lawnmower import observing_share

    assert observing_share(np.array([[3.0, 3.0, 4.0], [3.0, 3.0, 4.0]]), ceiling=4.5) == 0.0
    assert observing_share(np.array([[0.0, 0.0, 4.5], [10.0, 0.0, 4.5]]), ceiling=4.5) == 1.0   # at it: in the band
    assert observing_share(np.array([[0.0, 0.0, 4.0], [0.0, 0.0, 4.5]]), ceiling=4.25) == pytest.approx(0.5)
    assert observing_share(np.array([[0.0, 0.0, 4.0], [0.0, 0.0, 4.5]]), ceiling=10.0) == 1.0   # all of it, no more
    assert observing_share(np.array([[0.0, 0.0, 4.0], [0.5, 0.0, 4.0]]), ceiling=4.5) == 1.0   # short, but all in
    assert observing_share(np.array([[0.0, 0.0, 4.0], [10.0, 0.0, 4.0], [10.0, 0.0, 8.0]]), ceiling=6.0) == \
        pytest.approx(12.0 / 14.0)


def test_lawnmower_lanes_lie_one_swath_of_2_r_1_minus_overlap_apart():
    city = empty_city((60.0, 40.0))
    spec = MissionSpec(city=city)
    planner = make_planner("lawnmower", separation=False, overlap=0.25, placement="paper", axis="x")
    planner.reset(spec, starts(city, 2, separation=4.0), np.random.default_rng(0))
    swath = 2.0 * spec.footprint_radius * 0.75
    assert planner.core.swath == pytest.approx(swath)
    lanes = np.unique(np.round(planner.core.planar[:, 1], 9))
    # the paper's placement: the outer passes swath / 2 in, the rest at most a swath apart
    assert lanes[0] == pytest.approx(swath / 2) and lanes[-1] == pytest.approx(40.0 - swath / 2)
    assert np.diff(lanes).max() <= swath + 1e-9


@pytest.mark.parametrize("band", [0.0, 0.5])
def test_a_lawnmower_drone_on_its_pass_at_the_altitude_is_observing_with_a_band_of_zero_too(band):
    from urbansim.spec import SensingSpec

    city = empty_city((50.0, 40.0))
    spec = MissionSpec(city=city, sensing=SensingSpec(band=band))
    planner = make_planner("lawnmower", separation=False, flyover=False)
    planner.reset(spec, np.array([[25.0, 20.0, 4.0]]), np.random.default_rng(0))
    core = planner.core
    on_lane = 0.0
    while core.schedule(on_lane)[0][0, 2] != spec.altitude:     # a time on a pass, not the lifted return leg
        on_lane += 1.0
    at, _ = core.schedule(on_lane)
    core.on_schedule[:] = True
    assert core.plan(on_lane, at, np.zeros_like(at)).observing[0]    # |z - h~| <= band: in the band
    lifted = on_lane
    while core.schedule(lifted)[0][0, 2] <= spec.above_band:        # on the lifted return leg, above it
        lifted += 1.0
    high, _ = core.schedule(lifted)
    assert not core.plan(lifted, high, np.zeros_like(high)).observing[0]


def test_a_lawnmower_drone_exactly_four_metres_off_schedule_stays_on_it_and_one_and_a_half_joins_it():
    core = _open_map_lawnmower()
    at, _ = core.schedule(0.0)
    core.plan(0.0, at, np.zeros_like(at))
    assert core.on_schedule[0]
    above, _ = core.schedule(0.1)
    above = above + np.array([[0.0, 0.0, 4.0]])                # exactly 4 m: 4 + 4 - 4 has no round-off
    core.plan(0.1, above, np.zeros_like(above))
    assert core.on_schedule[0]
    core.plan(0.2, core.schedule(0.2)[0] + np.array([[0.0, 0.0, 4.5]]), np.zeros((1, 3)))
    assert not core.on_schedule[0]
    core.plan(0.3, core.schedule(0.3)[0] + np.array([[0.0, 0.0, 1.5]]), np.zeros((1, 3)))
    assert core.on_schedule[0]                                 # and exactly 1.5 m off joins it again


def test_a_chasing_lawnmower_drone_right_below_its_schedule_point_needs_no_wait():
    core = _open_map_lawnmower()
    below, _ = core.schedule(0.0)
    below = below - np.array([[0.0, 0.0, 2.0]])                # 2 m off, so chasing; horizontally on it
    core.plan(0.0, below, np.zeros_like(below))
    assert not core.on_schedule[0]
    # within the 0.5 m slack the row of the schedule's own time is in reach at once
    assert core.intercept_time[0] == 0.0
    assert np.linalg.norm(core.intercept[0, :2] - below[0, :2]) <= 0.5


@pytest.mark.parametrize("waits_until", [0.0, 5.0])
def test_a_new_lawnmower_intercept_keeps_clear_of_one_another_drone_already_waits_at(waits_until):
    core = _open_map_lawnmower([[25.0, 20.0, 4.0], [20.0, 10.0, 4.0]])
    scheduled, _ = core.schedule(0.0)
    spot = scheduled[1]                                  # drone 1 could intercept here at once...
    core.intercept[0] = spot                             # ...but drone 0 already waits there, not due
    core.intercept_time[0] = waits_until                 # (its schedule reaches it now, or in 5 s)
    core.last_refresh[0] = core.tick_index
    at = np.vstack([scheduled[0] + [0.0, 0.0, 10.0], spot - [0.0, 0.0, 2.0]])   # both off schedule
    core.plan(0.0, at, np.zeros_like(at))
    np.testing.assert_array_equal(core.intercept[0], spot)
    assert np.linalg.norm(core.intercept[1, :2] - spot[:2]) >= 4.0


def test_a_lawnmower_cycle_that_repeats_its_closing_vertex_stays_finite_to_the_period_end():
    from planners.lawnmower import Cycle

    path = np.array([[0.0, 0.0, 4.0], [10.0, 0.0, 4.0], [10.0, 5.0, 4.0], [0.0, 0.0, 4.0], [0.0, 0.0, 4.0]])
    cycle = Cycle(path, level_speed=2.0, climb_speed=1.0, descent_speed=1.0)
    pos, vel = cycle.state_at(np.array([-1e-20, 1.0, cycle.period / 2]))
    assert np.isfinite(pos).all() and np.isfinite(vel).all()
    np.testing.assert_allclose(pos[0], [0.0, 0.0, 4.0])


def test_a_lawnmower_cycle_times_short_legs_at_their_own_speeds():
    from planners.lawnmower import Cycle

    path = np.array([[0.0, 0.0, 4.0], [10.0, 0.0, 4.0], [10.0, 0.0, 4.5], [0.0, 0.0, 4.5], [0.0, 0.0, 4.0]])
    cycle = Cycle(path, level_speed=2.0, climb_speed=1.0, descent_speed=0.25)
    np.testing.assert_allclose(cycle.times, [0.0, 5.0, 5.5, 10.5, 12.5])   # 0.5 m up at 1, down at 0.25 m/s
    # a level leg shorter than a metre is timed at the level speed too
    short = Cycle(np.array([[0.0, 0.0, 4.0], [0.5, 0.0, 4.0], [0.5, 0.2, 4.0], [0.0, 0.0, 4.0]]),
                  level_speed=2.0, climb_speed=1.0, descent_speed=0.25)
    np.testing.assert_allclose(np.diff(short.times), np.array([0.5, 0.2, math.hypot(0.5, 0.2)]) / 2.0)


def test_the_lawnmower_return_leg_is_lifted_from_the_last_visit_of_the_last_pass_end():
    from planners.lawnmower import lift_return_leg

    planar = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.0], [0.0, 5.0], [0.0, 0.0]])
    # the repaired path reaches the last pass's end (0, 5) high, then descends onto it
    path = np.array([[0.0, 0.0, 4.0], [10.0, 0.0, 4.0], [10.0, 5.0, 4.0], [0.0, 5.0, 8.0], [0.0, 5.0, 4.0],
                     [0.0, 0.0, 4.0]])
    lifted = lift_return_leg(path, planar, 6.0)
    np.testing.assert_allclose(lifted, [[0.0, 0.0, 4.0], [10.0, 0.0, 4.0], [10.0, 5.0, 4.0], [0.0, 5.0, 8.0],
                                        [0.0, 5.0, 4.0], [0.0, 5.0, 10.0], [0.0, 0.0, 10.0], [0.0, 0.0, 4.0]])
    # a return leg repaired over a roof 0.6 m past that end is lifted from the end itself
    path = np.array([[0.0, 0.0, 4.0], [10.0, 0.0, 4.0], [10.0, 5.0, 4.0], [0.0, 5.0, 4.0], [0.0, 4.4, 4.0],
                     [0.0, 4.4, 8.0], [0.0, 0.0, 8.0], [0.0, 0.0, 4.0]])
    lifted = lift_return_leg(path, planar, 6.0)
    np.testing.assert_allclose(lifted, [[0.0, 0.0, 4.0], [10.0, 0.0, 4.0], [10.0, 5.0, 4.0], [0.0, 5.0, 4.0],
                                        [0.0, 5.0, 10.0], [0.0, 4.4, 10.0], [0.0, 4.4, 14.0], [0.0, 0.0, 14.0],
                                        [0.0, 0.0, 10.0], [0.0, 0.0, 4.0]])


def test_a_lawnmower_intercept_is_the_first_schedule_point_reachable_at_0_95_u_max():
    core = _open_map_lawnmower()
    spec = core.spec
    at = np.array([[25.0, 20.0, 4.0]])
    core.plan(0.0, at, np.zeros_like(at))
    # the schedule sampled every table step from the drone's place on it now: each row before
    # the intercept lies further than 0.95 u_max x its lead (less 0.5 m of slack) from the drone
    step = core.table_step
    assert 0.19 < step <= 0.2          # the schedule is searched every 0.2 s (or a little less)
    base = int(np.floor((core.time_offsets[0] % core.cycle.period) / step))
    lead = np.arange(int(round(core.intercept_time[0] / step)) + 1)
    ahead, _ = core.cycle.state_at((base + lead) * step)
    distance = np.linalg.norm(ahead[:, :2] - at[0, :2], axis=1)
    reachable = distance - 0.5 <= 0.95 * spec.u_max * lead * step
    assert reachable[-1] and not reachable[:-1].any()
    np.testing.assert_allclose(core.intercept[0], ahead[-1], atol=1e-6)


def test_lawnmower_passes_end_at_most_half_a_swath_inside_the_map():
    # overlap 0.5: the footprint (r = 4) would reach the edge from 3.46 m in, but a pass ends
    # at most swath / 2 = r (1 - overlap) = 2 m in, so neighbouring turns stay a swath apart
    cycle = boustrophedon((60.0, 40.0), 4.0, 0.5, "x")
    np.testing.assert_allclose(np.unique(cycle[:, 0]), [2.0, 58.0])
    # overlap 0.1: where the footprint reaches the edge midway to the next pass, r sqrt(1 - 0.9^2) in
    reach = 4.0 * math.sqrt(1.0 - 0.9 ** 2)
    np.testing.assert_allclose(np.unique(boustrophedon((60.0, 40.0), 4.0, 0.1, "x")[:, 0]), [reach, 60.0 - reach])


def test_a_narrow_lawnmower_sweep_fills_its_widest_inner_gap_and_stays_a_metre_in():
    from planners.lawnmower import lane_offsets

    # 5 m across, a 4 m swath at phase 0.6: the grid lane at 2.4, edge lanes at 1 and 4, and
    # the odd count evened in the widest gap between them (2.4 .. 4), never at the map edge
    np.testing.assert_allclose(lane_offsets(5.0, 4.0, 0.6), [1.0, 2.4, 3.2, 4.0], atol=1e-12)
    for phase in np.arange(0.0, 1.0, 0.05):
        lanes = lane_offsets(5.0, 4.0, phase)
        assert lanes.min() >= 1.0 - 1e-12 and lanes.max() <= 4.0 + 1e-12, phase


def test_paper_lawnmower_lanes_two_swaths_wide_are_two_passes():
    from planners.lawnmower import lane_offsets

    # (width - swath) / swath is exactly 1: two passes a swath apart, no third for round-off
    np.testing.assert_allclose(lane_offsets(14.4, 7.2), [3.6, 10.8])
