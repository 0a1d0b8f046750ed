"""flyOverBuildings (`planners.flyover`) against plain references of the rules its docstring
states: the online layer one drone and one phase at a time, on random states of every phase
and on the edges of each rule; the offline repair as a brute-force windowed maximum over the
path's arc length, with short low gaps filled."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planners import flyover as fo
from planners.base import FlyoverConfig
from planners.geometry import AltitudeRaster
from tests.helpers import run_under_boundscheck
from urbansim.city import Building, City
from urbansim.protocols import Targets
from urbansim.spec import MissionSpec


def _norm(x, y):
    """sqrt(x^2 + y^2) rounded as the kernels round it (math.hypot rounds differently)."""
    return math.sqrt(x * x + y * y)


def _box(x0, y0, x1, y1, h):
    return Building(((x0, y0), (x1, y0), (x1, y1), (x0, y1)), h)


# a tall block, a medium one (above h~ - clearance: raised), a low one (passed at h~), a
# triangle, and two tall blocks 2 m apart (a gap the repair fills) near the map's edge
CITY = City("flyover", (40.0, 30.0), (_box(14.0, 10.0, 20.0, 16.0, 12.0), _box(26.0, 4.0, 30.0, 8.0, 3.0),
                                      _box(5.0, 20.0, 9.0, 24.0, 1.5),
                                      Building(((26.0, 18.0), (31.0, 17.0), (30.0, 23.0)), 9.0),
                                      _box(33.0, 24.0, 36.0, 28.5, 6.0), _box(33.0, 11.0, 36.0, 15.0, 20.0)))
SPEC = MissionSpec(city=CITY)

# the rules' numbers as the module documents them, written out here so a changed constant shows
TOLERANCE, SAMPLES, RES = 0.5, 17, 0.2
LATENCY, STOP_MARGIN = 0.2, 0.6
MAX_CROSS, EDGE_NEAR, STALL_RATE, STALL_TIME = 40.0, 0.5, 0.1, 3.0
REST_SPEED, HOLD_RADIUS, HOLD_SPEED = 0.1, 0.5, 0.5
FREE, HOLD, CROSS, DESCEND, BRAKE = 0, 1, 2, 3, 4
FREE_MODE, HOLDING_MODE, ROOF_MODE, RAISED_MODE = 0, 5, 6, 7


def test_the_layer_keeps_the_documented_numbers():
    assert (fo.TOLERANCE, fo.SAMPLES, fo.RASTER_RES, fo.MAX_CROSS) == (TOLERANCE, SAMPLES, RES, MAX_CROSS)
    assert (fo.EDGE_NEAR, fo.STALL_RATE, fo.STALL_TIME) == (EDGE_NEAR, STALL_RATE, STALL_TIME)
    assert (fo.REST_SPEED, fo.HOLD_RADIUS, fo.HOLD_SPEED) == (REST_SPEED, HOLD_RADIUS, HOLD_SPEED)
    assert (fo.FREE, fo.HOLD, fo.CROSS, fo.DESCEND, fo.BRAKE) == (FREE, HOLD, CROSS, DESCEND, BRAKE)
    layer = _layer(3)
    assert layer.raster.margin == 1.0 and layer.raster.res == RES and layer.roofs.margin == 0.0
    speed = SPEC.limits.u_max
    assert layer.clear == speed * speed / (2 * SPEC.brake_accel) + LATENCY * speed + STOP_MARGIN + 0.5
    assert fo.lead_distance(SPEC, 2.0) == 4.0 / (2 * SPEC.brake_accel) + LATENCY * 2.0 + STOP_MARGIN + 0.5


class _Plain:
    """The online layer's rules for one drone, written out from the module docstring."""

    def __init__(self, layer: fo.FlyOver, spec: MissionSpec):
        self.z = layer.raster.z
        self.spec = spec
        self.lead = layer.config.climb_lead
        self.clear = layer.clear
        self.brake = spec.brake_accel

    def need(self, x, y):
        """z_req of the cell holding (x, y); outside the map the nearest edge cell."""
        nx, ny = self.z.shape
        i = min(int(x / RES), nx - 1) if x > 0.0 else 0
        j = min(int(y / RES), ny - 1) if y > 0.0 else 0
        return self.z[i, j]

    def probe(self, px, py, ux, uy, length, pz, reach):
        """(max z_req over 17 evenly spaced samples of the ray, any sample within `reach`
        needing more than pz + tolerance)."""
        top, block = -math.inf, False
        for k in range(SAMPLES):
            s = length * k / (SAMPLES - 1)
            need = self.need(px + ux * s, py + uy * s)
            top = max(top, need)
            block = block or (need - TOLERANCE > pz and s <= reach)
        return top, block

    def drone(self, p, v, goal, goal_v, st):
        """One drone's tick: st is its state dict (edited); returns (target, stop ff)."""
        px, py, pz = p
        sp = _norm(v[0], v[1])
        lstop = sp * sp / (2.0 * self.brake) + sp * LATENCY + STOP_MARGIN
        wx, wy = (v[0] / sp, v[1] / sp) if sp > 1e-6 else (0.0, 0.0)
        here = self.need(px, py)
        core_z = goal[2]
        dx, dy = goal[0] - px, goal[1] - py
        dist = _norm(dx, dy)
        ux, uy = (dx / dist, dy / dist) if dist > 1e-9 else (0.0, 0.0)
        fs = _norm(goal_v[0], goal_v[1])
        if fs > 0.1:   # a trajectory: looked at along its feed-forward
            hx, hy, ahead = goal_v[0] / fs, goal_v[1] / fs, max(min(dist, self.lead), lstop)
        else:          # a goal: toward it, not past it
            hx, hy, ahead = ux, uy, max(min(dist, self.lead), min(dist, lstop))
        seeking = fs < 1e-6

        def momentum():
            return self.probe(px, py, wx, wy, lstop, pz, lstop)

        def latch(mode, ex, ey):
            st.update(mode=mode, lx=px, ly=py, ex=ex, ey=ey)

        for _ in range(4):
            mode = st["mode"]
            if mode == FREE:
                top, ahead_blocked = self.probe(px, py, hx, hy, ahead, pz, lstop)
                _, drifting = momentum()
                if ahead_blocked:
                    latch(HOLD, hx, hy)
                    st["zc"] = max(top, here)
                    continue
                if drifting:
                    latch(BRAKE, st["ex"], st["ey"])
                    continue
                step = min(dist, self.lead)
                tx, ty = px + ux * step, py + uy * step
                return (tx, ty, max(core_z, here, self.need(tx, ty))), False
            if mode == HOLD:
                st["zc"] = max(st["zc"], here, self.need(st["lx"], st["ly"]))
                if pz >= st["zc"] - TOLERANCE:
                    st.update(mode=CROSS, tr=0.0)
                    continue
                return (st["lx"], st["ly"], max(st["zc"], core_z)), True
            if mode == CROSS:
                ex, ey = st["ex"], st["ey"]
                along = dx * ex + dy * ey
                if (ex == 0.0 and ey == 0.0) or st["tr"] > MAX_CROSS or (seeking and along <= 0.3):
                    st["mode"] = FREE
                    continue
                top, ahead_blocked = self.probe(px, py, ex, ey, max(self.lead, lstop), pz, lstop)
                drift_top, drifting = momentum()
                if ahead_blocked or drifting:
                    latch(HOLD, ex, ey)
                    st["zc"] = max(st["zc"], top, drift_top)
                    continue
                still, _ = self.probe(px, py, ex, ey, max(self.clear, lstop), pz, 0.0)
                if here <= core_z and still <= core_z and drift_top <= core_z:
                    latch(DESCEND, ex, ey)
                    continue
                st["tr"] += sp * self.spec.tick
                step = min(self.lead, max(along, 0.0)) if seeking else self.lead
                st["zc"] = max(st["zc"], top)
                return (px + ex * step, py + ey * step, max(st["zc"], core_z)), True
            if mode == BRAKE:
                _, drifting = momentum()
                if not drifting:
                    st["mode"] = FREE
                    continue
                return (st["lx"], st["ly"], max(core_z, here, self.need(st["lx"], st["ly"]))), True
            # DESCEND
            _, drifting = momentum()
            if drifting:
                latch(BRAKE, st["ex"], st["ey"])
                continue
            if pz <= core_z + self.spec.band or here > core_z:
                st["mode"] = FREE
                continue
            return (st["lx"], st["ly"], max(core_z, here, self.need(st["lx"], st["ly"]))), True
        return (px, py, max(core_z, here)), True


def plain_apply(layer: fo.FlyOver, spec: MissionSpec, pos, vel, targets: Targets):
    """A tick of the layer, drone by drone: returns (targets, states, stall)."""
    plain = _Plain(layer, spec)
    n = len(pos)
    out = targets.copy()
    if out.velocity is None:
        out.velocity = np.zeros((n, 3))
    goal, goal_v = out.position.copy(), out.velocity.copy()
    x0, y0, x1, y1 = spec.map_box
    ceiling = spec.altitude + spec.band
    states, stall = [], layer._stall.copy()
    modes = np.zeros(n, dtype=np.int64)
    for i in range(n):
        st = dict(mode=int(layer.mode[i]), lx=layer.latch_xy[i, 0], ly=layer.latch_xy[i, 1],
                  ex=layer.latch_dir[i, 0], ey=layer.latch_dir[i, 1], zc=layer.z_commit[i], tr=layer.travelled[i])
        v = vel[i].copy()
        if v[0] ** 2 + v[1] ** 2 < REST_SPEED ** 2:   # at rest: no momentum
            v[:2] = 0.0
        if st["mode"] == CROSS:   # a crossing at the bounds line keeps its direction along the edge
            ex, ey = st["ex"], st["ey"]
            if (ex < 0 and pos[i, 0] < x0 + EDGE_NEAR) or (ex > 0 and pos[i, 0] > x1 - EDGE_NEAR):
                ex = 0.0
            if (ey < 0 and pos[i, 1] < y0 + EDGE_NEAR) or (ey > 0 and pos[i, 1] > y1 - EDGE_NEAR):
                ey = 0.0
            if (ex, ey) != (st["ex"], st["ey"]):
                norm = _norm(ex, ey)
                st["ex"], st["ey"] = (ex / norm, ey / norm) if norm >= 0.3 else (0.0, 0.0)
        if st["mode"] == DESCEND and abs(vel[i, 2]) < STALL_RATE:   # a stalled descent
            stall[i] += spec.tick
            if stall[i] >= STALL_TIME:
                st["mode"], stall[i] = FREE, 0.0
        else:
            stall[i] = 0.0
        (tx, ty, tz), stop_ff = plain.drone(pos[i], v, goal[i], goal_v[i], st)
        out.position[i, :2] = tx, ty
        if stop_ff:
            out.velocity[i, :2] = 0.0
        if tz > goal[i, 2]:
            out.velocity[i, 2] = 0.0
        out.position[i, 2] = tz
        if tz > ceiling or pos[i, 2] > ceiling or pos[i, 2] < spec.altitude - spec.band:
            out.observing[i] = False
        states.append(st)
        # the drone's flight mode
        high = tz > ceiling or pos[i, 2] > ceiling
        if st["mode"] != FREE:
            modes[i] = st["mode"]
        elif (abs(goal_v[i, 0]) < 1e-6 and abs(goal_v[i, 1]) < 1e-6
              and (goal[i, 0] - pos[i, 0]) ** 2 + (goal[i, 1] - pos[i, 1]) ** 2 < HOLD_RADIUS ** 2
              and vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2 < HOLD_SPEED ** 2):
            modes[i] = ROOF_MODE if high else HOLDING_MODE
        else:
            modes[i] = RAISED_MODE if high else FREE_MODE
    out.mode = modes
    return out, states, stall


def _layer(n: int, spec: MissionSpec = SPEC, **options) -> fo.FlyOver:
    layer = fo.FlyOver(FlyoverConfig(**options))
    layer.reset(spec, n)
    return layer


def _random_state(rng: np.random.Generator, n: int, layer: fo.FlyOver):
    """Drones anywhere (in keep-outs, over roofs, past the map's edge), in any phase."""
    l1, l2 = CITY.extent
    pos = np.column_stack([rng.uniform(-1.0, l1 + 1.0, n), rng.uniform(-1.0, l2 + 1.0, n), rng.uniform(2.0, 24.0, n)])
    vel = rng.uniform(-4.0, 4.0, (n, 3))
    kind = rng.integers(0, 4, n)
    vel[kind == 0, :2] = 0.0
    vel[kind == 1, :2] = rng.uniform(-0.09, 0.09, (int((kind == 1).sum()), 2))
    vel[rng.random(n) < 0.3, 2] = rng.uniform(-0.09, 0.09)
    goal = pos + np.column_stack([rng.uniform(-8, 8, (n, 2)), np.zeros(n)])
    near = rng.random(n) < 0.2
    goal[near, :2] = pos[near, :2] + rng.uniform(-0.4, 0.4, (int(near.sum()), 2))
    on = rng.random(n) < 0.1
    goal[on, :2] = pos[on, :2]
    goal[:, 2] = np.where(rng.random(n) < 0.7, SPEC.altitude, rng.uniform(3.0, 14.0, n))
    goal_v = rng.uniform(-3.0, 3.0, (n, 3))
    flow = rng.integers(0, 3, n)
    goal_v[flow == 0, :2] = 0.0
    goal_v[flow == 1, :2] = rng.uniform(-0.08, 0.08, (int((flow == 1).sum()), 2))
    layer.mode[:] = rng.integers(0, 5, n)
    layer.latch_xy[:] = np.column_stack([rng.uniform(0, l1, n), rng.uniform(0, l2, n)])
    angle = rng.uniform(-math.pi, math.pi, n)
    layer.latch_dir[:] = np.column_stack([np.cos(angle), np.sin(angle)])
    layer.latch_dir[rng.random(n) < 0.1] = 0.0
    layer.z_commit[:] = rng.uniform(4.0, 24.0, n)
    layer.travelled[:] = rng.uniform(0.0, 44.0, n)
    layer._stall[:] = rng.uniform(0.0, 3.2, n)
    observing = rng.random(n) < 0.8
    return pos, vel, Targets(position=goal, velocity=goal_v, yaw=np.zeros(n), observing=observing)


def _compare(layer, pos, vel, targets, spec=SPEC):
    want, states, stall = plain_apply(layer, spec, pos, vel, targets)
    got = layer.apply(0.0, pos, vel, targets.copy())
    assert np.array_equal(got.position, want.position), np.argwhere(got.position != want.position)[:5]
    assert np.array_equal(got.velocity, want.velocity), np.argwhere(got.velocity != want.velocity)[:5]
    assert np.array_equal(got.observing, want.observing)
    assert np.array_equal(got.mode, want.mode), np.flatnonzero(got.mode != want.mode)
    keys = ("mode", "lx", "ly", "ex", "ey", "zc", "tr")
    plain_state = np.array([[st[k] for k in keys] for st in states], dtype=float)
    layer_state = np.column_stack([layer.mode, layer.latch_xy, layer.latch_dir, layer.z_commit, layer.travelled])
    assert np.array_equal(layer_state, plain_state), np.argwhere(layer_state != plain_state)[:5]
    assert np.array_equal(layer._stall, stall)
    return got


@pytest.mark.parametrize("seed", range(12))
def test_the_layer_matches_the_plain_rules_on_random_states(seed):
    rng = np.random.default_rng(seed)
    n = 200
    layer = _layer(n)
    pos, vel, targets = _random_state(rng, n, layer)
    got = _compare(layer, pos, vel, targets)
    if seed == 1:   # the draws reach every phase and every flight mode
        assert set(layer.mode) == {FREE, HOLD, CROSS, DESCEND, BRAKE}
        assert {0, 1, 2, 3, 4, 5, 6, 7} <= set(got.mode)


def test_the_layer_matches_the_plain_rules_tick_after_tick():
    """Drones flown by a simple point-mass stand-in, with the layer's state carried on."""
    rng = np.random.default_rng(7)
    n = 40
    layer = _layer(n)
    pos = np.column_stack([rng.uniform(1, 39, n), rng.uniform(1, 29, n), np.full(n, SPEC.altitude)])
    vel = np.zeros((n, 3))
    goals = np.column_stack([rng.uniform(1, 39, n), rng.uniform(1, 29, n), np.full(n, SPEC.altitude)])
    seen = set()
    for k in range(300):
        flow = np.zeros((n, 3))
        flow[: n // 2, :2] = goals[: n // 2, :2] - pos[: n // 2, :2]
        flow[: n // 2] *= (2.0 / np.maximum(np.linalg.norm(flow[: n // 2], axis=1), 1e-9))[:, None]
        targets = Targets(position=goals.copy(), velocity=flow, yaw=np.zeros(n), observing=np.ones(n, bool))
        got = _compare(layer, pos, vel, targets)
        seen |= set(layer.mode)
        step = np.clip(got.position - pos, -0.3, 0.3)
        vel = step / SPEC.tick
        pos = pos + step
    assert {FREE, HOLD, CROSS, DESCEND} <= seen


def _one(mode=FREE, p=(10.0, 13.0, 4.0), v=(0.0, 0.0, 0.0), goal=(12.0, 13.0, 4.0), goal_v=(0.0, 0.0, 0.0),
         latch=(10.0, 13.0), direction=(1.0, 0.0), zc=14.0, tr=0.0, stall=0.0, spec=SPEC):
    layer = _layer(1, spec)
    layer.mode[0] = mode
    layer.latch_xy[0] = latch
    layer.latch_dir[0] = direction
    layer.z_commit[0] = zc
    layer.travelled[0] = tr
    layer._stall[0] = stall
    targets = Targets(position=np.array([goal], float), velocity=np.array([goal_v], float), yaw=np.zeros(1),
                      observing=np.ones(1, bool))
    return _compare(layer, np.array([p], float), np.array([v], float), targets, spec), layer


# the edges of each rule: values exactly at a threshold, and either side of it
EDGE_STATES = {
    "at rest speed": dict(v=(0.1, 0.0, 0.0)),
    "just below rest speed": dict(v=(0.0999, 0.0, 0.0)),
    "at rest speed beside a keep-out": dict(p=(12.3, 13.0, 4.0), v=(0.1, 0.0, 0.0), goal=(12.3, 11.0, 4.0)),
    "just below rest speed beside a keep-out": dict(p=(12.3, 13.0, 4.0), v=(0.0999, 0.0, 0.0),
                                                    goal=(12.3, 11.0, 4.0)),
    "feed-forward at 0.1": dict(goal_v=(0.1, 0.0, 0.0)),
    "feed-forward just above 0.1": dict(goal_v=(0.1001, 0.0, 0.0)),
    "feed-forward of exactly 0.1 across the goal": dict(p=(12.4, 13.0, 4.0), goal=(13.5, 13.0, 4.0),
                                                        goal_v=(0.0, 0.1, 0.0)),
    "feed-forward just over 0.1 across the goal": dict(p=(12.4, 13.0, 4.0), goal=(13.5, 13.0, 4.0),
                                                       goal_v=(0.0, 0.1001, 0.0)),
    "cross, feed-forward of exactly 1e-6, goal behind": dict(mode=CROSS, p=(16.0, 13.0, 14.0), goal=(10.0, 13.0, 4.0),
                                                             goal_v=(1e-6, 0.0, 0.0)),
    "goal on the drone": dict(goal=(10.0, 13.0, 4.0)),
    "goal on the drone, moving": dict(goal=(10.0, 13.0, 4.0), v=(1.0, 0.5, 0.0)),
    "goal just short of the keep-out": dict(p=(10.0, 13.0, 4.0), goal=(12.9, 13.0, 4.0)),
    "trajectory toward the keep-out": dict(goal=(11.0, 13.0, 4.0), goal_v=(2.0, 0.0, 0.0)),
    "trajectory away, momentum toward": dict(goal=(9.0, 13.0, 4.0), goal_v=(-2.0, 0.0, 0.0), v=(3.0, 0.0, 0.0)),
    "momentum toward, at rest ahead": dict(goal=(10.0, 11.0, 4.0), v=(2.5, 0.0, 0.0)),
    "hold exactly at the commit": dict(mode=HOLD, p=(12.0, 13.0, 13.5), zc=14.0),
    "hold just below the commit": dict(mode=HOLD, p=(12.0, 13.0, 13.4999), zc=14.0),
    "hold with a low commit": dict(mode=HOLD, p=(12.0, 13.0, 4.0), zc=2.0, latch=(12.5, 13.0)),
    "cross with no direction": dict(mode=CROSS, p=(16.0, 13.0, 14.0), direction=(0.0, 0.0)),
    "cross at the longest": dict(mode=CROSS, p=(16.0, 13.0, 14.0), tr=40.0, goal=(30.0, 13.0, 4.0)),
    "cross past the longest": dict(mode=CROSS, p=(16.0, 13.0, 14.0), tr=40.0001, goal=(30.0, 13.0, 4.0)),
    "cross, goal 0.3 ahead": dict(mode=CROSS, p=(16.0, 13.0, 14.0), goal=(16.3, 13.0, 4.0)),
    "cross, goal exactly 0.3 along": dict(mode=CROSS, p=(16.0, 13.0, 14.0), goal=(16.5, 13.0, 4.0),
                                          direction=(0.6, 0.8)),   # 0.5 x 0.6 is 0.3 in floating point too
    "cross, goal just past 0.3": dict(mode=CROSS, p=(16.0, 13.0, 14.0), goal=(16.3001, 13.0, 4.0)),
    "cross, goal behind": dict(mode=CROSS, p=(16.0, 13.0, 14.0), goal=(10.0, 13.0, 4.0)),
    "cross on a trajectory": dict(mode=CROSS, p=(16.0, 13.0, 14.0), goal=(10.0, 13.0, 4.0), goal_v=(-1.0, 0, 0)),
    "cross, a taller block ahead": dict(mode=CROSS, p=(31.5, 13.0, 14.0), goal=(39.0, 13.0, 4.0), zc=14.0),
    "cross, drifting into a taller block": dict(mode=CROSS, p=(31.5, 9.0, 14.0), goal=(31.5, 2.0, 4.0),
                                                direction=(0.0, -1.0), v=(3.0, 2.0, 0.0)),
    "cross, clear ahead": dict(mode=CROSS, p=(21.5, 13.0, 14.0), goal=(26.0, 13.0, 4.0)),
    "cross, clear but over the roof": dict(mode=CROSS, p=(19.5, 13.0, 14.0), goal=(26.0, 13.0, 4.0)),
    "cross toward the map edge": dict(mode=CROSS, p=(39.6, 13.0, 14.0), direction=(0.8, 0.6), goal=(39, 20, 4)),
    "cross at the edge, 0.3 of it along": dict(mode=CROSS, p=(39.6, 13.0, 14.0), direction=(math.sqrt(0.91), 0.3),
                                               goal=(39.0, 20.0, 4.0)),
    "cross toward a corner": dict(mode=CROSS, p=(39.6, 29.6, 14.0), direction=(0.6, 0.8), goal=(39, 20, 4)),
    "cross nearly out along the edge": dict(mode=CROSS, p=(0.4, 13.0, 14.0), direction=(-0.96, 0.28),
                                            goal=(5.0, 20.0, 4.0)),
    "cross at the edge line exactly": dict(mode=CROSS, p=(SPEC.map_box[2] - 0.5, 13.0, 14.0), direction=(0.8, 0.6)),
    "cross at the low x line exactly": dict(mode=CROSS, p=(SPEC.map_box[0] + 0.5, 13.0, 14.0), direction=(-0.8, 0.6)),
    "cross at the low y line exactly": dict(mode=CROSS, p=(20.0, SPEC.map_box[1] + 0.5, 14.0), direction=(0.6, -0.8)),
    "cross at the high y line exactly": dict(mode=CROSS, p=(20.0, SPEC.map_box[3] - 0.5, 14.0),
                                             direction=(0.6, 0.8)),
    "cross low edge y": dict(mode=CROSS, p=(20.0, 0.3, 14.0), direction=(0.6, -0.8), goal=(25.0, 10.0, 4.0)),
    "cross high edge y": dict(mode=CROSS, p=(20.0, 29.7, 14.0), direction=(-0.6, 0.8), goal=(25.0, 10.0, 4.0)),
    "brake, still drifting": dict(mode=BRAKE, p=(11.5, 13.0, 4.0), v=(3.0, 0.0, 0.0), latch=(11.0, 13.0)),
    "brake, stopped": dict(mode=BRAKE, p=(11.5, 13.0, 4.0), v=(0.0, 0.0, 0.0), latch=(11.0, 13.0)),
    "descend at the band": dict(mode=DESCEND, p=(22.0, 13.0, 4.5), v=(0, 0, -0.5), goal=(25.0, 13.0, 4.0)),
    "descend just above the band": dict(mode=DESCEND, p=(22.0, 13.0, 4.5001), v=(0, 0, -0.5), goal=(25, 13, 4)),
    "descend over a raised cell": dict(mode=DESCEND, p=(20.5, 13.0, 9.0), v=(0, 0, -0.5), goal=(25, 13, 4)),
    "descend, drifting into a block": dict(mode=DESCEND, p=(12.0, 13.0, 9.0), v=(3.0, 0, -0.5), goal=(25, 13, 4)),
    "descend, about to stall": dict(mode=DESCEND, p=(22.0, 13.0, 9.0), v=(0, 0, 0.05), stall=3.0 - SPEC.tick),
    "descend, stall short": dict(mode=DESCEND, p=(22.0, 13.0, 9.0), v=(0, 0, -0.0999), stall=2.0),
    "descend, at the stall rate": dict(mode=DESCEND, p=(22.0, 13.0, 9.0), v=(0, 0, 0.1), stall=2.9),
    "free, a goal above the band": dict(goal=(10.2, 13.0, 6.0)),
    "free at the hold radius": dict(goal=(10.5, 13.0, 4.0)),
    "free at the hold speed": dict(goal=(10.2, 13.0, 4.0), v=(0.3, 0.0, 0.4)),
    "free, slower than the hold speed": dict(goal=(10.2, 13.0, 4.0), v=(0.3, 0.0, 0.3999)),
    "free at the band's top": dict(p=(5.0, 5.0, 4.5), goal=(5.2, 5.0, 4.5)),
    "free just above the band": dict(p=(5.0, 5.0, 4.5001), goal=(5.2, 5.0, 4.0)),
    "free at the band's foot": dict(p=(5.0, 5.0, 3.5), goal=(7.0, 5.0, 4.0)),
    "free just below the band": dict(p=(5.0, 5.0, 3.4999), goal=(7.0, 5.0, 4.0)),
    "resting on a roof": dict(p=(17.0, 13.0, 14.0), goal=(17.2, 13.0, 4.0)),
    "free, drifting ff in y only": dict(goal=(10.0, 18.0, 4.0), goal_v=(0.0, 5e-7, 0.0)),
    "free, creeping ff in x only": dict(goal=(14.0, 18.0, 4.0), goal_v=(5e-7, 0.0, 0.0)),
    "free, creeping ff, at the goal": dict(goal=(10.2, 13.0, 4.0), goal_v=(2e-6, 0.0, 0.0)),
    "free, ff of exactly 1e-6 in x, at the goal": dict(goal=(10.2, 13.0, 4.0), goal_v=(1e-6, 0.0, 0.0)),
    "free, ff of exactly 1e-6 in y, at the goal": dict(goal=(10.2, 13.0, 4.0), goal_v=(0.0, -1e-6, 0.0)),
    "free, creeping ff y, at the goal": dict(goal=(10.2, 13.0, 4.0), goal_v=(0.0, 2e-6, 0.0)),
    "over the low block": dict(p=(7.0, 22.0, 4.0), goal=(9.0, 22.0, 4.0), goal_v=(1.0, 0.0, 0.0)),
    # hold -> cross -> descend -> free, which the way ahead blocks: four phase steps, none
    # settled; the drone is held where it is, its feed-forward stopped
    "four phase steps": dict(mode=HOLD, p=(12.5, 13.0, 4.4), latch=(12.5, 13.0), direction=(-1.0, 0.0), zc=4.5,
                             goal=(13.5, 13.0, 4.0), goal_v=(2.0, 0.0, 0.0)),
    "past the map's low corner": dict(p=(-0.5, -0.5, 4.0), goal=(1.0, 1.0, 4.0), v=(1.0, 1.0, 0.0)),
    "past the map's high corner": dict(p=(40.5, 30.5, 4.0), goal=(39.0, 29.0, 4.0), v=(-1.0, -1.0, 0.0)),
}


@pytest.mark.parametrize("case", EDGE_STATES, ids=list(EDGE_STATES))
def test_the_layer_matches_the_plain_rules_at_the_edges(case):
    _one(**EDGE_STATES[case])


def test_a_stalled_descent_flies_on_free_after_three_seconds():
    got, layer = _one(mode=DESCEND, p=(22.0, 13.0, 9.0), v=(0, 0, 0.05), stall=3.0 - SPEC.tick)
    assert layer.mode[0] == FREE and layer._stall[0] == 0.0
    got, layer = _one(mode=DESCEND, p=(22.0, 13.0, 9.0), v=(0, 0, 0.05), stall=3.0 - 2 * SPEC.tick,
                      latch=(22.0, 13.0))
    assert layer.mode[0] == DESCEND and layer._stall[0] == pytest.approx(3.0 - SPEC.tick)
    assert tuple(got.position[0]) == (22.0, 13.0, SPEC.altitude)


def test_a_drone_below_a_roof_ahead_climbs_in_place_then_crosses_then_descends():
    # 1.5 m short of the wall the keep-out begins within the stop distance: hold
    got, layer = _one(p=(12.5, 13.0, 4.0), goal=(24.0, 13.0, 4.0), goal_v=(2.0, 0.0, 0.0))
    assert layer.mode[0] == HOLD and tuple(got.position[0]) == (12.5, 13.0, 14.0)
    assert tuple(got.velocity[0]) == (0.0, 0.0, 0.0) and not got.observing[0]
    # 3 m short the carrot 2 m ahead asks for the roof + clearance already
    got, layer = _one(p=(11.0, 13.0, 4.0), goal=(24.0, 13.0, 4.0), goal_v=(2.0, 0.0, 0.0))
    assert layer.mode[0] == FREE and tuple(got.position[0]) == (13.0, 13.0, 14.0)
    got, layer = _one(mode=HOLD, p=(12.5, 13.0, 13.6), goal=(24.0, 13.0, 4.0), goal_v=(2.0, 0.0, 0.0),
                      latch=(12.5, 13.0), zc=14.0, tr=7.0)
    assert layer.mode[0] == CROSS and layer.travelled[0] == 0.0
    assert tuple(got.position[0]) == (12.5 + 2.0, 13.0, 14.0)
    got, layer = _one(mode=CROSS, p=(23.0, 13.0, 14.0), goal=(30.0, 13.0, 4.0), goal_v=(2.0, 0.0, 0.0))
    assert layer.mode[0] == DESCEND and tuple(got.position[0]) == (23.0, 13.0, 4.0)


def test_a_crossing_adds_its_flown_distance_and_ends_past_forty_metres():
    _, layer = _one(mode=CROSS, p=(16.0, 13.0, 14.0), v=(2.0, 0.0, 0.0), goal=(30.0, 13.0, 4.0), tr=10.0)
    assert layer.mode[0] == CROSS and layer.travelled[0] == pytest.approx(10.0 + 2.0 * SPEC.tick)
    _, layer = _one(mode=CROSS, p=(16.0, 13.0, 14.0), goal=(30.0, 13.0, 4.0), tr=40.5)
    assert layer.mode[0] != CROSS


def test_the_layers_target_velocities_default_to_zero_and_modes_are_filled():
    layer = _layer(2)
    targets = Targets(position=np.array([[5.0, 5.0, 4.0], [13.5, 13.0, 4.0]]), observing=np.ones(2, bool))
    got = layer.apply(0.0, np.array([[5.0, 5.0, 4.0], [12.5, 13.0, 4.0]]), np.zeros((2, 3)), targets)
    assert got.velocity.shape == (2, 3) and got.mode.dtype == np.int64
    assert list(got.mode) == [HOLDING_MODE, HOLD]


def _flyover_under_boundscheck():
    """The layer's kernels on random states, for run_under_boundscheck."""
    rng = np.random.default_rng(3)
    layer = _layer(50)
    pos, vel, targets = _random_state(rng, 50, layer)
    out = layer.apply(0.0, pos, vel, targets)
    return [float(out.position.sum()), int(out.mode.sum())]


def test_the_layers_kernels_index_in_bounds():
    assert run_under_boundscheck("test_flyover", "_flyover_under_boundscheck") == _flyover_under_boundscheck()


# -- the offline repair -----------------------------------------------------------------------
def plain_repair_profile(xy, raster, floor, ahead, behind, gap_fill, step):
    """(samples, altitude flown from each sample to the next): the window maximum over arc
    length by brute force, short low gaps between raised stretches raised to the lower side."""
    pts = []
    for a, b in zip(xy[:-1], xy[1:]):   # each side in equal steps of at most `step`
        k = max(math.ceil(np.hypot(*(b - a)) / step), 1)
        pts.extend(a + np.linspace(0.0, 1.0, k, endpoint=False)[:, None] * (b - a))
    pts = np.array(pts)
    m = len(pts)
    gaps = np.array([np.hypot(*(pts[(k + 1) % m] - pts[k])) for k in range(m)])
    s = np.concatenate([[0.0], np.cumsum(gaps)[:-1]])
    total = gaps.sum()
    need = raster.lookup(pts)
    z = np.empty(m)
    for k in range(m):
        if ahead + behind >= total:
            z[k] = need.max()
            continue
        near = np.zeros(m, dtype=bool)
        for shift in (-total, 0.0, total):   # arc length along the closed path, either way round
            near |= (s[k] - behind <= s + shift) & (s + shift <= s[k] + ahead)
        z[k] = need[near].max()
    z = np.maximum(z, floor)
    low = z <= floor
    if low.any() and not low.all():
        start = int(np.flatnonzero(~low)[0])
        k = 1
        while k < m:   # runs of low samples, in path order from the first raised one
            if not low[(start + k) % m]:
                k += 1
                continue
            j = k
            while j < m and low[(start + j) % m]:
                j += 1
            run = [(start + i) % m for i in range(k, j)]
            length = sum(gaps[(start + i) % m] for i in range(k - 1, j))
            left, right = z[(start + k - 1) % m], z[(start + j) % m]
            if length < gap_fill and right > floor:
                z[run] = min(left, right)
            k = j
    return pts, np.maximum(z, np.roll(z, -1))


def _flown(path, points):
    """Altitude of the level leg of the 3D path through each planar point (+inf if none)."""
    out = np.full(len(points), np.inf)
    for a, b in zip(path[:-1], path[1:]):
        d = b[:2] - a[:2]
        length2 = d @ d
        if length2 == 0.0:
            continue
        t = ((points - a[:2]) @ d) / length2
        off = np.abs((points[:, 0] - a[0]) * d[1] - (points[:, 1] - a[1]) * d[0]) / math.sqrt(length2)
        on = (t > 0.0) & (t < 1.0) & (off < 1e-9) & np.isinf(out)
        out[on] = a[2]
    return out


LOOPS = {
    "across the tall block": np.array([[2.0, 12.0], [38.0, 12.0], [38.0, 14.0], [2.0, 14.0], [2.0, 12.0]]),
    "through the gap and the triangle": np.array([[24.0, 2.0], [37.5, 2.0], [37.5, 29.0], [24.0, 29.0],
                                                  [24.0, 2.0]]),
    "beside two keep-outs 4 m apart": np.array([[2.0, 9.0], [38.0, 9.0], [38.0, 9.4], [2.0, 9.4],
                                                      [2.0, 9.0]]),
    "all in the open": np.array([[1.0, 1.0], [10.0, 6.0], [10.0, 1.0], [1.0, 1.0]]),
    "from a keep-out's edge": np.array([[12.8, 12.0], [38.0, 12.0], [38.0, 14.0], [2.0, 14.0], [2.0, 12.0],
                                        [12.8, 12.0]]),
    "to a keep-out's edge": np.array([[12.7, 12.0], [2.0, 12.0], [2.0, 14.0], [38.0, 14.0], [38.0, 12.0],
                                      [12.7, 12.0]]),
    "just before a keep-out": np.array([[12.75, 12.0], [38.0, 12.0], [38.0, 14.0], [2.0, 14.0], [2.0, 12.0],
                                        [12.75, 12.0]]),
    "out of a keep-out": np.array([[21.15, 12.0], [38.0, 12.0], [38.0, 14.0], [2.0, 14.0], [2.0, 12.0],
                                   [21.15, 12.0]]),
    "with a repeated corner": np.array([[2.0, 12.0], [38.0, 12.0], [38.0, 12.0], [38.0, 14.0], [2.0, 14.0],
                                        [2.0, 12.0]]),
    "all raised": np.array([[15.0, 11.0], [19.0, 11.0], [19.0, 15.0], [15.0, 11.0]]),
}


@pytest.mark.parametrize("loop", LOOPS, ids=list(LOOPS))
@pytest.mark.parametrize("ahead, behind, gap_fill", [(3.0, 0.5, 3.0), (1.0, 2.0, 6.0), (0.0, 0.0, 0.0),
                                                    (500.0, 0.5, 3.0)])
def test_the_repaired_path_flies_the_window_maximum_with_short_gaps_filled(loop, ahead, behind, gap_fill):
    xy = LOOPS[loop]
    raster = AltitudeRaster(CITY, SPEC.altitude, SPEC.clearance, 1.0, RES)
    path = fo.repair_path(xy, raster, SPEC.altitude, ahead, behind=behind, gap_fill=gap_fill, step=0.1)
    pts, want = plain_repair_profile(xy, raster, SPEC.altitude, ahead, behind, gap_fill, 0.1)
    assert np.array_equal(path[0], path[-1]) and len(path) >= 3
    legs = np.diff(path, axis=0)
    level, vertical = np.abs(legs[:, 2]) == 0.0, np.hypot(legs[:, 0], legs[:, 1]) == 0.0
    assert (level ^ vertical).all()   # level or vertical, never both (no repeated point) nor sloped
    # consecutive legs are never collinear and in the same direction (they would be one leg)
    for a, b in zip(legs[:-1], legs[1:]):
        assert np.linalg.norm(np.cross(a, b)) > 1e-12 or a @ b < 0
    # every corner of the loop is a corner of the repaired path
    corners = [tuple(c) for c in xy[:-1]]
    assert {c for c in corners} <= {tuple(p[:2]) for p in path}
    # flown between every two samples: the maximum of the two samples' altitudes
    # (a repeated corner's leg of no length is flown at no altitude)
    midpoints = (pts + np.roll(pts, -1, axis=0)) / 2
    legs_of_length = np.any(pts != np.roll(pts, -1, axis=0), axis=1)
    assert np.array_equal(_flown(path, midpoints)[legs_of_length], want[legs_of_length])


SPIKES = {
    # one sample in a raised cell (climbed and left at once), two more a sample apart, and
    # one under the loop's last sample, (1.05, 5.3)
    "mid-loop and last": {(50, 25): 9.0, (75, 25): 7.0, (77, 25): 7.0, (5, 26): 8.0},
    # one under the loop's first sample alone, (1.05, 5.1)
    "first": {(5, 25): 8.5, (50, 25): 9.0},
}


@pytest.mark.parametrize("spikes", SPIKES, ids=list(SPIKES))
@pytest.mark.parametrize("ahead, gap_fill", [(0.0, 0.0), (0.3, 0.0), (0.0, 1.0)])
def test_a_single_raised_cell_is_climbed_over_and_left(ahead, gap_fill, spikes):
    raster = AltitudeRaster(City("open", (40.0, 30.0), ()), SPEC.altitude, SPEC.clearance, 1.0, RES)
    for cell, height in SPIKES[spikes].items():
        raster.z[cell] = height
    xy = np.array([[1.05, 5.1], [30.05, 5.1], [30.05, 8.1], [1.05, 8.1], [1.05, 5.1]])
    path = fo.repair_path(xy, raster, SPEC.altitude, ahead, behind=0.0, gap_fill=gap_fill, step=0.2)
    pts, want = plain_repair_profile(xy, raster, SPEC.altitude, ahead, 0.0, gap_fill, 0.2)
    cells = list(zip((pts[:, 0] / RES).astype(int), (pts[:, 1] / RES).astype(int)))
    assert all(cells.count(cell) == 1 for cell in SPIKES[spikes])   # one sample in each
    midpoints = (pts + np.roll(pts, -1, axis=0)) / 2
    assert np.array_equal(_flown(path, midpoints), want)
    legs = np.diff(path, axis=0)
    assert ((legs[:, 2] == 0.0) ^ (np.hypot(legs[:, 0], legs[:, 1]) == 0.0)).all()
    assert max(path[:, 2]) == 9.0 and np.array_equal(path[0], path[-1])


def test_a_window_all_but_one_sample_long_still_reaches_the_sample_before_the_seam():
    raster = AltitudeRaster(City("open", (40.0, 30.0), ()), SPEC.altitude, SPEC.clearance, 1.0, RES)
    raster.z[5, 27] = 9.5                    # under the loop's last sample but one, (1.05, 5.5)
    raster.z[50, 25] = 9.0
    xy = np.array([[1.05, 5.1], [30.05, 5.1], [30.05, 8.1], [1.05, 8.1], [1.05, 5.1]])   # 64 m round
    path = fo.repair_path(xy, raster, SPEC.altitude, 63.95, behind=0.0, gap_fill=0.0, step=0.2)
    pts, want = plain_repair_profile(xy, raster, SPEC.altitude, 63.95, 0.0, 0.0, 0.2)
    assert raster.lookup(pts[-2:-1])[0] == 9.5 and set(want) == {9.5} and set(path[:, 2]) == {9.5}
    assert np.array_equal(_flown(path, (pts + np.roll(pts, -1, axis=0)) / 2), want)


def test_the_loops_reach_a_gap_filled_and_one_left_low():
    raster = AltitudeRaster(CITY, SPEC.altitude, SPEC.clearance, 1.0, RES)
    xy = LOOPS["beside two keep-outs 4 m apart"]
    _, unfilled = plain_repair_profile(xy, raster, SPEC.altitude, 0.0, 0.0, 0.0, 0.1)
    _, filled = plain_repair_profile(xy, raster, SPEC.altitude, 0.0, 0.0, 6.0, 0.1)
    _, short = plain_repair_profile(xy, raster, SPEC.altitude, 0.0, 0.0, 3.0, 0.1)
    raised = filled > unfilled
    assert raised.sum() >= 40 and set(filled[raised]) == {SPEC.altitude + 1.0}   # 4 m of lane, to the lower roof
    assert np.array_equal(short, unfilled)


def test_gap_filling_raises_only_short_low_runs_to_the_lower_side():
    gaps = np.full(12, 0.5)
    z = np.array([9.0, 4.0, 4.0, 7.0, 4.0, 4.0, 4.0, 4.0, 4.0, 4.0, 8.0, 4.0])
    out = fo._fill_gaps(z, gaps, 4.0, 1.6)
    # runs [1, 2] (1.5 m from 9 to 7) and [11] (1.0 m, 8 to 9 across the closing seam) fill;
    # [4..9] (3.5 m) does not
    assert list(out) == [9.0, 7.0, 7.0, 7.0, 4.0, 4.0, 4.0, 4.0, 4.0, 4.0, 8.0, 8.0]
    assert list(z) == [9.0, 4.0, 4.0, 7.0, 4.0, 4.0, 4.0, 4.0, 4.0, 4.0, 8.0, 4.0]   # not edited in place
    assert list(fo._fill_gaps(z, gaps, 4.0, 1.5)) == [9.0, 4.0, 4.0, 7.0, 4.0, 4.0, 4.0, 4.0, 4.0, 4.0, 8.0, 8.0]
    assert list(fo._fill_gaps(z, gaps, 4.0, 4.0)) == [9.0, 7.0, 7.0, 7.0, 7.0, 7.0, 7.0, 7.0, 7.0, 7.0, 8.0, 8.0]
    # a low start: the scan begins at the first raised sample
    rolled = np.roll(z, 5)
    assert list(fo._fill_gaps(rolled, gaps, 4.0, 1.6)) == list(np.roll(out, 5))
    # one raised sample: the low run round the seam is between it and itself
    assert list(fo._fill_gaps(np.array([4.0, 9.0, 4.0, 4.0]), gaps[:4], 4.0, 2.1)) == [9.0] * 4
    assert list(fo._fill_gaps(np.array([4.0, 9.0, 4.0, 4.0]), gaps[:4], 4.0, 2.0)) == [4.0, 9.0, 4.0, 4.0]
    # the scan starts at the first raised sample: the run round the seam is three gaps long
    seam = np.array([4.0, 9.0, 4.0, 4.0, 4.0, 7.0, 4.0])
    assert list(fo._fill_gaps(seam, gaps[:7], 4.0, 1.2)) == list(seam)
    assert list(fo._fill_gaps(seam, gaps[:7], 4.0, 1.6)) == [7.0, 9.0, 4.0, 4.0, 4.0, 7.0, 7.0]
    flat = np.full(5, 4.0)
    assert fo._fill_gaps(flat, gaps[:5], 4.0, 9.0) is flat
    high = np.full(5, 6.0)
    assert fo._fill_gaps(high, gaps[:5], 4.0, 9.0) is high


def test_collinear_and_repeated_points_are_dropped_and_reversals_kept():
    path = np.array([[0, 0, 4], [1, 0, 4], [1, 0, 4], [2, 0, 4], [2, 0, 6], [2, 0, 8], [3, 0, 8], [1, 0, 8],
                     [1, 0, 4], [0, 0, 4]], dtype=float)
    out = fo._drop_collinear(path)
    assert out.tolist() == [[0, 0, 4], [2, 0, 4], [2, 0, 8], [3, 0, 8], [1, 0, 8], [1, 0, 4], [0, 0, 4]]
    assert fo._drop_collinear(np.array([[0, 0, 4.0], [0, 0, 4.0], [1, 0, 4.0]])).tolist() == [[0, 0, 4], [1, 0, 4]]
    # points a hundred-thousandth of their size apart are one point
    near = np.array([[0, 0, 4.0], [10, 0, 4.0], [10 + 1e-5, 0, 4.0 + 1e-5], [20, 0, 4.0], [20, 5, 4.0]])
    assert fo._drop_collinear(near).tolist() == [[0, 0, 4], [20, 0, 4], [20, 5, 4]]
    # a reversal is a corner however short its legs
    short = np.array([[0, 0, 4.0], [0.5, 0, 4.0], [0.2, 0, 4.0]])
    assert fo._drop_collinear(short).tolist() == short.tolist()
    # a kink smaller than a nanometre per metre is straight
    bent = np.array([[0, 0, 4.0], [1, 1e-10, 4.0], [2, 0, 4.0]])
    assert fo._drop_collinear(bent).tolist() == [[0, 0, 4], [2, 0, 4]]
    kinked = np.array([[0, 0, 4.0], [1, 1e-6, 4.0], [2, 0, 4.0]])
    assert len(fo._drop_collinear(kinked)) == 3
    # straightness is an angle: a microradian's kink between legs of a centimetre is kept
    short_kink = np.array([[0, 0, 4.0], [0.01, 0, 4.0], [0.02, 1e-8, 4.0]])
    assert len(fo._drop_collinear(short_kink)) == 3


def test_the_repairs_defaults_are_the_documented_window_and_gap():
    raster = AltitudeRaster(CITY, SPEC.altitude, SPEC.clearance, 1.0, RES)
    for xy in LOOPS.values():
        for ahead in (0.0, 1.0, 2.0):
            assert np.array_equal(fo.repair_path(xy, raster, SPEC.altitude, ahead),
                                  fo.repair_path(xy, raster, SPEC.altitude, ahead, behind=0.5, gap_fill=3.0, step=0.1))
    # across the tall block the lane's low gap is 3.2 m with no window ahead, 2.2 m with 1 m:
    # the default fills the one and not the other
    xy = LOOPS["across the tall block"]
    for ahead, other in ((0.0, 4.0), (1.0, 2.0)):
        assert not np.array_equal(fo.repair_path(xy, raster, SPEC.altitude, ahead),
                                  fo.repair_path(xy, raster, SPEC.altitude, ahead, gap_fill=other))


def test_the_pipeline_has_the_layer_unless_it_is_switched_off():
    from planners.base import MapBounds
    from planners.separation import Separation

    on = fo.flying_over("x", FlyoverConfig(), core=None)
    assert [type(layer) for layer in on.layers] == [MapBounds, fo.FlyOver, Separation, MapBounds]
    off = fo.flying_over("x", FlyoverConfig(flyover=False), core=None)
    assert [type(layer) for layer in off.layers] == [MapBounds, Separation, MapBounds]
    raster = fo.required_altitude_raster(SPEC, FlyoverConfig(flyover_margin=2.0))
    assert raster.margin == 2.0 and raster.res == RES
    assert np.array_equal(raster.z, _layer(1, SPEC, flyover_margin=2.0).raster.z)
