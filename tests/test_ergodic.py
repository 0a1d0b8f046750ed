"""The ergodic planners' pieces (`planners.ergodic`) against independent computations: the
Fourier terms against numerical quadrature, the control law, the avoidance blend, the hard
guard, the command and the edge reflection against plain per-drone references of the rules
the module docstring states (footprint distances from shapely), and the core's tick glue."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from scipy import integrate
from shapely.ops import nearest_points

from planners import ergodic as erg
from planners.base import PlannerConfig
from planners.plugins import make_planner
from tests.helpers import run_under_boundscheck
from urbansim.city import Building, City
from urbansim.errors import ConfigError
from urbansim.protocols import Targets
from urbansim.spec import MissionSpec


def _box(x0, y0, x1, y1, h):
    return Building(((x0, y0), (x1, y0), (x1, y1), (x0, y1)), h)


# a tall box, a tall triangle, a tall rotated square, a low box the law may pass over, and
# three small tall boxes under a metre apart (their vertex mean within a metre of their
# walls; gaps narrower than the guard keeps, where projecting out of one lands in another),
# a box whose x bound is below its y bound, and one 4 m tall (too tall to pass over at the
# sensing altitude of 4 m with 2 m clearance, lower than altitude + clearance), and two thin
# arms meeting at 30 degrees (a target between them is projected off one, then the other, a
# little further up each pass)
CITY = City("ergodic", (40.0, 30.0), (_box(10.0, 8.0, 16.0, 14.0, 12.0),
                                      Building(((24.0, 6.0), (31.0, 7.0), (27.0, 13.0)), 9.0),
                                      Building(((26.0, 18.0), (30.0, 21.0), (27.0, 25.0), (23.0, 22.0)), 15.0),
                                      _box(5.0, 20.0, 9.0, 24.0, 1.0),
                                      _box(33.0, 3.0, 34.5, 4.5, 10.0), _box(35.5, 3.0, 37.0, 4.5, 10.0),
                                      _box(34.0, 5.2, 36.0, 6.7, 10.0), _box(2.0, 10.0, 6.0, 16.0, 8.0),
                                      _box(18.0, 2.0, 21.0, 4.0, 4.0),
                                      Building(((20.0, 24.5), (18.964723819589917, 28.363703305156275),
                                                (18.385168323816476, 28.20841187809476),
                                                (19.42044450422656, 24.344708572938487)), 10.0),
                                      Building(((20.57955549577344, 24.344708572938487),
                                                (21.614831676183524, 28.20841187809476),
                                                (21.035276180410083, 28.363703305156275), (20.0, 24.5)), 10.0)))
SPEC = MissionSpec(city=CITY)

# the documented numbers, written out so that a changed constant shows
GUARD_LATENCY, EDGE_REFLECT, STUCK_SPEED, BRAKE_SHARE, PROJECT_GAP = 0.15, 0.5, 0.3, 0.5, 0.05
BRAKING_MODE = 4


def test_the_module_keeps_the_documented_numbers():
    assert (erg.GUARD_LATENCY, erg.EDGE_REFLECT, erg.STUCK_SPEED, erg.BRAKE_SHARE) == (
        GUARD_LATENCY, EDGE_REFLECT, STUCK_SPEED, BRAKE_SHARE)
    c = erg.AvoidingErgodicConfig()
    assert (c.K, c.lookahead, c.accel, c.leash, c.quadrature) == (10, 0.05, 4.0, 0.2, 0.05)
    assert (c.influence, c.wall_margin, c.paper_blend, c.vanish, c.stuck_time, c.escape_time) == (
        3.5, 0.5, False, 0.5, 2.0, 3.0)


# every option's range as the module documents it: (low, high, low open)
RANGES = {"K": (1, 64, False), "lookahead": (0.0, 5.0, False), "accel": (0.0, 100.0, True),
          "leash": (0.0, 10.0, False), "quadrature": (0.005, 1.0, False), "influence": (0.5, 50.0, False),
          "wall_margin": (0.0, 5.0, False), "vanish": (0.0, 1.0, False), "stuck_time": (0.1, 600.0, False),
          "escape_time": (0.1, 600.0, False)}


@pytest.mark.parametrize("name", RANGES)
def test_each_option_takes_its_documented_range_and_nothing_past_it(name):
    low, high, low_open = RANGES[name]
    spec = MissionSpec(city=CITY)
    small = 1 if name == "K" else 1e-9 * max(1.0, abs(high))

    def make(value):
        options = {name: value}
        if name in ("influence", "wall_margin"):   # the influence must stay beyond the wall distance
            options.setdefault("influence", 50.0)
            options.setdefault("wall_margin", 0.0)
        return erg.AvoidingErgodicConfig(**options).validate()

    make(high)
    make(low + small if low_open else low)
    for bad in (high + small, low - small) + ((low,) if low_open else ()):
        with pytest.raises(ConfigError) as err:
            make(bad)
        assert err.value.field.endswith(name), err.value.field
    assert spec is not None


# -- Fourier terms against quadrature ----------------------------------------------------
def test_wavenumbers_normalisers_and_weights_are_the_documented_formulas():
    extent, K = (40.0, 30.0), 5
    k1, k2 = erg.wavenumbers(extent, K)
    assert np.allclose(k1, [K1 * math.pi / 40.0 for K1 in range(K)], rtol=1e-15, atol=0)
    assert np.allclose(k2, [K2 * math.pi / 30.0 for K2 in range(K)], rtol=1e-15, atol=0)
    h = erg.normalisers(extent, K)
    for a in range(K):
        for b in range(K):
            ix = integrate.quad(lambda x: math.cos(k1[a] * x) ** 2, 0.0, 40.0, limit=200)[0]
            iy = integrate.quad(lambda y: math.cos(k2[b] * y) ** 2, 0.0, 30.0, limit=200)[0]
            assert h[a, b] == pytest.approx(math.sqrt(ix * iy), rel=1e-12)
            assert erg.sobolev_weights(extent, K)[a, b] == pytest.approx(
                (1.0 + k1[a] ** 2 + k2[b] ** 2) ** -1.5, rel=1e-14)


def test_cosine_integrals_match_quadrature():
    k = np.array([0.0, 0.3, 1.7, -2.2])
    got = erg._cos_integral(k, -1.5, 4.0)
    want = [integrate.quad(lambda x, kk=kk: math.cos(kk * x), -1.5, 4.0)[0] for kk in k]
    assert np.allclose(got, want, rtol=1e-12, atol=1e-13)
    assert got.dtype == float and erg._cos_integral(np.zeros(2, dtype=int), 1.0, 3.5).tolist() == [2.5, 2.5]


def _footprint_quadrature(building, k1, k2):
    """integral over the footprint of cos(k1 x) cos(k2 y), by scipy's adaptive quadrature
    over the polygon cut into vertical strips between its vertices' x."""
    poly = building.polygon
    xs = sorted({x for x, _ in building.footprint})
    total = 0.0
    for xa, xb in zip(xs[:-1], xs[1:]):
        def bounds(x):
            cut = poly.intersection(shapely.LineString([(x, -1e3), (x, 1e3)]))
            lo, hi = cut.bounds[1], cut.bounds[3]
            return lo, hi
        total += integrate.quad(lambda x: math.cos(k1 * x) * integrate.quad(
            lambda y: math.cos(k2 * y), *bounds(x), epsabs=1e-12)[0], xa, xb, epsabs=1e-11)[0]
    return total


@pytest.mark.parametrize("which", [0, 1, 2])
def test_footprint_integrals_match_adaptive_quadrature(which):
    building = CITY.buildings[which]
    city = City("one", CITY.extent, (building,))
    K = 4
    k1, k2 = erg.wavenumbers(city.extent, K)
    got = erg.footprint_integrals(city, K, quadrature=0.02)
    exact = building.is_axis_aligned_box
    for a in range(K):
        for b in range(K):
            want = _footprint_quadrature(building, k1[a], k2[b])
            # exact for a box; midpoint quadrature on a 2 cm grid otherwise
            assert got[a, b] == pytest.approx(want, rel=1e-12 if exact else 2e-3, abs=1e-11 if exact else 0.02)
    assert got[0, 0] == pytest.approx(building.polygon.area, rel=1e-12 if exact else 2e-3)


@pytest.mark.parametrize("step", [0.5, 0.3])
def test_a_footprint_that_is_no_box_is_integrated_by_the_midpoint_rule_on_its_bounds_grid(step):
    building = CITY.buildings[1]   # the triangle
    city = City("one", CITY.extent, (building,))
    K = 3
    k1, k2 = erg.wavenumbers(city.extent, K)
    x0, y0, x1, y1 = building.bounds
    want = np.zeros((K, K))
    for x in np.arange(x0 + step / 2, x1, step):   # the cells' midpoints
        for y in np.arange(y0 + step / 2, y1, step):
            if building.polygon.contains(shapely.Point(x, y)):
                want += np.outer(np.cos(k1 * x), np.cos(k2 * y)) * step * step
    assert np.allclose(erg.footprint_integrals(city, K, quadrature=step), want, rtol=1e-12, atol=1e-12)
    assert np.array_equal(erg.footprint_integrals(city, K), erg.footprint_integrals(city, K, 0.05))
    assert np.array_equal(erg.target_coefficients(city, K, "free"), erg.target_coefficients(city, K, "free", 0.05))


def test_target_coefficients_are_the_density_projected_on_the_basis():
    K = 3
    k1, k2 = erg.wavenumbers(CITY.extent, K)
    h = erg.normalisers(CITY.extent, K)
    vacant = erg.target_coefficients(CITY, K, "vacant")
    free = erg.target_coefficients(CITY, K, "free", quadrature=0.02)
    l1, l2 = CITY.extent
    built = sum(b.polygon.area for b in CITY.buildings)
    for a in range(K):
        for b in range(K):
            whole = integrate.dblquad(lambda y, x: math.cos(k1[a] * x) * math.cos(k2[b] * y), 0, l1, 0, l2)[0]
            assert vacant[a, b] == pytest.approx(whole / h[a, b] / (l1 * l2), abs=1e-12)
            inside = sum(_footprint_quadrature(bd, k1[a], k2[b]) for bd in CITY.buildings)
            assert free[a, b] == pytest.approx((whole - inside) / h[a, b] / (l1 * l2 - built), rel=2e-3, abs=2e-5)
    with pytest.raises(ValueError, match="unknown density 'dense'"):
        erg.target_coefficients(CITY, K, "dense")


# -- the control law ----------------------------------------------------------------------
def plain_law(xy, dt, t_total, k1, k2, inv_h, lam, mu, C, prev_dir):
    """C_k accumulated from the drones' positions; each drone's -B_j / |B_j| (or the
    previous direction where B_j vanishes)."""
    C = C.copy()
    n = len(xy)
    directions = np.empty((n, 2))
    for i, (x, y) in enumerate(xy):
        C += dt * np.outer(np.cos(k1 * x), np.cos(k2 * y)) * inv_h
    for i, (x, y) in enumerate(xy):
        S = C - n * t_total * mu
        grad_x = -np.outer(k1 * np.sin(k1 * x), np.cos(k2 * y)) * inv_h
        grad_y = -np.outer(np.cos(k1 * x), k2 * np.sin(k2 * y)) * inv_h
        B = np.array([np.sum(lam * S * grad_x), np.sum(lam * S * grad_y)])
        norm = np.linalg.norm(B)
        directions[i] = -B / norm if norm > 1e-300 else prev_dir[i]
    return C, directions


@pytest.mark.parametrize("K", [1, 2, 7])
def test_the_law_matches_the_plain_formula(K):
    rng = np.random.default_rng(K)
    n = 9
    k1, k2 = erg.wavenumbers(CITY.extent, K)
    inv_h = 1.0 / erg.normalisers(CITY.extent, K)
    lam = erg.sobolev_weights(CITY.extent, K)
    mu = erg.target_coefficients(CITY, K, "free")
    C = rng.uniform(0.0, 2.0, (K, K))
    xy = np.column_stack([rng.uniform(0, 40, n), rng.uniform(0, 30, n)])
    prev = rng.normal(size=(n, 2))
    want_C, want_dir = plain_law(xy, 0.1, 3.0, k1, k2, inv_h, lam, mu, C, prev)
    out = np.zeros((n, 2))
    erg._ergodic_step(xy, 0.1, 3.0, k1, k2, inv_h, lam, mu, C, prev, out)
    assert np.allclose(C, want_C, rtol=1e-13, atol=1e-15)
    assert np.allclose(out, want_dir, rtol=1e-9, atol=1e-12)
    if K == 1:   # the constant term has no gradient: every drone keeps its direction
        assert np.array_equal(out, prev)
    else:
        assert np.allclose(np.linalg.norm(out, axis=1), 1.0)


# -- avoidance: the blend -------------------------------------------------------------------
def _walls(px, py, polygons, d_inf):
    """(signed distance, outward unit normal) of every footprint nearer than d_inf, by shapely."""
    out = []
    point = shapely.Point(px, py)
    for poly in polygons:
        q = nearest_points(poly.exterior, point)[0]
        d = point.distance(poly.exterior)
        sd = -d if poly.contains(point) else d
        if sd >= d_inf:
            continue
        if sd > 1e-9:
            n = np.array([px - q.x, py - q.y]) / sd
        elif sd < -1e-9:
            n = np.array([q.x - px, q.y - py]) / -sd
        else:   # on the wall: away from the vertices' mean
            c = np.asarray(poly.exterior.coords)[:-1].mean(axis=0)
            away = np.array([px, py]) - c
            n = away / np.linalg.norm(away) if np.linalg.norm(away) >= 1e-12 else np.array([1.0, 0.0])
        out.append((sd, n, np.array([q.x, q.y])))
    return out


def _obstacles(spec=SPEC):
    return [b.polygon for b in spec.city.buildings if b.height > spec.altitude - spec.clearance]


def plain_blend(core, xy, vel, V, dt):
    """The repulsive blend, escape and fill-in for each drone; edits copies of the escape
    state and returns (directions, side, stuck, escape)."""
    c = core.config
    d_inf, d_wall = c.influence, core.d_wall
    edge, vanish, stuck_time = core._edge, core._vanish, core._stuck_time
    l1, l2 = core.spec.city.extent
    side, stuck, escape = core.side.copy(), core.stuck.copy(), core.escape.copy()
    polygons = _obstacles(core.spec)
    out = np.empty((len(xy), 2))
    for i, (px, py) in enumerate(xy):
        walls = [(sd, n) for sd, n, _ in _walls(px, py, polygons, d_inf)]
        walls += [(sd, n) for sd, n in ((px - edge, np.array([1.0, 0.0])), (l1 - edge - px, np.array([-1.0, 0.0])),
                                        (py - edge, np.array([0.0, 1.0])), (l2 - edge - py, np.array([0.0, -1.0])))
                  if sd < d_inf]
        F = sum((min(max((d_inf - sd) / (d_inf - d_wall), 0.0), 1.0) * n for sd, n in walls), np.zeros(2))
        near_sd, near_n = min(walls, key=lambda w: w[0]) if walls else (math.inf, np.zeros(2))
        v = V[i].copy()
        if escape[i] > 0.0:
            escape[i] -= dt
        elif math.hypot(*vel[i, :2]) < STUCK_SPEED:
            stuck[i] += dt
            if stuck[i] >= stuck_time and near_sd < d_inf:
                side[i], escape[i], stuck[i] = -side[i], c.escape_time, 0.0
        else:
            stuck[i] = 0.0
        if escape[i] > 0.0 and near_sd < d_inf:   # along the nearest wall
            v = side[i] * np.array([-near_n[1], near_n[0]])
        fn = np.linalg.norm(F)
        if fn < 1e-12:
            out[i] = v
            continue
        alpha = 1.0 - min(fn, 1.0)
        e = F / fn
        tangent = np.array([-e[1], e[0]])
        blend = alpha * v + (1.0 - alpha) * e
        g = np.linalg.norm(blend)
        if g < vanish:
            lean = tangent @ v
            s = side[i] if abs(lean) < 1e-9 else math.copysign(1.0, lean)
            blend = blend + (vanish - g) / vanish * s * tangent
            g = np.linalg.norm(blend)
        out[i] = blend / g if g > 1e-9 else side[i] * tangent
    return out, side, stuck, escape


def _avoiding_core(n, spec=SPEC, **options):
    core = erg.ErgodicCore(erg.AvoidingErgodicConfig(**options), "free", avoid=True)
    rng = np.random.default_rng(0)
    core.reset(spec, np.column_stack([rng.uniform(2, 38, n), rng.uniform(2, 28, n), np.full(n, 4.0)]), rng)
    return core


def _near_walls(rng, n):
    """Points in the open, near walls, inside footprints, on walls and near the map's edge."""
    kind = rng.integers(0, 4, n)
    xy = np.column_stack([rng.uniform(-0.5, 40.5, n), rng.uniform(-0.5, 30.5, n)])
    polygons = _obstacles()
    for i in np.flatnonzero(kind > 0):
        poly = polygons[rng.integers(len(polygons))]
        boundary = poly.exterior.interpolate(rng.uniform(0, poly.exterior.length))
        centre = poly.centroid
        toward = np.array([boundary.x - centre.x, boundary.y - centre.y])
        toward /= np.linalg.norm(toward)
        if kind[i] == 1:
            xy[i] = (boundary.x, boundary.y)
        else:
            xy[i] = np.array([boundary.x, boundary.y]) + toward * rng.uniform(-1.0, 4.5)
    return xy


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("options", [{}, {"paper_blend": True}, {"vanish": 0.9, "stuck_time": 0.3}],
                         ids=["default", "paper", "eager"])
def test_the_blend_matches_the_plain_rules(seed, options):
    rng = np.random.default_rng(seed)
    n = 120
    core = _avoiding_core(n, **options)
    xy = _near_walls(rng, n)
    vel = rng.uniform(-3.0, 3.0, (n, 3))
    vel[rng.random(n) < 0.5, :2] *= 0.05
    angle = rng.uniform(-math.pi, math.pi, n)
    V = np.column_stack([np.cos(angle), np.sin(angle)])
    core.stuck[:] = rng.uniform(0.0, 2.2, n) * (rng.random(n) < 0.6)
    core.escape[:] = rng.uniform(-0.2, 3.0, n) * (rng.random(n) < 0.4)
    want, side, stuck, escape = plain_blend(core, xy, vel, V, 0.1)
    o = core.obstacles
    out = np.zeros((n, 2))
    erg._avoid_blend(xy, vel, V, o.vertices, o.counts, o.bounds, core.d_wall, core.config.influence, core.extent,
                     core._edge, core._vanish, 0.1, STUCK_SPEED, core._stuck_time, core.config.escape_time,
                     core.side, core.stuck, core.escape, out)
    assert np.allclose(out, want, rtol=1e-9, atol=1e-9), np.argwhere(~np.isclose(out, want, rtol=1e-9, atol=1e-9))
    assert np.array_equal(core.side, side)
    assert np.allclose(core.stuck, stuck, rtol=0, atol=1e-12) and np.allclose(core.escape, escape, rtol=0, atol=1e-12)
    assert np.allclose(np.linalg.norm(out, axis=1), 1.0)


def test_the_blend_edges():
    """A law that exactly cancels the field, a drone at a wall with the law along it, the
    map's edge line, a drone far from everything, and an escape ending."""
    core = _avoiding_core(8)
    wall = core.d_wall
    halfway = (core.config.influence + wall) / 2   # the field at half strength: alpha = 1/2
    xy = np.array([[13.0, 14.0 + halfway], [16.0 + wall, 11.0], [core._edge + wall, 15.0], [20.0, 16.0],
                   [13.0, 14.0 + 2.0], [20.0, 16.0], [35.0, 1.6], [13.0, 14.0 + wall]])
    V = np.array([[0.0, -1.0], [0.0, 1.0], [1.0, 0.0], [0.6, 0.8], [0.0, -1.0], [0.6, 0.8], [1.0, 0.0], [1.0, 0.0]])
    vel = np.zeros((8, 3))
    vel[3:6, 0] = 2.0
    core.escape[:] = [0.0, 0.0, 0.0, 0.0, 0.05, 0.2, 0.0, 0.0]
    # the seventh: stuck below two footprints, their corners equally near (the first one's counts)
    core.stuck[:] = [0.0, 1.95, 0.0, 0.0, 0.0, 0.0, 1.95, 1.9]   # the last reaches the time exactly
    vel[2, :2] = (0.0, STUCK_SPEED)   # exactly the stuck speed: not stuck
    core.stuck[2] = 1.95
    want, side, stuck, escape = plain_blend(core, xy, vel, V, 0.1)
    out = np.zeros((8, 2))
    o = core.obstacles
    erg._avoid_blend(xy, vel, V, o.vertices, o.counts, o.bounds, core.d_wall, core.config.influence, core.extent,
                     core._edge, core._vanish, 0.1, STUCK_SPEED, core._stuck_time, core.config.escape_time,
                     core.side, core.stuck, core.escape, out)
    assert np.allclose(out, want, rtol=1e-12, atol=1e-12)
    assert np.array_equal(core.side, side) and np.allclose(core.stuck, stuck) and np.allclose(core.escape, escape)
    assert np.array_equal(out[3], V[3])   # nothing near: the law as it is
    # the law straight into the field at half strength cancels it: the tangent on the side the
    # drone would escape to; at a wall the field alone, straight out
    assert np.allclose(out[0], [-core.side[0], 0.0], atol=1e-12) and np.allclose(out[1], [1.0, 0.0])
    assert core.stuck[2] == 0.0 and core.escape[2] == 0.0
    assert core.escape[6] == 3.0   # its escape began (along the first wall, as the reference picks)
    assert core.escape[7] == 3.0 and core.stuck[7] == 0.0


def test_the_paper_blend_that_cancels_exactly_turns_along_the_wall():
    """With no fill-in, the law straight into the field at half strength leaves nothing:
    the drone is sent along the field's tangent on its escape side."""
    core = _avoiding_core(3, paper_blend=True)
    halfway = (core.config.influence + core.d_wall) / 2
    # the last: off the box's corner along its diagonal (the cancellation exact to rounding)
    corner = np.array([16.0, 14.0])
    diagonal = corner + halfway * np.array([1.0, 1.0]) / math.sqrt(2.0)
    away = (diagonal - corner) / np.linalg.norm(diagonal - corner)
    xy = np.array([[13.0, 14.0 + halfway], [13.0, 8.0 - halfway], diagonal])
    V = np.array([[0.0, -1.0], [0.0, 1.0], -away])
    vel = np.full((3, 3), 2.0)
    want, *_ = plain_blend(core, xy, vel, V, 0.1)
    out = np.zeros((3, 2))
    o = core.obstacles
    erg._avoid_blend(xy, vel, V, o.vertices, o.counts, o.bounds, core.d_wall, core.config.influence, core.extent,
                     core._edge, core._vanish, 0.1, STUCK_SPEED, core._stuck_time, core.config.escape_time,
                     core.side, core.stuck, core.escape, out)
    assert np.allclose(out, want, rtol=0, atol=1e-12)
    assert out[:2].tolist() == [[-core.side[0], 0.0], [core.side[1], 0.0]]
    assert np.allclose(out[2], core.side[2] * np.array([-away[1], away[0]]), atol=1e-12)


def test_the_starting_headings_and_escape_sides_are_drawn_over_all_there_is():
    core = _avoiding_core(400)
    angles = np.mod(np.arctan2(core.direction[:, 1], core.direction[:, 0]), 2 * math.pi)
    per_octant = np.bincount((angles // (math.pi / 4)).astype(int), minlength=8)
    assert len(per_octant) == 8 and per_octant.min() >= 25 and per_octant.max() <= 75, per_octant
    assert 150 <= (core.side > 0).sum() <= 250 and set(core.side) == {-1.0, 1.0}


# -- avoidance: the hard guard --------------------------------------------------------------
def plain_guard(guard, pos, vel, targets):
    """The guard's limits toward each obstacle and projection out of the inflated footprints."""
    s, c = guard.spec, guard.config
    d_wall, reach, brake = guard.d_wall, guard.reach, s.brake_accel
    polygons = _obstacles(s)
    out = targets.copy()
    mode = np.zeros(len(pos), dtype=np.int64) if targets.mode is None else targets.mode.copy()
    for i in range(len(pos)):
        p = pos[i, :2]
        asked = np.linalg.norm(targets.velocity[i, :2])
        move = targets.position[i, :2] - p
        v = targets.velocity[i, :2].copy()
        for _ in range(2):
            for sd, n, _ in _walls(p[0], p[1], polygons, math.nextafter(reach, math.inf)):
                toward = -(vel[i, :2] @ n)
                room = sd - d_wall - max(toward, 0.0) * GUARD_LATENCY
                v_lim = math.sqrt(2.0 * brake * max(room, 0.0))
                want = v_lim - max(toward - v_lim, 0.0)
                if -(v @ n) > want:
                    v = v + (-(v @ n) - want) * n
                if -(move @ n) > want * c.lookahead:
                    move = move + (-(move @ n) - want * c.lookahead) * n
        t = p + move
        keep = d_wall + PROJECT_GAP
        for _ in range(3):
            moved = False
            for poly in polygons:
                for sd, n, q in _walls(t[0], t[1], [poly], keep):
                    t = q + n * keep
                    moved = True
            if not moved:
                break
        out.position[i] = (t[0], t[1], s.altitude)
        out.velocity[i] = (v[0], v[1], 0.0)
        if asked > 0.5 and np.linalg.norm(v) < BRAKE_SHARE * asked:
            mode[i] = BRAKING_MODE
    out.mode = mode
    return out


def _guard(spec=SPEC, **options):
    guard = erg.AvoidanceGuard(erg.AvoidingErgodicConfig(**options))
    guard.reset(spec, 0)
    return guard


@pytest.mark.parametrize("seed", range(8))
def test_the_guard_matches_the_plain_rules(seed):
    rng = np.random.default_rng(100 + seed)
    n = 120
    guard = _guard(lookahead=[0.05, 0.5][seed % 2])
    xy = _near_walls(rng, n)
    pos = np.column_stack([xy, np.full(n, 4.0)])
    vel = rng.uniform(-4.0, 4.0, (n, 3))
    target_v = rng.uniform(-4.0, 4.0, (n, 3))
    target_v[rng.random(n) < 0.2] *= 0.1
    target_p = pos + rng.uniform(-3.0, 3.0, (n, 3))
    mode = rng.integers(0, 3, n) if seed % 3 else None
    targets = Targets(position=target_p, velocity=target_v, yaw=np.zeros(n), observing=np.ones(n, bool), mode=mode)
    want = plain_guard(guard, pos, vel, targets)
    got = guard.apply(0.0, pos, vel, targets.copy())
    assert np.allclose(got.position, want.position, rtol=1e-9, atol=1e-9)
    assert np.allclose(got.velocity, want.velocity, rtol=1e-9, atol=1e-9)
    assert np.array_equal(got.mode, want.mode)
    assert (want.mode == BRAKING_MODE).any() and (want.mode != BRAKING_MODE).any()


def test_the_guard_at_its_edges():
    """A target between two footprints closer than twice the guard's gap (projected out of
    one into the other, three passes), a drone on a small footprint's wall, a request of
    exactly 0.5 m/s stopped at a wall (not counted as braking), and one just faster."""
    guard = _guard()
    wall = guard.d_wall
    pos = np.array([[35.0, 3.75, 4.0], [34.5, 3.75, 4.0], [13.0, 14.0 + wall, 4.0], [13.0, 14.0 + wall, 4.0],
                    [33.75, 4.5, 4.0], [35.1, 5.3, 4.0], [34.4, 9.2, 4.0], [19.9, 26.0, 4.0]])
    target_p = np.array([[35.0, 3.75, 4.0], [34.6, 3.75, 4.0], [13.0, 14.0 + wall, 4.0], [13.0, 14.0 + wall, 4.0],
                         [33.75, 4.6, 4.0], [35.1, 5.3, 4.0], [34.4, 8.0, 4.0], [19.9, 26.0, 4.0]])
    # the last: within the triangle's bounding box reach but not its own, and within the
    # reach of a footprint listed after it
    target_v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, -0.5, 0.0], [0.0, -0.5001, 0.0],
                         [0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, -3.0, 0.0], [0.0, 0.0, 0.0]])
    targets = Targets(position=target_p, velocity=target_v, mode=np.zeros(8, dtype=np.int64))
    vel = np.zeros((8, 3))
    vel[6] = (0.0, -2.0, 0.0)
    want = plain_guard(guard, pos, vel, targets)
    got = guard.apply(0.0, pos, vel, targets.copy())
    assert np.linalg.norm(got.velocity[6]) < 3.0
    assert np.allclose(got.position, want.position, rtol=0, atol=1e-12)
    assert np.allclose(got.velocity, want.velocity, rtol=0, atol=1e-12)
    assert got.mode.tolist() == want.mode.tolist() and want.mode[2:4].tolist() == [0, BRAKING_MODE]


def test_the_guards_reach_and_wall_distance_and_an_empty_city():
    guard = _guard(wall_margin=0.7)
    assert guard.d_wall == SPEC.half_width + 0.7
    assert guard.reach == guard.d_wall + SPEC.u_max ** 2 / (2 * SPEC.brake_accel) + 1.0
    empty = MissionSpec(city=City("empty", (40.0, 30.0), (_box(5.0, 5.0, 8.0, 8.0, 1.0),)))
    guard = _guard(empty)
    assert guard.obstacles.size == 0
    targets = Targets(position=np.array([[6.0, 6.0, 9.0]]), velocity=np.ones((1, 3)))
    out = guard.apply(0.0, np.array([[6.0, 6.0, 4.0]]), np.zeros((1, 3)), targets)
    assert out.position.tolist() == [[6.0, 6.0, empty.altitude]] and out.mode.tolist() == [0]
    assert out.velocity.tolist() == [[1.0, 1.0, 1.0]]


# -- the command and the edge ---------------------------------------------------------------
def plain_command(direction, velocity, reference, xy, u_max, limit, leash, lookahead, altitude, dt):
    velocity, reference = velocity.copy(), reference.copy()
    n = len(xy)
    position, target_v = np.empty((n, 3)), np.zeros((n, 3))
    for i in range(n):
        step = u_max * direction[i] - velocity[i]
        norm = np.linalg.norm(step)
        if norm > limit:
            step = step * limit / norm
        velocity[i] = velocity[i] + step
        lag = reference[i] - xy[i]
        if np.linalg.norm(lag) > leash:
            reference[i] = xy[i] + lag * leash / np.linalg.norm(lag)
        target_v[i, :2] = velocity[i]
        position[i] = (*(reference[i] + velocity[i] * lookahead), altitude)
        reference[i] = reference[i] + velocity[i] * dt
    return position, target_v, velocity, reference


@pytest.mark.parametrize("limit, leash", [(0.4, 0.2), (50.0, 0.2), (0.4, 0.0), (0.0, 3.0)])
def test_the_command_matches_the_plain_rules(limit, leash):
    rng = np.random.default_rng(5)
    n = 30
    angle = rng.uniform(-math.pi, math.pi, n)
    direction = np.column_stack([np.cos(angle), np.sin(angle)])
    velocity = rng.uniform(-3, 3, (n, 2))
    velocity[:3] = 3.0 * direction[:3]   # already there: no turn
    # under a metre per second from it: the turn is cut to the limit only past it
    velocity[4:9] = 3.0 * direction[4:9] + np.array([[0.3, 0.0], [0.0, -0.45], [0.5, 0.5], [-0.2, 0.1], [0.7, 0.0]])
    xy = rng.uniform(0, 30, (n, 2))
    reference = xy + rng.uniform(-0.5, 0.5, (n, 2))
    reference[3] = xy[3]
    want = plain_command(direction, velocity, reference, xy, 3.0, limit, leash, 0.05, 4.0, 0.1)
    position, target_v = np.empty((n, 3)), np.zeros((n, 3))
    erg._command(direction, velocity, reference, xy, 3.0, limit, leash, 0.05, 4.0, 0.1, position, target_v)
    for got, expected in zip((position, target_v, velocity, reference), want):
        assert np.allclose(got, expected, rtol=1e-12, atol=1e-12)


def test_the_direction_is_mirrored_back_only_outward_within_half_a_metre_of_the_box():
    box = np.array([1.0, 2.0, 39.0, 28.0])
    xy = np.array([[1.5, 10.0], [1.5001, 10.0], [38.5, 10.0], [38.4999, 10.0], [20.0, 2.5], [20.0, 27.5],
                   [1.2, 2.2], [0.0, 40.0], [1.5, 10.0], [38.5, 27.5]])
    direction = np.array([[-0.6, 0.8], [-0.6, 0.8], [0.6, 0.8], [0.6, 0.8], [0.8, -0.6], [0.8, 0.6],
                          [-0.6, -0.8], [-0.6, 0.8], [0.6, 0.8], [-0.6, -0.8]])
    want = direction.copy()
    for i, (p, d) in enumerate(zip(xy, direction)):
        for a in range(2):
            if (p[a] <= box[a] + EDGE_REFLECT and d[a] < 0) or (p[a] >= box[2 + a] - EDGE_REFLECT and d[a] > 0):
                want[i, a] = -d[a]
    erg._reflect_at_box(xy, direction, box, EDGE_REFLECT)
    assert np.array_equal(direction, want)
    assert want[0].tolist() == [0.6, 0.8] and want[1].tolist() == [-0.6, 0.8] and want[7].tolist() == [0.6, -0.8]


# -- the core's tick --------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["ergodic", "biased-ergodic", "avoiding-ergodic"])
def test_a_tick_of_the_core_is_the_law_then_the_blend_or_the_edge_then_the_command(name):
    n = 12
    rng = np.random.default_rng(8)
    planner = make_planner(name)
    core = planner.core
    starts = np.column_stack([rng.uniform(1.2, 38.8, n), rng.uniform(1.2, 28.8, n), rng.uniform(3.0, 5.0, n)])
    planner.reset(SPEC, starts, np.random.default_rng(1))
    assert core.mu.shape == (10, 10) and np.array_equal(core.reference, starts[:, :2])
    k1, k2 = erg.wavenumbers(SPEC.city.extent, 10)
    assert np.array_equal(core.k1, k1) and np.array_equal(core.k2, k2)
    assert np.array_equal(core.inv_h, 1.0 / erg.normalisers(SPEC.city.extent, 10))
    assert np.array_equal(core.lam, erg.sobolev_weights(SPEC.city.extent, 10))
    assert np.array_equal(core.mu, erg.target_coefficients(SPEC.city, 10, core.density))
    times = [0.0, 0.1, 0.2, 0.2, 0.15, 0.45]    # a repeated and a backward time add nothing
    pos = starts.copy()
    for k, t in enumerate(times):
        vel = rng.uniform(-2.0, 2.0, (n, 3))
        pos[:, :2] = np.clip(pos[:, :2] + rng.uniform(-0.4, 0.4, (n, 2)), 0.5, 39.5)
        pos[:3, 2] = (SPEC.altitude + SPEC.band, SPEC.altitude - SPEC.band, SPEC.altitude + SPEC.band + 1e-9)
        before = {key: getattr(core, key).copy() for key in ("C", "direction", "velocity", "reference")}
        escape_state = None
        if core.avoid:
            escape_state = (core.side.copy(), core.stuck.copy(), core.escape.copy())
        dt = SPEC.tick if k == 0 else max(t - times[k - 1], 0.0)
        time = core.time + dt
        C, law = plain_law(pos[:, :2], dt, time, core.k1, core.k2, core.inv_h, core.lam, core.mu, before["C"],
                           before["direction"])
        if core.avoid:
            direction, *_ = plain_blend(core, pos[:, :2], vel, law, dt)
        else:
            direction = law.copy()
            box = np.asarray(SPEC.map_box)
            for i in range(n):
                for a in range(2):
                    if (pos[i, a] <= box[a] + EDGE_REFLECT and direction[i, a] < 0) or (
                            pos[i, a] >= box[2 + a] - EDGE_REFLECT and direction[i, a] > 0):
                        direction[i, a] = -direction[i, a]
        c = core.config
        position, target_v, velocity, reference = plain_command(direction, before["velocity"], before["reference"],
                                                                pos[:, :2], SPEC.u_max, c.accel * dt, c.leash,
                                                                c.lookahead, SPEC.altitude, dt)
        got = core.plan(t, pos, vel)
        assert core.time == pytest.approx(time, abs=1e-15) and core.t_last == t
        assert np.allclose(core.C, C, rtol=1e-12, atol=1e-14)
        assert np.allclose(core.direction, direction, rtol=1e-9, atol=1e-9)
        assert np.allclose(got.position, position, rtol=1e-9, atol=1e-9)
        assert np.allclose(got.velocity, target_v, rtol=1e-9, atol=1e-9)
        assert np.allclose(core.reference, reference, rtol=1e-9, atol=1e-9)
        assert np.array_equal(got.observing, np.abs(pos[:, 2] - SPEC.altitude) <= SPEC.band)
        assert np.array_equal(got.yaw, np.full(n, c.yaw)) and got.mode.tolist() == [0] * n
        assert core.direction is not core._dir and core.direction is not core._blend
    metric = np.sum(core.lam * (core.C / (n * core.time) - core.mu) ** 2)
    assert core.metric() == pytest.approx(metric, rel=1e-12)


def test_the_metric_before_any_tick_is_infinite_and_the_first_tick_is_one_tick_long():
    planner = make_planner("ergodic")
    planner.reset(SPEC, np.array([[5.0, 5.0, 4.0], [30.0, 20.0, 4.0]]), np.random.default_rng(0))
    assert planner.core.metric() == math.inf
    planner.core.plan(7.0, np.array([[5.0, 5.0, 4.0], [30.0, 20.0, 4.0]]), np.zeros((2, 3)))
    assert planner.core.time == SPEC.tick and planner.core.metric() < math.inf


def test_the_avoiding_core_reads_its_obstacles_and_the_paper_blend_switches_the_departures_off():
    core = _avoiding_core(4, wall_margin=0.25, influence=4.0)
    assert core.obstacles.size == 10 and core.d_wall == SPEC.half_width + 0.25
    assert core._edge == SPEC.edge_margin - core.d_wall and core._vanish == 0.5 and core._stuck_time == 2.0
    assert set(core.side) <= {-1.0, 1.0} and not core.stuck.any() and not core.escape.any()
    assert np.array_equal(core.extent, [40.0, 30.0])
    paper = _avoiding_core(4, paper_blend=True, influence=4.0)
    assert paper._edge == -8.0 and paper._vanish == 0.0 and paper._stuck_time == math.inf
    plain = erg.ErgodicCore(erg.ErgodicConfig(), "vacant")
    plain.reset(SPEC, np.zeros((2, 3)) + 5.0, np.random.default_rng(0))
    assert plain.obstacles is None and np.allclose(np.linalg.norm(plain.direction, axis=1), 1.0)


def test_the_influence_must_exceed_the_wall_distance():
    with pytest.raises(ConfigError) as err:
        erg.AvoidingErgodicConfig(influence=1.0, wall_margin=0.5).check_spec(SPEC)
    assert err.value.field == "influence"
    wall = SPEC.half_width + 0.5
    assert err.value.detail == (f"must exceed the wall distance {wall:g} m (the vehicle's half-width "
                                f"{SPEC.half_width:g} m + wall_margin), got 1")
    erg.AvoidingErgodicConfig(influence=wall + 1e-9, wall_margin=0.5).check_spec(SPEC)
    assert issubclass(erg.AvoidingErgodicConfig, PlannerConfig)


def test_the_three_planners_are_registered_with_their_layers():
    from planners.flyover import FlyOver
    from planners.separation import Separation

    for name, density, layer in [("ergodic", "vacant", FlyOver), ("biased-ergodic", "free", FlyOver),
                                 ("avoiding-ergodic", "free", erg.AvoidanceGuard)]:
        planner = make_planner(name)
        assert planner.name == name and planner.core.density == density
        assert planner.core.avoid == (name == "avoiding-ergodic") and planner.layer(layer) is not None
    avoiding = [type(x) for x in make_planner("avoiding-ergodic").layers]
    assert avoiding.index(Separation) < avoiding.index(erg.AvoidanceGuard)


def _ergodic_under_boundscheck():
    """Every kernel of the module on a few drones, for run_under_boundscheck."""
    out = []
    rng = np.random.default_rng(2)
    pos = np.column_stack([rng.uniform(1, 39, 5), rng.uniform(1, 29, 5), np.full(5, 4.0)])
    pos[0, :2] = (16.5, 11.0)
    guard = _guard()
    for config, avoid in ((erg.ErgodicConfig(K=3), False), (erg.AvoidingErgodicConfig(K=3), True)):
        core = erg.ErgodicCore(config, "free", avoid=avoid)
        core.reset(SPEC, pos, rng)
        for k in range(3):
            targets = core.plan(0.1 * k, pos, np.ones((5, 3)))
            out.append(float(guard.apply(0.0, pos, np.ones((5, 3)), targets).position.sum()))
    return out


def test_the_kernels_index_in_bounds():
    assert run_under_boundscheck("test_ergodic", "_ergodic_under_boundscheck") == _ergodic_under_boundscheck()
