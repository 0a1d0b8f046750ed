"""The separation layer: keeps the 1 m bodies apart, between every planner and the controller.

On by default (`separation=True` in every planner config), off with `separation=False`.
It sees the drones' actual positions and velocities and edits the horizontal part of the
targets the core method asked for, pair by pair (all pairs, O(n^2), in one compiled loop;
about 0.16 ms at n = 250):

* A pair is *close* when the drones are within `dz_band` (1.5 m) of each other vertically
  and their horizontal distance, now or `horizon` (1 s) ahead at their current relative
  velocity, is under `radius` (3 m by default). Its weight w rises linearly from 0 at
  `radius` to 1 at `contact` (1.6 m: the 1 m bodies' 1.41 m diagonal plus margin).
* Approach removal: the part of each drone's commanded motion (target - position, and
  its velocity feed-forward) that points at the other is removed, scaled by w, and the
  feed-forward also asks to brake whatever approach speed the drone is flying. A drone
  catching up from behind therefore stops behind the other; two drones meeting head on
  both stop, and each also gets a sideways nudge (both to their right) so they pass.
* Boxes: the bodies are 1 m boxes all held at one heading (`yaw`), which touch when
  both offsets along their axes are under 1 m. When the larger offset is under 2 m the
  same approach removal is applied along both box axes too (full weight at 1.25 m), so
  a pair passing diagonally, or squeezed side by side, cannot close on either axis.
* Repulsion: the targets of a pair closer than `radius` are pushed apart along the line
  between them, by `gain` (1.0) x the overlap, shared equally.

Stacked pairs (0.35 to 5 m apart vertically) whose columns come within 2 m of each
other within the horizon get vertical limits: the upper drone's target altitude is
raised to at least the lower one's altitude + 1.5 m, and the lower one may not climb.
If the lower one must climb where it may not (its way on needs more height, or it climbs
in place under the other), it steps sideways out of the upper one's column (to 2.5 m from it, away from it or else to either side, on
ground it is high enough for and inside the map box) and climbs there; where no such
step exists it waits where it is until the other has moved on. Without the step, a
drone waiting under another that waits for it to leave (a lawnmower drone descending
the vertical leg the lower one must climb) holds both until a schedule moves one on.

For the flyOverBuildings planners this layer runs after flyOverBuildings: a push that
would move a low drone's target into a keep-out makes it wait where it is instead. For
avoiding-ergodic the avoidance guard runs after this layer. Contacts are counted by the
simulation loop (`urbansim.sim.ContactMonitor`), not here.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from typing import Protocol

from planners.geometry import AltitudeRaster, raster_lookup
from urbansim.bounds import map_box
from urbansim.protocols import Targets
from urbansim.spec import MissionSpec


class KeepOut(Protocol):
    """A layer that knows where a drone may not be low: its required-altitude raster
    (with the keep-out margin) and the roofs' raster (without it)."""

    raster: AltitudeRaster
    roofs: AltitudeRaster

CONTACT = 1.6      # m, horizontal distance at which a pair gets full weight (> the 1.41 m body diagonal)
DZ_BAND = 1.5      # m, pairs further apart vertically are ignored
HORIZON = 1.0      # s, look-ahead for the predicted distance
GAIN = 1.0         # -, repulsion per metre of overlap
SIDE = 0.8         # -, sideways nudge for head-on pairs, per unit of approach
BOX_NEAR = 2.0     # m, box (Chebyshev) offset below which its axis is guarded as well
BOX_FULL = 1.25    # m, ... with full weight (1 m boxes touch at 1 m)
V_LEVEL = 0.35     # m, pairs closer than this vertically are at one level (no vertical limits)
V_RADIUS = 2.0     # m, stacked pairs whose columns are this close get vertical limits
V_GAP = 1.5        # m, vertical gap the upper drone of a stacked pair keeps
V_REACH = 5.0      # m, stacked pairs further apart vertically are ignored
V_STEP = 2.5       # m, column distance a blocked lower drone steps out to (> V_RADIUS)
IN_PLACE = 1.0     # m, a target this close horizontally asks for a climb in place
KEEP_OUT_TOLERANCE = 0.5  # m, as flyOverBuildings' tolerance


@numba.njit(cache=True)
def _drop_approach(mx, my, ex, ey, w, toward, extra):  # pragma: no cover - jitted
    """The change that removes w x the part of (mx, my) along `toward` x e (and asks for
    `extra` more in the opposite sense, to brake an approach already flown)."""
    a = toward * (mx * ex + my * ey) + extra
    if a <= 0.0 or w <= 0.0:
        return 0.0, 0.0
    return -toward * w * a * ex, -toward * w * a * ey


# The helpers the pair loop calls take and return numbers, not arrays: numba may
# reference-count an array handed to a helper on every call, which would dominate the loop.

@numba.njit(cache=True, inline="always")
def _closest_offset(dx, dy, rvx, rvy, horizon):  # pragma: no cover - jitted
    """A pair's horizontal offset (dx, dy) at its closest within `horizon` s, flying on at
    relative velocity (rvx, rvy); the offset now if they are not closing."""
    rv2 = rvx * rvx + rvy * rvy
    s = 0.0
    if rv2 > 1e-12:
        s = min(max(-(dx * rvx + dy * rvy) / rv2, 0.0), horizon)
    return dx + s * rvx, dy + s * rvy


@numba.njit(cache=True, inline="always")
def _stacked(dx, dy, dz, rvx, rvy, stack):  # pragma: no cover - jitted
    """Whether a pair is stacked (v_level < |dz| < v_reach) with columns that come within
    v_radius of each other within the horizon, so that it gets vertical limits. `stack`
    is (v_level, v_radius, v_gap, v_reach, horizon)."""
    v_level, v_radius, v_gap, v_reach, horizon = stack
    if not (v_level < abs(dz) < v_reach):
        return False
    ox, oy = _closest_offset(dx, dy, rvx, rvy, horizon)
    return math.sqrt(ox * ox + oy * oy) < v_radius


@numba.njit(cache=True, inline="always")
def _pair_weight(dx, dy, d, rvx, rvy, radius, contact, horizon):  # pragma: no cover - jitted
    """The pair search: whether a pair at one level is close, and how close. Returns its
    weight w, rising linearly from 0 at `radius` to 1 at `contact` on the closest
    horizontal distance now or within the horizon, or -1 when that distance is at least
    `radius` (the pair is left alone)."""
    dpred = d
    if rvx * rvx + rvy * rvy > 1e-12:
        px, py = _closest_offset(dx, dy, rvx, rvy, horizon)
        dpred = math.sqrt(px * px + py * py)
    if dpred >= radius:
        return -1.0
    w = (radius - dpred) / (radius - contact)
    return min(max(w, 0.0), 1.0)


@numba.njit(cache=True, inline="always")
def _pair_direction(i, j, dx, dy, d):  # pragma: no cover - jitted
    """The unit vector e from drone j to drone i; coincident drones split along a
    direction fixed by their indices."""
    if d > 1e-9:
        return dx / d, dy / d
    ang = 2.399963 * (i + 1) + 0.7 * j
    return math.cos(ang), math.sin(ang)


@numba.njit(cache=True, inline="always")
def _head_on(ai, aj, w, side):  # pragma: no cover - jitted
    """Whether a pair is head on (both commanded motions close on the other, by ai and
    aj), and the sideways nudge each then gets to its right: side x w x the smaller."""
    if ai > 0.0 and aj > 0.0:
        return True, side * w * min(ai, aj)
    return False, 0.0


@numba.njit(cache=True, inline="always")
def _box_axes(dx, dy, box):  # pragma: no cover - jitted
    """The two box axes of a pair, pointing from j to i, and their weight: 0 while the
    box (Chebyshev) offset in the common body frame is at least box_near, 1 from box_full
    in. Returns (a1x, a1y, a2x, a2y, wc); `box` is (box_near, box_full, cos yaw, sin yaw)."""
    box_near, box_full, cyaw, syaw = box
    wc = 0.0
    sgx = 1.0
    sgy = 1.0
    bx = dx * cyaw + dy * syaw     # offset in the common body frame
    by = -dx * syaw + dy * cyaw
    dcheb = max(abs(bx), abs(by))
    if dcheb < box_near:
        wc = min(max((box_near - dcheb) / (box_near - box_full), 0.0), 1.0)
        sgx = 1.0 if bx >= 0.0 else -1.0
        sgy = 1.0 if by >= 0.0 else -1.0
    return sgx * cyaw, sgx * syaw, -sgy * syaw, sgy * cyaw, wc


@numba.njit(cache=True, inline="always")
def _without_approach(ux, uy, vx, vy, brake, toward, axes):  # pragma: no cover - jitted
    """The change to one drone's commanded motion (ux, uy) that removes, axis by axis (the
    pair line e, then the two box axes), the weighted part closing on the other drone,
    which lies `toward` (-1 or +1) along them; with `brake` it also asks to brake the
    approach its velocity (vx, vy) flies along each. `axes` is (ex, ey, w, a1x, a1y, a2x,
    a2y, wc)."""
    ex, ey, w, a1x, a1y, a2x, a2y, wc = axes
    tx = 0.0
    ty = 0.0
    for ax in range(3):
        if ax == 0:
            fx, fy, wt = ex, ey, w
        elif ax == 1:
            fx, fy, wt = a1x, a1y, wc
        else:
            fx, fy, wt = a2x, a2y, wc
        extra = 0.0
        if brake:
            extra = max(toward * (vx * fx + vy * fy), 0.0)
        qx, qy = _drop_approach(ux + tx, uy + ty, fx, fy, wt, toward, extra)
        tx += qx
        ty += qy
    return tx, ty


@numba.njit(cache=True)
def _step_aside(pos_x, pos_y, z_max, sx, sy, map_bounds, zgrid, res):  # pragma: no cover - jitted
    """Where a blocked lower drone at (pos_x, pos_y) that may fly no higher than z_max
    steps out of the column above it: the offset (sx, sy) away from the other, else that
    offset turned to either side, whichever first ends inside the map box on ground whose
    required altitude is at most z_max all the way (checked at the middle and the end).
    Returns (ok, x, y)."""
    for turn in range(3):
        if turn == 0:
            ox, oy = sx, sy
        elif turn == 1:
            ox, oy = -sy, sx
        else:
            ox, oy = sy, -sx
        x = pos_x + ox
        y = pos_y + oy
        if not (map_bounds[0] <= x <= map_bounds[2] and map_bounds[1] <= y <= map_bounds[3]):
            continue
        if (raster_lookup(zgrid, res, x, y) > z_max
                or raster_lookup(zgrid, res, pos_x + 0.5 * ox, pos_y + 0.5 * oy) > z_max):
            continue
        return True, x, y
    return False, pos_x, pos_y


@numba.njit(cache=True)
def _apply_changes(pos, tpos, tvel, dm, dv, floor, ceiling, step, map_bounds, zgrid, roofgrid, res, tol):  # pragma: no cover - jitted
    """Applies the summed changes and the vertical limits to every drone's targets, with
    the keep-out checks: a push that would send a drone too low for it into a keep-out
    makes it wait where it is, a target moved over a keep-out keeps its required height,
    and a drone whose way on needs more height than its ceiling waits where it is."""
    for i in range(pos.shape[0]):
        nx_ = tpos[i, 0] + dm[i, 0]
        ny_ = tpos[i, 1] + dm[i, 1]
        z_new = raster_lookup(zgrid, res, nx_, ny_)
        if z_new - tol > pos[i, 2] and z_new > raster_lookup(zgrid, res, tpos[i, 0], tpos[i, 1]):
            # the push would send a low drone into a keep-out: it waits where it is instead
            nx_ = pos[i, 0]
            ny_ = pos[i, 1]
            z_new = raster_lookup(zgrid, res, nx_, ny_)
        tpos[i, 0] = nx_
        tpos[i, 1] = ny_
        if z_new > tpos[i, 2]:   # a target moved over a keep-out keeps its required height
            tpos[i, 2] = z_new
        tvel[i, 0] += dv[i, 0]
        tvel[i, 1] += dv[i, 1]
        if tpos[i, 2] < floor[i]:
            tpos[i, 2] = floor[i]
            tvel[i, 2] = max(tvel[i, 2], 0.0)
        if tpos[i, 2] > ceiling[i]:
            blocked = ceiling[i] < raster_lookup(zgrid, res, tpos[i, 0], tpos[i, 1])
            in_place = (tpos[i, 0] - pos[i, 0]) ** 2 + (tpos[i, 1] - pos[i, 1]) ** 2 < IN_PLACE ** 2
            moved = False
            if (blocked or in_place) and step[i, 0] * step[i, 0] + step[i, 1] * step[i, 1] > 1e-6:
                # it must climb where it may not: step out of the column above it
                moved, sx, sy = _step_aside(pos[i, 0], pos[i, 1], ceiling[i], step[i, 0], step[i, 1],
                                            map_bounds, zgrid, res)
                if moved:
                    tpos[i, 0] = sx
                    tpos[i, 1] = sy
                    tvel[i, 0] = 0.0
                    tvel[i, 1] = 0.0
                    tpos[i, 2] = ceiling[i]
            if not moved and blocked:
                # its way on needs the height it may not climb to yet, and there is no room
                # to step aside: wait where it is
                tpos[i, 0] = pos[i, 0]
                tpos[i, 1] = pos[i, 1]
                tvel[i, 0] = 0.0
                tvel[i, 1] = 0.0
                # (over a roof, never below roof + clearance: it is there already, near enough)
                tpos[i, 2] = max(ceiling[i], raster_lookup(roofgrid, res, pos[i, 0], pos[i, 1]))
            elif not moved:
                tpos[i, 2] = ceiling[i]
            tvel[i, 2] = min(tvel[i, 2], 0.0)


@numba.njit(cache=True)
def _separate(pos, vel, tpos, tvel, radius, contact, dz_band, horizon, gain, side, box_near, box_full,
              cyaw, syaw, v_level, v_radius, v_gap, v_reach, v_step, map_bounds,
              zgrid, roofgrid, res, tol, dm, dv, floor, ceiling, step):  # pragma: no cover - jitted
    """The layer for the whole team: what every pair asks of its two drones is summed
    into dm (targets) and dv (feed-forward), its vertical limits into floor / ceiling;
    then all of it is applied (`_apply_changes`)."""
    n = pos.shape[0]
    dm[:n] = 0.0
    dv[:n] = 0.0
    step[:n] = 0.0
    floor[:n] = -np.inf
    ceiling[:n] = np.inf
    box = (box_near, box_full, cyaw, syaw)
    stack = (v_level, v_radius, v_gap, v_reach, horizon)
    for i in range(n):
        mix = tpos[i, 0] - pos[i, 0]
        miy = tpos[i, 1] - pos[i, 1]
        for j in range(i + 1, n):
            dz = pos[i, 2] - pos[j, 2]
            dx = pos[i, 0] - pos[j, 0]
            dy = pos[i, 1] - pos[j, 1]
            d = math.sqrt(dx * dx + dy * dy)
            rvx = vel[i, 0] - vel[j, 0]
            rvy = vel[i, 1] - vel[j, 1]
            if _stacked(dx, dy, dz, rvx, rvy, stack):
                # the upper one may not descend below the lower + v_gap, the lower one may
                # not climb (at or below where it is, less the overshoot of a climb under way)
                up = i if dz > 0.0 else j
                lo = j if dz > 0.0 else i
                floor[up] = max(floor[up], pos[lo, 2] + v_gap)
                ceiling[lo] = min(ceiling[lo], pos[lo, 2] - 0.3 * max(vel[lo, 2], 0.0))
                # the step out of the upper one's column, if the lower one must climb
                sx, sy = _pair_direction(lo, up, pos[lo, 0] - pos[up, 0], pos[lo, 1] - pos[up, 1], d)
                reach = max(v_step - d, 0.0)
                step[lo, 0] += reach * sx
                step[lo, 1] += reach * sy
            if abs(dz) >= dz_band:
                continue
            w = _pair_weight(dx, dy, d, rvx, rvy, radius, contact, horizon)
            if w < 0.0:
                continue
            ex, ey = _pair_direction(i, j, dx, dy, d)
            mjx = tpos[j, 0] - pos[j, 0]
            mjy = tpos[j, 1] - pos[j, 1]
            head_on, nudge = _head_on(-(mix * ex + miy * ey), mjx * ex + mjy * ey, w, side)
            if head_on:   # both keep right
                dm[i, 0] -= nudge * ey   # right of i's heading -e
                dm[i, 1] += nudge * ex
                dm[j, 0] += nudge * ey   # right of j's heading +e
                dm[j, 1] -= nudge * ex
            a1x, a1y, a2x, a2y, wc = _box_axes(dx, dy, box)
            axes = (ex, ey, w, a1x, a1y, a2x, a2y, wc)
            # approach removal: i moves toward j along -e (and -a1, -a2), j toward i along +e
            for who in range(2):
                k = i if who == 0 else j
                toward = -1.0 if who == 0 else 1.0
                qx, qy = _without_approach(tpos[k, 0] - pos[k, 0], tpos[k, 1] - pos[k, 1], 0.0, 0.0, False,
                                           toward, axes)
                dm[k, 0] += qx
                dm[k, 1] += qy
                qx, qy = _without_approach(tvel[k, 0], tvel[k, 1], vel[k, 0], vel[k, 1], True, toward, axes)
                dv[k, 0] += qx
                dv[k, 1] += qy
            if d < radius:   # repulsion, shared equally
                push = 0.5 * gain * (radius - d)
                dm[i, 0] += push * ex
                dm[i, 1] += push * ey
                dm[j, 0] -= push * ex
                dm[j, 1] -= push * ey
    _apply_changes(pos, tpos, tvel, dm, dv, floor, ceiling, step, map_bounds, zgrid, roofgrid, res, tol)


class Separation:
    """The separation layer (see the module docstring).

    `keep_out`, if given, is the flyOverBuildings layer that runs before this one: a push
    that would move a drone's target into a keep-out the drone is too low for makes it wait
    where it is instead.
    """

    def __init__(self, radius: float = 3.0, contact: float = CONTACT, dz_band: float = DZ_BAND,
                 horizon: float = HORIZON, gain: float = GAIN, side: float = SIDE,
                 keep_out: KeepOut | None = None, yaw: float = 0.0) -> None:
        self.keep_out = keep_out
        self.yaw = float(yaw)   # rad, the heading every drone holds (box axes)
        self._open = np.full((1, 1), -np.inf)
        self.radius = float(radius)
        self.contact = min(float(contact), 0.9 * self.radius)
        self.dz_band = float(dz_band)
        self.horizon = float(horizon)
        self.gain = float(gain)
        self.side = float(side)
        self._dm = np.zeros((0, 2))
        self._dv = np.zeros((0, 2))
        self._step = np.zeros((0, 2))
        self._box = np.array([-np.inf, -np.inf, np.inf, np.inf])
        self.floor = np.zeros(0)     # (n,) m, lowest altitude target allowed this tick
        self.ceiling = np.zeros(0)   # (n,) m, highest altitude target allowed this tick

    def reset(self, spec: MissionSpec, n_agents: int) -> None:
        self._dm = np.zeros((n_agents, 2))
        self._dv = np.zeros((n_agents, 2))
        self._step = np.zeros((n_agents, 2))
        self._box = map_box(spec)
        self.floor = np.full(n_agents, -np.inf)
        self.ceiling = np.full(n_agents, np.inf)

    def apply(self, t: float, positions: np.ndarray, velocities: np.ndarray, targets: Targets) -> Targets:
        if self.keep_out is not None:
            raster = self.keep_out.raster
            zgrid, roofgrid, res = raster.z, self.keep_out.roofs.z, raster.res
        else:
            zgrid, roofgrid, res = self._open, self._open, 1.0
        _separate(positions, velocities, targets.position, targets.velocity, self.radius, self.contact,
                  self.dz_band, self.horizon, self.gain, self.side, BOX_NEAR, BOX_FULL,
                  math.cos(self.yaw), math.sin(self.yaw), V_LEVEL, V_RADIUS, V_GAP, V_REACH, V_STEP, self._box,
                  zgrid, roofgrid, res, KEEP_OUT_TOLERANCE, self._dm, self._dv, self.floor, self.ceiling, self._step)
        return targets
