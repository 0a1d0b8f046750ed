"""flyOverBuildings: climb over, cross and descend from buildings too tall to pass at h~.

The paper's subroutine replaces every part of a path that crosses a building reaching
above the flight altitude with a climb to above the roof, a crossing, and a descent back
to the sensing altitude h~. Buildings no taller than h~ - clearance are passed at h~ and
never detoured. Here it comes in two forms that share one rule:

    required altitude z_req(x, y) = max(h~, roof + clearance of every building taller than
    h~ - clearance whose footprint is within `margin` (1 m, >= the body's 0.71 m
    half-diagonal) of (x, y)),

kept on a 0.2 m grid (`AltitudeRaster`, conservative per cell).

* `repair_path` (offline, for a path known in advance: the lawnmower cycle) turns a
  planar closed path into a 3D one: along the path the altitude is z_req maximised over
  a window that starts `stop_distance(u) + climb_lead` ahead and ends 0.5 m behind, so
  every climb is finished before the drone comes within stopping distance of the
  keep-out and every descent starts only after it has left it; low gaps shorter than
  `gap_fill` between two raised stretches stay raised. Climbs and descents are vertical
  segments, flown at below the controller's climb / descent limits.

* `FlyOver` (online, the layer every planner but avoiding-ergodic ends with) works on
  the target the core method asked for, each tick, for the whole team in one kernel:
  1. the target is placed at most `climb_lead` (4 m) ahead of the drone (a carrot), so
     every target above a tall footprint can be given its own altitude;
  2. z_req is sampled along the segment drone -> target and along the drone's velocity
     for its stop distance v^2 / (2 a_brake) + v * 0.2 s + 0.6 m; the target altitude
     becomes the largest of the core's altitude and these samples, so the climb starts
     while the drone is still approaching;
  3. if any sample that the drone could reach before it can stop needs more than the
     drone's current altitude + `tolerance` (0.5 m), the drone *holds*: its horizontal
     target is latched where it was when the hold began, the feed-forward is zeroed, and
     it climbs in place; the hold ends as soon as nothing ahead is too high;
  4. a drone whose target altitude or own altitude is out of the sensing band
     (h~ +- 0.5 m) is marked not observing.
  Descent is automatic: once neither the drone's own position nor anything ahead needs
  the extra height, the target altitude falls back to the core's.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from planners.base import AltitudeRaster, FlyoverConfig, LATENCY, STOP_MARGIN, raster_lookup, stop_distance
from urbansim import defaults
from urbansim.city import City
from urbansim.protocols import Targets

TOLERANCE = 0.5     # m, a drone may enter a raised cell this far below its required altitude
SAMPLES = 17        # samples per probe (0.25 m apart on a 4 m probe)
RASTER_RES = 0.2    # m


@numba.njit(cache=True)
def _flyover(pos, vel, tpos, tvel, obs, z, res, altitude, band, tol, lead, brake, latency, margin,
             nsamp, ceiling, hold_active, hold_xy):  # pragma: no cover - jitted
    n = pos.shape[0]
    for i in range(n):
        px = pos[i, 0]
        py = pos[i, 1]
        pz = pos[i, 2]
        vx = vel[i, 0]
        vy = vel[i, 1]
        sp = math.sqrt(vx * vx + vy * vy)
        lstop = sp * sp / (2.0 * brake) + sp * latency + margin
        dx = tpos[i, 0] - px
        dy = tpos[i, 1] - py
        dist = math.sqrt(dx * dx + dy * dy)
        ux = 0.0
        uy = 0.0
        if dist > 1e-9:
            ux = dx / dist
            uy = dy / dist
        if dist > lead:
            dist = lead
        tx = px + ux * dist
        ty = py + uy * dist
        core_z = tpos[i, 2]
        zneed = max(core_z, raster_lookup(z, res, px, py))
        block = False
        for k in range(nsamp):
            s = dist * k / (nsamp - 1)
            zr = raster_lookup(z, res, px + ux * s, py + uy * s)
            if zr > zneed:
                zneed = zr
            if zr - tol > pz and s <= lstop:
                block = True
        if sp > 1e-6:
            wx = vx / sp
            wy = vy / sp
            for k in range(nsamp):
                s = lstop * k / (nsamp - 1)
                zr = raster_lookup(z, res, px + wx * s, py + wy * s)
                if zr > zneed:
                    zneed = zr
                if zr - tol > pz:
                    block = True
        if block:
            if not hold_active[i]:
                hold_active[i] = True
                hold_xy[i, 0] = px
                hold_xy[i, 1] = py
            tpos[i, 0] = hold_xy[i, 0]
            tpos[i, 1] = hold_xy[i, 1]
            tvel[i, 0] = 0.0
            tvel[i, 1] = 0.0
        else:
            hold_active[i] = False
            tpos[i, 0] = tx
            tpos[i, 1] = ty
        if zneed > ceiling[i]:  # another drone above: climb no further for now
            zneed = max(ceiling[i], min(pz, zneed))
        if zneed > core_z:
            tvel[i, 2] = 0.0
        tpos[i, 2] = zneed
        if zneed > altitude + band or pz > altitude + band or pz < altitude - band:
            obs[i] = False


class FlyOver:
    """The online flyOverBuildings layer (see the module docstring)."""

    def __init__(self, config: FlyoverConfig) -> None:
        self.config = config
        self.raster: AltitudeRaster | None = None
        self.holding = np.zeros(0, dtype=bool)
        self.hold_xy = np.zeros((0, 2))
        self.separation = None   # the Separation layer before this one, for its ceilings
        self._no_ceiling = np.zeros(0)

    def reset(self, city: City, n_agents: int) -> None:
        c = self.config
        self.raster = AltitudeRaster(city, c.altitude, c.clearance, c.flyover_margin, RASTER_RES)
        self.holding = np.zeros(n_agents, dtype=bool)
        self.hold_xy = np.zeros((n_agents, 2))
        self._no_ceiling = np.full(n_agents, np.inf)

    def required_altitude(self, xy: np.ndarray) -> np.ndarray:
        assert self.raster is not None, "reset() first"
        return self.raster.lookup(xy)

    def apply(self, t: float, positions: np.ndarray, velocities: np.ndarray, targets: Targets) -> Targets:
        c = self.config
        r = self.raster
        assert r is not None, "reset() first"
        _flyover(positions, velocities, targets.position, targets.velocity, targets.observing, r.z, r.res,
                 c.altitude, defaults.SENSING_BAND, TOLERANCE, c.climb_lead, c.brake_accel, LATENCY,
                 STOP_MARGIN, SAMPLES, self._ceiling(), self.holding, self.hold_xy)
        return targets


    def _ceiling(self) -> np.ndarray:
        sep = self.separation
        if sep is not None and len(sep.ceiling) == len(self._no_ceiling):
            return sep.ceiling
        return self._no_ceiling


def repair_path(xy: np.ndarray, raster: AltitudeRaster, floor: float, ahead: float, behind: float = 0.5,
                gap_fill: float = 3.0, step: float = 0.1) -> np.ndarray:
    """flyOverBuildings for a closed planar path known in advance.

    `xy` (m, 2) are the vertices of a closed path (first == last). Returns (k, 3) vertices
    of a closed 3D path: horizontal stretches at constant altitude joined by vertical climbs
    and descents. The altitude at arc length s is max z_req over [s - behind, s + ahead].
    """
    xy = np.asarray(xy, dtype=float)
    seg = np.diff(xy, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    # dense samples, keeping every original vertex
    pieces = []
    for a, d, ln in zip(xy[:-1], seg, seg_len):
        k = max(int(math.ceil(ln / step)), 1)
        pieces.append(a + np.linspace(0.0, 1.0, k, endpoint=False)[:, None] * d)
    samples = np.vstack(pieces)                     # closed: the last vertex is samples[0]
    m = len(samples)
    is_vertex = np.zeros(m, dtype=bool)
    is_vertex[np.cumsum([0] + [max(int(math.ceil(ln / step)), 1) for ln in seg_len[:-1]])] = True
    gaps = np.hypot(*np.diff(np.vstack([samples, samples[:1]]), axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(gaps)])[:-1]
    total = float(gaps.sum())
    zr = raster.lookup(samples)
    if ahead + behind >= total:
        zpath = np.full(m, zr.max())
    else:  # windowed max over [s - behind, s + ahead] on the closed path
        ext_s = np.concatenate([s - total, s, s + total])
        ext_z = np.concatenate([zr, zr, zr])
        lo = np.searchsorted(ext_s, s - behind, side="left")
        hi = np.minimum(np.searchsorted(ext_s, s + ahead, side="right"), len(ext_z) - 1)
        zpath = np.maximum.reduceat(ext_z, np.stack([lo, hi]).T.ravel())[::2]
    zpath = np.maximum(zpath, floor)
    zpath = _fill_gaps(zpath, gaps, floor, gap_fill)
    # 3D vertices: keep corners and every altitude change (vertical segments there)
    out = [(samples[0, 0], samples[0, 1], zpath[0])]

    def transition(prev: int, here: int, z_here: float) -> None:
        z_prev = zpath[prev]
        if z_here > z_prev:   # climb at the last low sample, then move on
            if out[-1][:2] != (samples[prev, 0], samples[prev, 1]):
                out.append((samples[prev, 0], samples[prev, 1], z_prev))
            out.append((samples[prev, 0], samples[prev, 1], z_here))
            out.append((samples[here, 0], samples[here, 1], z_here))
        else:                 # descend at the first low sample
            out.append((samples[here, 0], samples[here, 1], z_prev))
            out.append((samples[here, 0], samples[here, 1], z_here))

    for k in range(1, m):
        if zpath[k] != zpath[k - 1]:
            transition(k - 1, k, zpath[k])
        elif is_vertex[k]:
            out.append((samples[k, 0], samples[k, 1], zpath[k]))
    if zpath[0] != zpath[m - 1]:
        transition(m - 1, 0, zpath[0])
    else:
        out.append((samples[0, 0], samples[0, 1], zpath[0]))
    path = np.asarray(out, dtype=float)
    return _drop_collinear(path)


def _fill_gaps(z: np.ndarray, gaps: np.ndarray, floor: float, gap_fill: float) -> np.ndarray:
    """Keep short low stretches between two raised ones raised (at the lower of the two)."""
    low = z <= floor
    if low.all() or not low.any():
        return z
    z = z.copy()
    m = len(z)
    # rotate so that index 0 is raised, then scan runs of low samples
    first_high = int(np.flatnonzero(~low)[0])
    order = (np.arange(m) + first_high) % m
    zz = z[order]
    gg = gaps[order]
    k = 0
    while k < m:
        if zz[k] > floor:
            k += 1
            continue
        j = k
        while j < m and zz[j] <= floor:
            j += 1
        length = float(gg[k - 1:j].sum()) if k > 0 else float(gg[:j].sum())
        left = zz[k - 1]
        right = zz[j % m]
        if length < gap_fill and right > floor:
            zz[k:j] = min(left, right)
        k = j
    z[order] = zz
    return z


def _drop_collinear(path: np.ndarray) -> np.ndarray:
    """Remove repeated points and interior points of straight runs."""
    keep = [path[0]]
    for p in path[1:]:
        if np.allclose(p, keep[-1], atol=1e-12):
            continue
        keep.append(p)
    keep_arr = np.asarray(keep)
    if len(keep_arr) < 3:
        return keep_arr
    out = [keep_arr[0]]
    for k in range(1, len(keep_arr) - 1):
        a = keep_arr[k] - out[-1]
        b = keep_arr[k + 1] - keep_arr[k]
        cross = np.linalg.norm(np.cross(a, b))
        if cross > 1e-9 * max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12) or np.dot(a, b) < 0:
            out.append(keep_arr[k])
    out.append(keep_arr[-1])
    return np.asarray(out)


def required_altitude_raster(city: City, config: FlyoverConfig) -> AltitudeRaster:
    """The z_req grid `FlyOver` uses for `config` on `city`."""
    return AltitudeRaster(city, config.altitude, config.clearance, config.flyover_margin, RASTER_RES)


def lead_distance(config: FlyoverConfig, speed: float) -> float:
    """How far ahead of a keep-out an offline path, flown at `speed`, must already be at
    altitude: its stop distance plus 0.5 m (the online layer then never has to hold it)."""
    return stop_distance(speed, config.brake_accel) + 0.5
