"""flyOverBuildings: climb over, cross and descend from buildings too tall to pass at h~.

The paper's subroutine replaces every part of a path that crosses a building reaching
above the flight altitude with a climb to above the roof, a crossing, and a descent back
to the sensing altitude h~. Buildings no taller than h~ - clearance are passed at h~ and
never detoured. Here it comes in two forms that share one rule:

    required altitude z_req(x, y) = max(h~, roof + clearance of every building taller than
    h~ - clearance whose footprint is within `flyover_margin` (1 m, >= the body's 0.71 m
    half-diagonal) of (x, y)),

kept on a 0.2 m grid (`AltitudeRaster`, conservative per cell). The band around a
footprint where z_req is raised is the *keep-out* (for a drone below the roof).

* `repair_path` (offline, for a path known in advance: the lawnmower cycle) turns a
  planar closed path into a 3D one: along the path the altitude is z_req maximised over
  a window from 0.5 m behind to the stop distance at the schedule speed + 0.5 m ahead,
  so every climb is finished before the drone comes within stopping distance of a
  keep-out and every descent starts only after it has left it; low gaps shorter than
  `gap_fill` (3 m) between two raised stretches stay raised. Climbs and descents are
  vertical segments, timed below the controller's climb and descent limits.

* `FlyOver` (online; the obstacle layer of every planner but avoiding-ergodic) edits the
  core method's targets each tick, for the whole team in one kernel, as a small state
  machine per drone. Stop distance: v^2 / (2 brake_accel) + 0.2 s x v + 0.6 m.
  - free: the target is placed at most `climb_lead` (2 m) ahead (a carrot), and its
    altitude is at least z_req under the drone and under the target, so a target above a
    tall footprint is always at roof + clearance or higher. z_req is sampled along the
    way ahead (the feed-forward direction of a trajectory, or toward a goal but not past
    it) and along the velocity, each for at least the stop distance; if anything the
    drone could reach before it can stop needs more than its altitude + `TOLERANCE`
    (0.5 m), the drone goes to hold (the way ahead) or brake (its momentum only).
  - brake: only the drone's own momentum (not its way ahead) would carry it into a
    keep-out: its horizontal target is latched where it is, so the controller brakes as
    hard as it can, until it has slowed enough; then free again.
  - hold (climb): the horizontal target is latched where the drone was, feed-forward
    zeroed, and the drone climbs in place to the highest z_req ahead; then crosses.
  - cross: the drone flies on at that altitude along the latched direction (the path's
    direction when the hold began; a planner that seeks a fixed goal ends the crossing
    when the goal is reached or behind) until neither its own cell nor anything within
    the stop distance at u_max (+ 0.5 m) ahead is raised, holding again if a taller
    building comes up.
  - descend: it then descends in place to the core's altitude, and is free again.
  A drone whose target altitude or own altitude is out of the sensing band (h~ +- 0.5 m)
  is marked not observing. Around the kernel (`FlyOver.apply`): a drone slower than
  `REST_SPEED` is handed to it at rest, a crossing latched toward the map edge at the
  bounds line keeps only its direction along the edge (`_crossing_in_map`), a descent in
  place stalled for 3 s (held above a drone beneath it) flies on free (`_descent_watch`), and each
  drone's flight mode (urbansim.protocols.MODES) is written into the targets (`_classify`). Committing to the climb and the crossing keeps a planner
  whose direction wanders (ergodic) from dithering between climbing and descending.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from planners.base import Core, FlyoverConfig, LayeredPlanner, standard_layers
from planners.geometry import AltitudeRaster, raster_lookup
from urbansim.bounds import map_box
from urbansim.protocols import FREE_MODE, HOLDING_MODE, RAISED_MODE, ROOF_MODE, Targets
from urbansim.spec import LATENCY, STOP_MARGIN, MissionSpec

TOLERANCE = 0.5     # m, a drone may enter a raised cell this far below its required altitude
SAMPLES = 17        # samples per probe (at most 0.2 m apart on a 3 m probe)
RASTER_RES = 0.2    # m


FREE, HOLD, CROSS, DESCEND, BRAKE = 0, 1, 2, 3, 4
MAX_CROSS = 40.0    # m, longest committed crossing before the drone is free again


@numba.njit(cache=True, inline="always")
def _probe(z, res, px, py, ux, uy, length, nsamp, pz, tol, reach):  # pragma: no cover - jitted
    """Max z_req along a ray, and whether a sample within `reach` needs more than pz + tol."""
    zmax = -np.inf
    block = False
    for k in range(nsamp):
        s = length * k / (nsamp - 1)
        zr = raster_lookup(z, res, px + ux * s, py + uy * s)
        if zr > zmax:
            zmax = zr
        if zr - tol > pz and s <= reach:
            block = True
    return zmax, block


# The state machine runs on numbers, not arrays: a drone's phase state
#     s = (mode, latch x, latch y, latched direction x, y, committed altitude, crossed so far)
# is read from the layer's arrays before its phase steps and written back after them, and
# the phase helpers take no array but the z_req grid (arrays handed to an inlined helper
# per drone cost reference counting that shows in the tick). The drone is
#     drone = (x, y, z, unit velocity x, y, speed, stop distance, z_req under it)
# and what the core asks is goal = (`_way_ahead`'s tuple, the core's altitude). A phase
# step returns (settled, target, s): if settled, target = (x, y, z, stop feed-forward) is
# the tick's target; if not, the drone goes on in the phase s names.
NO_TARGET = (0.0, 0.0, 0.0, True)


@numba.njit(cache=True, inline="always")
def _kinematics(vx, vy, brake, latency, margin):  # pragma: no cover - jitted
    """(speed, stop distance, unit velocity x, y): v^2 / (2 brake) + latency v + margin."""
    sp = math.sqrt(vx * vx + vy * vy)
    lstop = sp * sp / (2.0 * brake) + sp * latency + margin
    if sp > 1e-6:
        return sp, lstop, vx / sp, vy / sp
    return sp, lstop, 0.0, 0.0


@numba.njit(cache=True, inline="always")
def _way_ahead(dx, dy, fx, fy, lead, lstop):  # pragma: no cover - jitted
    """What the core asks: the goal offset (dx, dy), and the way ahead along which the
    altitude required ahead is probed. Returns (dx, dy, dist, ux, uy, hx, hy, ahead,
    seeking): (ux, uy) toward the goal; a trajectory (feed-forward faster than 0.1 m/s) is
    looked at along its feed-forward for at least the stop distance `lstop`, a goal toward
    it for as long but not past it; `seeking`: a fixed goal (no feed-forward)."""
    dist = math.sqrt(dx * dx + dy * dy)
    ux = 0.0
    uy = 0.0
    if dist > 1e-9:
        ux = dx / dist
        uy = dy / dist
    fs = math.sqrt(fx * fx + fy * fy)
    hx = ux
    hy = uy
    ahead = max(min(dist, lead), min(dist, lstop))
    if fs > 0.1:
        hx = fx / fs
        hy = fy / fs
        ahead = max(min(dist, lead), lstop)
    return dx, dy, dist, ux, uy, hx, hy, ahead, fs < 1e-6


@numba.njit(cache=True, inline="always")
def _free(z, grid, drone, goal, lead, s):  # pragma: no cover - jitted
    """free: a carrot at most `lead` toward the goal, at least z_req under the drone and
    under the carrot. Goes to hold (latching the way ahead) if the way ahead needs more
    than the drone's altitude + tol within the stop distance, to brake if only its
    momentum carries it there."""
    px, py, pz, wx, wy, sp, lstop, zhere = drone
    dx, dy, dist, ux, uy, hx, hy, ahead, seeking, core_z = goal
    res, nsamp, tol = grid
    m, lx, ly, ldx, ldy, zc, tr = s
    step = min(dist, lead)
    tx = px + ux * step
    ty = py + uy * step
    za, ba = _probe(z, res, px, py, hx, hy, ahead, nsamp, pz, tol, lstop)
    zb, bb = _probe(z, res, px, py, wx, wy, lstop, nsamp, pz, tol, lstop)
    if ba:   # the way ahead is too high: climb, then cross
        return False, NO_TARGET, (HOLD, px, py, hx, hy, max(za, zhere), tr)
    if bb:   # only the drone's own momentum carries it there: stop first
        return False, NO_TARGET, (BRAKE, px, py, ldx, ldy, zc, tr)
    return True, (tx, ty, max(core_z, zhere, raster_lookup(z, res, tx, ty)), False), s


@numba.njit(cache=True, inline="always")
def _hold(z, grid, drone, core_z, s):  # pragma: no cover - jitted
    """hold: climbs in place at the latch point to the committed altitude (raised to z_req
    here and there); crosses once within tol of it."""
    px, py, pz, wx, wy, sp, lstop, zhere = drone
    res, nsamp, tol = grid
    m, lx, ly, ldx, ldy, zc, tr = s
    zc = max(zc, zhere, raster_lookup(z, res, lx, ly))
    if pz >= zc - tol:
        return False, NO_TARGET, (CROSS, lx, ly, ldx, ldy, zc, 0.0)
    return True, (lx, ly, max(zc, core_z), True), (m, lx, ly, ldx, ldy, zc, tr)


@numba.njit(cache=True, inline="always")
def _cross(z, grid, drone, goal, crossing, s):  # pragma: no cover - jitted
    """cross: flies on at the committed altitude along the latched direction. Ends (free)
    with no direction latched, past `max_cross`, or, seeking a fixed goal, at or past it;
    holds again if a taller building comes up within the stop distance (ahead or along
    its momentum); descends once neither its cell, nor `clear` ahead, nor its momentum's
    way is raised above the core's altitude. `crossing` is (lead, max_cross, clear, dt)."""
    px, py, pz, wx, wy, sp, lstop, zhere = drone
    dx, dy, dist, ux, uy, hx, hy, ahead, seeking, core_z = goal
    res, nsamp, tol = grid
    lead, max_cross, clear, dt = crossing
    m, lx, ly, ex, ey, zc, tr = s
    done = (ex == 0.0 and ey == 0.0) or tr > max_cross
    if seeking and (dx * ex + dy * ey) <= 0.3:
        done = True   # the goal is reached or behind
    if done:
        return False, NO_TARGET, (FREE, lx, ly, ex, ey, zc, tr)
    zcx, bc = _probe(z, res, px, py, ex, ey, max(lead, lstop), nsamp, pz, tol, lstop)
    zb, bb = _probe(z, res, px, py, wx, wy, lstop, nsamp, pz, tol, lstop)
    if bc or bb:   # a taller building ahead (or drifting into one): climb again
        return False, NO_TARGET, (HOLD, px, py, ex, ey, max(zc, zcx, zb), tr)
    # raised under the drone or within `clear` ahead: keep crossing
    zs, _ = _probe(z, res, px, py, ex, ey, max(clear, lstop), nsamp, pz, tol, 0.0)
    if zhere <= core_z and zs <= core_z and zb <= core_z:
        return False, NO_TARGET, (DESCEND, px, py, ex, ey, zc, tr)
    tr = tr + sp * dt
    step = lead
    if seeking:
        step = min(lead, max(dx * ex + dy * ey, 0.0))
    zc = max(zc, zcx)
    return True, (px + ex * step, py + ey * step, max(zc, core_z), True), (m, lx, ly, ex, ey, zc, tr)


@numba.njit(cache=True, inline="always")
def _brake(z, grid, drone, core_z, s):  # pragma: no cover - jitted
    """brake: held at the latch point (braking as hard as it can) until the drone's
    momentum no longer carries it anywhere too high for it; then free."""
    px, py, pz, wx, wy, sp, lstop, zhere = drone
    res, nsamp, tol = grid
    m, lx, ly, ldx, ldy, zc, tr = s
    zb, bb = _probe(z, res, px, py, wx, wy, lstop, nsamp, pz, tol, lstop)
    if not bb:
        return False, NO_TARGET, (FREE, lx, ly, ldx, ldy, zc, tr)
    return True, (lx, ly, max(core_z, zhere, raster_lookup(z, res, lx, ly)), True), s


@numba.njit(cache=True, inline="always")
def _descend(z, grid, drone, core_z, band, s):  # pragma: no cover - jitted
    """descend: down in place at the latch point to the core's altitude; brake if its
    momentum carries it into a keep-out; free once within `band` of that altitude, or
    over a raised cell."""
    px, py, pz, wx, wy, sp, lstop, zhere = drone
    res, nsamp, tol = grid
    m, lx, ly, ldx, ldy, zc, tr = s
    zb, bb = _probe(z, res, px, py, wx, wy, lstop, nsamp, pz, tol, lstop)
    if bb:
        return False, NO_TARGET, (BRAKE, px, py, ldx, ldy, zc, tr)
    if pz <= core_z + band or zhere > core_z:
        return False, NO_TARGET, (FREE, lx, ly, ldx, ldy, zc, tr)
    return True, (lx, ly, max(core_z, zhere, raster_lookup(z, res, lx, ly)), True), s


@numba.njit(cache=True)
def _flyover(pos, vel, tpos, tvel, obs, z, res, altitude, band, tol, lead, brake, latency, margin, nsamp,
             max_cross, clear, dt, mode, latch_xy, latch_dir, z_commit, travelled):  # pragma: no cover - jitted
    """The online layer for the whole team: per drone, what it flies and what the core
    asks, up to four phase steps of its state machine, then the new target and its
    feed-forward limits."""
    grid = (res, nsamp, tol)
    crossing = (lead, max_cross, clear, dt)
    for i in range(pos.shape[0]):
        px = pos[i, 0]
        py = pos[i, 1]
        pz = pos[i, 2]
        sp, lstop, wx, wy = _kinematics(vel[i, 0], vel[i, 1], brake, latency, margin)
        zhere = raster_lookup(z, res, px, py)
        drone = (px, py, pz, wx, wy, sp, lstop, zhere)
        core_z = tpos[i, 2]
        dx, dy, dist, ux, uy, hx, hy, ahead, seeking = _way_ahead(tpos[i, 0] - px, tpos[i, 1] - py, tvel[i, 0],
                                                                 tvel[i, 1], lead, lstop)
        goal = (dx, dy, dist, ux, uy, hx, hy, ahead, seeking, core_z)
        s = (mode[i], latch_xy[i, 0], latch_xy[i, 1], latch_dir[i, 0], latch_dir[i, 1], z_commit[i], travelled[i])
        target = (px, py, max(core_z, zhere), True)
        for _ in range(4):
            m = s[0]
            if m == FREE:
                settled, out, s = _free(z, grid, drone, goal, lead, s)
            elif m == HOLD:
                settled, out, s = _hold(z, grid, drone, core_z, s)
            elif m == CROSS:
                settled, out, s = _cross(z, grid, drone, goal, crossing, s)
            elif m == BRAKE:
                settled, out, s = _brake(z, grid, drone, core_z, s)
            else:
                settled, out, s = _descend(z, grid, drone, core_z, band, s)
            if settled:
                target = out
                break
        mode[i], latch_xy[i, 0], latch_xy[i, 1], latch_dir[i, 0], latch_dir[i, 1], z_commit[i], travelled[i] = s
        out_x, out_y, out_z, stop_ff = target
        # feed-forward limits: none horizontally unless free, none vertically while raised
        tpos[i, 0] = out_x
        tpos[i, 1] = out_y
        if stop_ff:
            tvel[i, 0] = 0.0
            tvel[i, 1] = 0.0
        if out_z > core_z:
            tvel[i, 2] = 0.0
        tpos[i, 2] = out_z
        if out_z > altitude + band or pz > altitude + band or pz < altitude - band:
            obs[i] = False


EDGE_NEAR = 0.5      # m, a crossing this close to the map-bounds line stops pushing out of the map
STALL_RATE = 0.1     # m/s, a descent slower than this has stalled ...
STALL_TIME = 3.0     # s, ... and after this long the drone flies on instead
REST_SPEED = 0.1     # m/s, slower drones are read as at rest by the kernel (see `FlyOver.apply`)
HOLD_RADIUS = 0.5    # m, a drone seeking a fixed goal this close to it, ...
HOLD_SPEED = 0.5     # m/s, ... and this slow, is holding it


@numba.njit(cache=True)
def _at_rest(vel, rest, out):  # pragma: no cover - jitted
    """`vel` with the horizontal velocity of drones slower than `rest` zeroed."""
    for i in range(vel.shape[0]):
        out[i, 0] = vel[i, 0]
        out[i, 1] = vel[i, 1]
        out[i, 2] = vel[i, 2]
        if vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1] < rest * rest:
            out[i, 0] = 0.0
            out[i, 1] = 0.0


@numba.njit(cache=True)
def _crossing_in_map(pos, mode, latch_dir, lo_x, lo_y, hi_x, hi_y, near):  # pragma: no cover - jitted
    """A crossing latched toward the map edge, with the drone within `near` of the line the
    map bounds hold it to, keeps only its direction along the edge (and ends, through the
    kernel's own rule for a zero direction, when little of it is left): the bounds would
    otherwise hold it at the edge, crossing for ever at a crawl."""
    for i in range(pos.shape[0]):
        if mode[i] != CROSS:
            continue
        ex = latch_dir[i, 0]
        ey = latch_dir[i, 1]
        if (ex < 0.0 and pos[i, 0] < lo_x + near) or (ex > 0.0 and pos[i, 0] > hi_x - near):
            ex = 0.0
        if (ey < 0.0 and pos[i, 1] < lo_y + near) or (ey > 0.0 and pos[i, 1] > hi_y - near):
            ey = 0.0
        if ex == latch_dir[i, 0] and ey == latch_dir[i, 1]:
            continue
        norm = math.sqrt(ex * ex + ey * ey)
        if norm < 0.3:
            latch_dir[i, 0] = 0.0
            latch_dir[i, 1] = 0.0
        else:
            latch_dir[i, 0] = ex / norm
            latch_dir[i, 1] = ey / norm


@numba.njit(cache=True)
def _descent_watch(mode, vel, dt, stall, limit):  # pragma: no cover - jitted
    """A drone descending in place whose descent has stalled for `limit` s (the separation
    layer holds it above a drone climbing in place beneath it, which in turn may not climb
    under it: a deadlock) is made free, so it descends while flying on toward its target."""
    for i in range(mode.shape[0]):
        if mode[i] == DESCEND and abs(vel[i, 2]) < STALL_RATE:
            stall[i] += dt
            if stall[i] >= limit:
                mode[i] = FREE
                stall[i] = 0.0
        else:
            stall[i] = 0.0


@numba.njit(cache=True)
def _prepare(pos, vel, tpos, tvel, mode, latch_dir, stall, inside, dt, goal, goal_vel,
             vel_out):  # pragma: no cover - jitted
    """Everything before the kernel, in one call (the layer's cost is per call): the core's
    goal kept for `_classify`, slow drones at rest, crossings kept in the map, stalled
    descents freed."""
    for i in range(pos.shape[0]):
        for a in range(3):
            goal[i, a] = tpos[i, a]
            goal_vel[i, a] = tvel[i, a]
    _at_rest(vel, REST_SPEED, vel_out)
    _crossing_in_map(pos, mode, latch_dir, inside[0], inside[1], inside[2], inside[3], EDGE_NEAR)
    _descent_watch(mode, vel, dt, stall, STALL_TIME)


@numba.njit(cache=True)
def _classify(pos, vel, goal, goal_vel, tpos, state, ceiling, out):  # pragma: no cover - jitted
    """Each drone's flight mode (urbansim.protocols.MODES) from the kernel's state after a
    tick: the four non-free states as they are; a free drone seeking a fixed goal (no
    feed-forward) and resting on it is holding (over a roof when that needs it above the
    band); any other free drone above the band follows a raised path."""
    for i in range(pos.shape[0]):
        m = state[i]
        if m != FREE:
            out[i] = m
            continue
        high = tpos[i, 2] > ceiling or pos[i, 2] > ceiling
        seeking = abs(goal_vel[i, 0]) < 1e-6 and abs(goal_vel[i, 1]) < 1e-6
        if seeking:
            dx = goal[i, 0] - pos[i, 0]
            dy = goal[i, 1] - pos[i, 1]
            sp2 = vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1] + vel[i, 2] * vel[i, 2]
            if dx * dx + dy * dy < HOLD_RADIUS * HOLD_RADIUS and sp2 < HOLD_SPEED * HOLD_SPEED:
                out[i] = ROOF_MODE if high else HOLDING_MODE
                continue
        out[i] = RAISED_MODE if high else FREE_MODE


class FlyOver:
    """The online flyOverBuildings layer (see the module docstring).

    After each tick `mode` holds every drone's state (FREE, HOLD, CROSS, DESCEND, BRAKE),
    and the targets carry the drones' flight modes (`urbansim.protocols.MODES`).
    """

    def __init__(self, config: FlyoverConfig) -> None:
        self.config = config
        self.mode = np.zeros(0, dtype=np.int64)       # (n,) FREE, HOLD, CROSS or DESCEND
        self.latch_xy = np.zeros((0, 2))              # (n, 2) m, hold / descent point
        self.latch_dir = np.zeros((0, 2))             # (n, 2) unit direction of the crossing
        self.z_commit = np.zeros(0)                   # (n,) m, altitude the crossing keeps
        self.travelled = np.zeros(0)                  # (n,) m, crossed so far

    def reset(self, spec: MissionSpec, n_agents: int) -> None:
        self.spec = spec
        self.raster = required_altitude_raster(spec, self.config)
        # roof + clearance over the footprints themselves (no margin), same grid
        self.roofs = AltitudeRaster(spec.city, spec.altitude, spec.clearance, 0.0, RASTER_RES)
        self.clear = spec.stop_distance(spec.u_max) + 0.5
        self.mode = np.zeros(n_agents, dtype=np.int64)
        self.latch_xy = np.zeros((n_agents, 2))
        self.latch_dir = np.zeros((n_agents, 2))
        self.z_commit = np.zeros(n_agents)
        self.travelled = np.zeros(n_agents)
        self._goal = np.zeros((n_agents, 3))
        self._goal_vel = np.zeros((n_agents, 3))
        self._vel = np.zeros((n_agents, 3))
        self._stall = np.zeros(n_agents)
        self._inside = map_box(spec)   # the line MapBounds holds targets to

    def required_altitude(self, xy: np.ndarray) -> np.ndarray:
        return self.raster.lookup(xy)

    def apply(self, t: float, positions: np.ndarray, velocities: np.ndarray, targets: Targets) -> Targets:
        c = self.config
        s = self.spec
        r = self.raster
        if targets.velocity is None:
            targets.velocity = np.zeros_like(targets.position)
        if targets.mode is None:
            targets.mode = np.zeros(self.mode.shape, dtype=np.int64)
        # before the kernel (`_prepare`): a drone holding still has no momentum (the brake
        # state probes along the velocity's direction, and a hover's millimetre-per-second
        # drift pointing at a keep-out held drones braking for ever in map corners), and
        # crossings and stalled descents are kept from pinning drones; after it the modes
        _prepare(positions, velocities, targets.position, targets.velocity, self.mode, self.latch_dir, self._stall,
                 self._inside, s.tick, self._goal, self._goal_vel, self._vel)
        _flyover(positions, self._vel, targets.position, targets.velocity, targets.observing, r.z, r.res,
                 s.altitude, s.band, TOLERANCE, c.climb_lead, s.brake_accel, LATENCY,
                 STOP_MARGIN, SAMPLES, MAX_CROSS, self.clear, s.tick, self.mode, self.latch_xy, self.latch_dir, self.z_commit,
                 self.travelled)
        _classify(positions, velocities, self._goal, self._goal_vel, targets.position, self.mode,
                  s.above_band, targets.mode)
        return targets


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


def required_altitude_raster(spec: MissionSpec, config: FlyoverConfig) -> AltitudeRaster:
    """The z_req grid `FlyOver` uses for `config` in the mission `spec`."""
    return AltitudeRaster(spec.city, spec.altitude, spec.clearance, config.flyover_margin, RASTER_RES)


def lead_distance(spec: MissionSpec, speed: float) -> float:
    """How far ahead of a keep-out an offline path, flown at `speed`, must already be at
    altitude: its stop distance plus 0.5 m (the online layer then never has to hold it)."""
    return spec.stop_distance(speed) + 0.5


def flying_over(name: str, config: FlyoverConfig, core: Core) -> LayeredPlanner:
    """The pipeline of every planner that crosses tall buildings: `core`, then the standard
    layers with flyOverBuildings (left out when `config.flyover` is off)."""
    return LayeredPlanner(name, config, core, standard_layers(config, FlyOver(config) if config.flyover else None))
