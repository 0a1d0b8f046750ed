"""The separation layer (`planners.separation`) against a plain pair-by-pair reference of
the rules its docstring states, on crowded random teams and on the edges of each rule:
coincident drones, pairs exactly at the radius, stacked columns, head-on pairs, blocked
lower drones stepping aside (or waiting) next to buildings and the map's edge."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from planners import separation as sep
from planners.geometry import AltitudeRaster
from tests.helpers import run_under_boundscheck
from urbansim.bounds import map_box
from urbansim.city import Building, City
from urbansim.protocols import Targets
from urbansim.spec import MissionSpec

EXTENT = (40.0, 30.0)
CITY = City("two", EXTENT, (Building(((14.0, 10.0), (20.0, 10.0), (20.0, 16.0), (14.0, 16.0)), 12.0),
                            Building(((26.0, 18.0), (31.0, 17.0), (30.0, 23.0)), 9.0)))
SPEC = MissionSpec(city=CITY)


def _keep_out():
    return SimpleNamespace(raster=AltitudeRaster(CITY, 4.0, 2.0, 1.0, res=0.5),
                           roofs=AltitudeRaster(CITY, 4.0, 2.0, 0.0, res=0.5))


# the rules' numbers as the module documents them (its docstring and constants' comments),
# written out here so that a changed constant shows
CONTACT, DZ_BAND, HORIZON, GAIN, SIDE = 1.6, 1.5, 1.0, 1.0, 0.8
BOX_NEAR, BOX_FULL = 2.0, 1.25
V_LEVEL, V_RADIUS, V_GAP, V_REACH, V_STEP, IN_PLACE = 0.35, 2.0, 1.5, 5.0, 2.5, 1.0
KEEP_OUT_TOLERANCE = 0.5


def _direction(k, m, dx, dy, d):
    """Unit vector from drone m to drone k; coincident drones split by their indices."""
    if d > 1e-9:
        return np.array([dx, dy]) / d
    ang = 2.399963 * (k + 1) + 0.7 * m
    return np.array([math.cos(ang), math.sin(ang)])


def plain_separation(layer, pos, vel, tpos, tvel, spec=SPEC):
    """The layer's rules, one pair and one drone at a time, on copies of the targets;
    returns (target positions, target velocities, floor, ceiling)."""
    tpos, tvel = tpos.copy(), tvel.copy()
    n = len(pos)
    keep = layer.keep_out
    if keep is None:
        def need(xy):
            return -math.inf
        roof = need
    else:
        def need(xy):
            return float(keep.raster.lookup(np.asarray(xy))[0])

        def roof(xy):
            return float(keep.roofs.lookup(np.asarray(xy))[0])
    box = map_box(spec)
    dm, dv, step = np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2))
    floor, ceiling = np.full(n, -math.inf), np.full(n, math.inf)
    c, s = math.cos(layer.yaw), math.sin(layer.yaw)
    radius = layer.radius
    contact = min(CONTACT, 0.9 * radius)
    for i in range(n):
        for j in range(i + 1, n):
            off = pos[i, :2] - pos[j, :2]
            dz = pos[i, 2] - pos[j, 2]
            d = float(np.hypot(*off))
            rv = vel[i, :2] - vel[j, :2]
            closing = rv @ rv > 1e-12
            ahead = off + (min(max(-(off @ rv) / (rv @ rv), 0.0), HORIZON) * rv if closing else 0.0)
            # stacked: vertical limits, and the lower one's step out of the upper one's column
            if V_LEVEL < abs(dz) < V_REACH and np.hypot(*ahead) < V_RADIUS:
                up, lo = (i, j) if dz > 0 else (j, i)
                floor[up] = max(floor[up], pos[lo, 2] + V_GAP)
                ceiling[lo] = min(ceiling[lo], pos[lo, 2] - 0.3 * max(vel[lo, 2], 0.0))
                step[lo] += max(V_STEP - d, 0.0) * _direction(lo, up, *(pos[lo, :2] - pos[up, :2]), d)
            if abs(dz) >= DZ_BAND:
                continue
            nearest = float(np.hypot(*ahead)) if closing else d
            if nearest >= radius:
                continue
            w = min(max((radius - nearest) / (radius - contact), 0.0), 1.0)
            e = _direction(i, j, *off, d)
            right = np.array([-e[1], e[0]])            # right of i's heading -e
            ai = -((tpos[i, :2] - pos[i, :2]) @ e)
            aj = (tpos[j, :2] - pos[j, :2]) @ e
            if ai > 0 and aj > 0:                      # head on: both keep right
                nudge = layer.side * w * min(ai, aj)
                dm[i] += nudge * right
                dm[j] -= nudge * right
            body = np.array([c * off[0] + s * off[1], -s * off[0] + c * off[1]])
            cheb = np.abs(body).max()
            wc, sx, sy = 0.0, 1.0, 1.0
            if cheb < BOX_NEAR:
                wc = min(max((BOX_NEAR - cheb) / (BOX_NEAR - BOX_FULL), 0.0), 1.0)
                sx, sy = (1.0 if body[0] >= 0 else -1.0), (1.0 if body[1] >= 0 else -1.0)
            axes = ((e, w), (sx * np.array([c, s]), wc), (sy * np.array([-s, c]), wc))
            for k, toward in ((i, -1.0), (j, 1.0)):
                for motion, flown, acc in ((tpos[k, :2] - pos[k, :2], None, dm), (tvel[k, :2], vel[k, :2], dv)):
                    change = np.zeros(2)
                    for f, weight in axes:
                        extra = 0.0 if flown is None else max(toward * (flown @ f), 0.0)
                        closing_part = toward * ((motion + change) @ f) + extra
                        if closing_part > 0 and weight > 0:
                            change = change - toward * weight * closing_part * f
                    acc[k] += change
            if d < radius:                             # repulsion, shared equally
                push = 0.5 * layer.gain * (radius - d)
                dm[i] += push * e
                dm[j] -= push * e
    for i in range(n):
        moved_to = tpos[i, :2] + dm[i]
        z_new = need(moved_to)
        if z_new - KEEP_OUT_TOLERANCE > pos[i, 2] and z_new > need(tpos[i, :2]):
            moved_to = pos[i, :2].copy()               # a push into a keep-out: wait instead
            z_new = need(moved_to)
        tpos[i, :2] = moved_to
        tpos[i, 2] = max(tpos[i, 2], z_new)
        tvel[i, :2] += dv[i]
        if tpos[i, 2] < floor[i]:
            tpos[i, 2] = floor[i]
            tvel[i, 2] = max(tvel[i, 2], 0.0)
        if tpos[i, 2] > ceiling[i]:
            blocked = ceiling[i] < need(tpos[i, :2])
            in_place = np.hypot(*(tpos[i, :2] - pos[i, :2])) < IN_PLACE
            moved = False
            if (blocked or in_place) and step[i] @ step[i] > 1e-6:
                sx, sy = step[i]
                for ox, oy in ((sx, sy), (-sy, sx), (sy, -sx)):   # away, else to either side
                    end = pos[i, :2] + (ox, oy)
                    middle = pos[i, :2] + (0.5 * ox, 0.5 * oy)
                    inside = box[0] <= end[0] <= box[2] and box[1] <= end[1] <= box[3]
                    if inside and need(end) <= ceiling[i] and need(middle) <= ceiling[i]:
                        tpos[i] = (end[0], end[1], ceiling[i])
                        tvel[i, :2] = 0.0
                        moved = True
                        break
            if not moved and blocked:                  # no room to step aside: wait where it is
                tpos[i, :2] = pos[i, :2]
                tvel[i, :2] = 0.0
                tpos[i, 2] = max(ceiling[i], roof(pos[i, :2]))
            elif not moved:
                tpos[i, 2] = ceiling[i]
            tvel[i, 2] = min(tvel[i, 2], 0.0)
    return tpos, tvel, floor, ceiling


def _layer(n, keep_out=None, yaw=0.0, **options):
    layer = sep.Separation(keep_out=keep_out, yaw=yaw, **options)
    layer.reset(SPEC, n)
    return layer


def _check(layer, pos, vel, tpos, tvel):
    want = plain_separation(layer, pos, vel, tpos, tvel)
    targets = Targets(position=tpos.copy(), velocity=tvel.copy())
    out = layer.apply(0.0, pos, vel, targets)
    got = (out.position, out.velocity, layer.floor, layer.ceiling)
    for name, a, b in zip(("position", "velocity", "floor", "ceiling"), got, want):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9, err_msg=name)
    return got


def _crowd(rng, n, centre, spread, base=4.0):
    pos = np.column_stack([centre[0] + rng.normal(0, spread, n), centre[1] + rng.normal(0, spread, n),
                           base + rng.choice([0.0, 0.0, 0.2, -0.2, 0.8, 1.2, -1.4, 2.0, 3.5, -4.5, 6.0], n)])
    vel = rng.normal(0, 1.5, (n, 3))
    tpos = pos + np.column_stack([rng.normal(0, 2.0, (n, 2)), rng.normal(0, 0.5, n)])
    tvel = rng.normal(0, 1.5, (n, 3))
    return pos, vel, tpos, tvel


@pytest.mark.parametrize("seed", range(9))
def test_the_layer_is_the_plain_rules_on_a_crowded_team(seed):
    rng = np.random.default_rng(seed)
    n = 14
    # crowds in the open, over buildings, and beside them (pushed into their keep-outs)
    # (the last about as high as the box's required 14 m, within the tolerance of it)
    centre = (12.2, 13.0) if seed in (6, 8) else (24.8, 20.0) if seed == 7 else (8.0 + 3 * seed, 8.0 + 2 * seed)
    pos, vel, tpos, tvel = _crowd(rng, n, centre, 1.5 if seed >= 6 else 2.0, base=13.7 if seed == 8 else 4.0)
    pos[5] = pos[4]                           # a coincident pair, neither of them drone 0
    keep_out = _keep_out() if seed % 2 or seed in (6, 8) else None
    # radii from the smallest allowed (3 half-widths, where the contact distance shrinks to
    # 0.9 of it) up; one layer with a stronger push and a weaker nudge than the defaults
    options = dict(gain=2.0, side=0.5) if seed == 3 else {}
    layer = _layer(n, keep_out=keep_out, yaw=rng.uniform(-math.pi, math.pi),
                   radius=1.5 if seed == 0 else 2.5 + 0.5 * seed, **options)
    tpos_out, tvel_out, floor, ceiling = _check(layer, pos, vel, tpos, tvel)
    assert np.isfinite(floor).any() and np.isfinite(ceiling).any()   # stacked pairs among them
    assert not np.allclose(tpos_out[:, :2], tpos[:, :2])              # and close ones


def test_the_layer_is_the_plain_rules_next_to_buildings_and_the_map_edge():
    # lower drones under upper ones, some of them with their way on over a building or
    # their step aside off the map or into a keep-out: step aside, turn, or wait
    rng = np.random.default_rng(40)
    keep_out = _keep_out()
    cases = []
    for lower_xy, goal_xy in (((12.5, 13.0), (17.0, 13.0)),   # beside the box, its way on over it
                              ((1.0, 1.0), (1.2, 1.0)),       # in a corner of the map, climbing in place
                              ((39.0, 15.0), (39.0, 15.5)),   # at the east edge
                              ((20.0, 29.2), (20.3, 29.2)),   # at the north edge
                              ((21.5, 13.0), (21.6, 13.0)),   # just east of the box
                              ((25.0, 20.0), (28.0, 20.0))):  # beside the triangle, its way on over it
        for dz in (1.0, 2.5):
            upper = np.array([lower_xy[0] + rng.uniform(-0.8, 0.8), lower_xy[1] + rng.uniform(-0.8, 0.8), 4.0 + dz])
            lower = np.array([lower_xy[0], lower_xy[1], 4.0])
            cases.append((lower, upper, np.array([goal_xy[0], goal_xy[1], 15.0])))
    for lower, upper, goal in cases:
        pos = np.array([lower, upper])
        vel = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, -0.2]])
        tpos = np.array([goal, upper + (0.0, 0.0, -3.0)])
        tvel = np.array([[0.5, 0.0, 1.0], [0.0, 0.0, -1.0]])
        _check(_layer(2, keep_out=keep_out), pos, vel, tpos, tvel)


@pytest.mark.parametrize("across", ["x", "y"])
def test_a_blocked_drone_does_not_step_across_a_narrow_keep_out(across):
    # a wall 0.5 m thick: with a 0.25 m margin its keep-out is 1 m wide, narrower than the
    # step; the step's end lies beyond it, its middle in it
    footprint = ((10.0, 5.0), (10.5, 5.0), (10.5, 25.0), (10.0, 25.0))
    if across == "y":
        footprint = ((5.0, 14.5), (25.0, 14.5), (25.0, 15.0), (5.0, 15.0))
    wall = City("wall", EXTENT, (Building(footprint, 12.0),))
    keep_out = SimpleNamespace(raster=AltitudeRaster(wall, 4.0, 2.0, 0.25, res=0.25),
                               roofs=AltitudeRaster(wall, 4.0, 2.0, 0.0, res=0.25))
    layer = sep.Separation(keep_out=keep_out)
    layer.reset(MissionSpec(city=wall), 2)
    for skew in (0.0, 0.3):  # the step straight across, or at a slant
        lower = np.array([9.15, 15.0, 4.0]) if across == "x" else np.array([15.0, 13.65, 4.0])
        upper = lower + ((-0.5, -skew, 2.0) if across == "x" else (-skew, -0.5, 2.0))
        pos = np.array([lower, upper])
        tpos = np.array([lower + (0.0, 0.0, 3.0), upper])
        want = plain_separation(layer, pos, np.zeros((2, 3)), tpos, np.zeros((2, 3)), spec=MissionSpec(city=wall))
        out = layer.apply(0.0, pos, np.zeros((2, 3)), Targets(position=tpos.copy(), velocity=np.zeros((2, 3))))
        np.testing.assert_allclose(out.position, want[0], rtol=0, atol=1e-9)
        k = 0 if across == "x" else 1
        assert out.position[0, k] < footprint[0][k] - 0.25  # not across the wall


@pytest.mark.parametrize("edge", ["west", "east", "south", "north"])
def test_a_blocked_drone_at_the_map_edge_steps_aside_along_it_or_waits(edge):
    # a lower drone on each edge of the map box climbing in place under another that lies in
    # every direction around it: the step away, else either turn, must end inside the box
    box = map_box(SPEC)
    x = {"west": box[0] + 0.3, "east": box[2] - 0.3}.get(edge, 20.0)
    y = {"south": box[1] + 0.3, "north": box[3] - 0.3}.get(edge, 15.0)
    layer = _layer(2)
    for angle in np.linspace(0.0, 2 * math.pi, 12, endpoint=False):
        lower = np.array([x, y, 4.0])
        upper = lower + (0.8 * math.cos(angle), 0.8 * math.sin(angle), 2.0)
        pos = np.array([lower, upper])
        tpos = np.array([lower + (0.1, 0.0, 3.0), upper])
        got = _check(layer, pos, np.zeros((2, 3)), tpos, np.zeros((2, 3)))[0]
        assert box[0] <= got[0, 0] <= box[2] and box[1] <= got[0, 1] <= box[3]


def test_the_layer_is_the_plain_rules_at_the_edges_of_its_rules():
    layer = _layer(2, radius=3.0)
    at = np.array([10.0, 10.0, 4.0])
    rest = np.zeros((2, 3))
    # coincident drones (split by their indices); exactly at the radius (left alone); just
    # inside it; exactly dz_band apart (ignored); head on; closing fast from 5 m
    for off, v_i, v_j in (((0.0, 0.0, 0.0), (0, 0, 0), (0, 0, 0)),
                          ((3.0, 0.0, 0.0), (0, 0, 0), (0, 0, 0)),
                          ((2.999, 0.0, 0.0), (0, 0, 0), (0, 0, 0)),
                          ((1.0, 0.5, DZ_BAND), (0, 0, 0), (0, 0, 0)),
                          ((2.5, 0.2, 0.0), (-1.0, 0, 0), (1.0, 0, 0)),
                          ((5.0, 0.0, 0.1), (-4.0, 0.5, 0), (3.0, 0, 0)),
                          ((0.0, 0.0, V_LEVEL), (0, 0, 0), (0, 0, 0)),
                          ((0.0, 0.0, V_REACH), (0, 0, 0), (0, 0, 0)),
                          ((1.99, 0.0, 2.0), (0, 0, 0), (0, 0, 0)),
                          ((0.0, 0.0, 2.0), (0, 0, 0.8), (0, 0, 0))):
        pos = np.array([at + off, at])
        vel = rest.copy()
        vel[0], vel[1] = v_i, v_j
        tpos = np.array([at + off + (-2.0, 0.3, 0.5), at + (2.0, -0.3, -0.5)])
        tvel = np.array([[-1.0, 0.2, 0.1], [1.0, -0.2, 0.3]])
        _check(layer, pos, vel, tpos, tvel)


def test_two_drones_meeting_head_on_both_keep_right_and_stop_closing():
    layer = _layer(2)
    pos = np.array([[12.0, 10.0, 4.0], [10.0, 10.0, 4.0]])
    vel = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    targets = Targets(position=np.array([[6.0, 10.0, 4.0], [16.0, 10.0, 4.0]]),
                      velocity=np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    out = layer.apply(0.0, pos, vel, targets)
    # drone 0 heads west, drone 1 east: their rights are north and south
    assert out.position[0, 1] > 10.0 and out.position[1, 1] < 10.0
    # neither is still asked to close on the other, nor flies at it in the feed-forward
    assert out.position[0, 0] >= pos[0, 0] - 1e-9 and out.position[1, 0] <= pos[1, 0] + 1e-9
    assert out.velocity[0, 0] >= 0.0 and out.velocity[1, 0] <= 0.0


@pytest.mark.parametrize("offset", [(0.5, 0.0), (0.0, 0.5), (-0.3, 0.4)])
def test_the_upper_drone_of_a_stack_keeps_its_gap_and_the_lower_may_not_climb(offset):
    layer = _layer(2)
    upper = np.array([10.0 + offset[0], 10.0 + offset[1], 6.0])
    pos = np.array([[10.0, 10.0, 4.0], upper])
    vel = np.zeros((2, 3))
    targets = Targets(position=np.array([[10.0, 10.0, 7.0], upper - (0.0, 0.0, 1.5)]), velocity=np.zeros((2, 3)))
    out = layer.apply(0.0, pos, vel, targets)
    assert layer.floor.tolist() == [-math.inf, 4.0 + V_GAP]
    assert layer.ceiling.tolist() == [4.0, math.inf]
    assert out.position[1, 2] == 4.0 + V_GAP
    # the lower one, asked to climb in place, steps out of the column, away from the other
    away = out.position[0, :2] - pos[0, :2]
    assert out.position[0, 2] == 4.0 and away @ np.array(offset) < 0
    assert np.hypot(*(out.position[0, :2] - pos[1, :2])) == pytest.approx(V_STEP)


@pytest.mark.parametrize("altitude", [13.8, 13.2])
def test_a_push_into_a_keep_out_moves_a_drone_near_its_height_and_stops_a_lower_one(altitude):
    # two drones side by side west of the box (its keep-out from about 13 m, 14 m high):
    # the push moves the eastern one's target into it; within KEEP_OUT_TOLERANCE of 14 m it
    # goes there, raised to 14 m; lower, it waits where it is
    layer = _layer(2, keep_out=_keep_out())
    pos = np.array([[12.3, 13.0, altitude], [10.9, 13.0, altitude]])
    tpos = pos.copy()
    out = _check(layer, pos, np.zeros((2, 3)), tpos, np.zeros((2, 3)))[0]
    if altitude > 14.0 - KEEP_OUT_TOLERANCE:
        assert out[0, 0] > 13.0 and out[0, 2] == 14.0
    else:
        assert out[0, 0] == 12.3 and out[0, 2] == altitude


def test_a_lower_drone_asked_to_hold_its_altitude_under_another_stays_put():
    layer = _layer(2)
    pos = np.array([[10.0, 10.0, 4.0], [10.3, 10.2, 6.0]])
    tpos = np.array([[10.2, 10.0, 4.0], [10.3, 10.2, 6.0]])   # exactly at its own altitude, its ceiling
    out = layer.apply(0.0, pos, np.zeros((2, 3)), Targets(position=tpos.copy(), velocity=np.zeros((2, 3))))
    assert layer.ceiling[0] == 4.0 and out.position[0, 2] == 4.0
    assert np.hypot(*(out.position[0, :2] - pos[0, :2])) < 1.0   # pushed a little at most, not stepped aside


def test_the_layers_defaults_are_the_documented_ones():
    layer = sep.Separation()
    assert (layer.radius, layer.contact, layer.dz_band, layer.horizon) == (3.0, CONTACT, DZ_BAND, HORIZON)
    assert (layer.gain, layer.side, layer.yaw, layer.keep_out) == (GAIN, SIDE, 0.0, None)
    assert sep.Separation(radius=1.5).contact == pytest.approx(0.9 * 1.5)


def separation_under_boundscheck():
    rng = np.random.default_rng(3)
    pos, vel, tpos, tvel = _crowd(rng, 9, (15.0, 12.0), 2.0)
    layer = _layer(9, keep_out=_keep_out(), yaw=0.4)
    out = layer.apply(0.0, pos, vel, Targets(position=tpos, velocity=tvel))
    return [out.position.tolist(), out.velocity.tolist()]


def test_the_layer_stays_inside_its_arrays():
    assert run_under_boundscheck("test_separation", "separation_under_boundscheck") == separation_under_boundscheck()
