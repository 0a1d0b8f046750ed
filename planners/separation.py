"""The separation layer: keeps the 1 m bodies apart, between every planner and the controller.

On by default (`separation=True` in every planner config), off with `separation=False`.
It sees the drones' actual positions and velocities and edits the horizontal part of the
targets the core method asked for, pair by pair (all pairs, O(n^2), in one compiled loop;
about 0.1 ms at n = 250):

* A pair is *close* when the drones are within `dz_band` (1.5 m) of each other vertically
  and their horizontal distance, now or `horizon` (1 s) ahead at their current relative
  velocity, is under `radius` (3 m by default). Its weight w rises linearly from 0 at
  `radius` to 1 at `contact` (1.3 m, the 1 m bodies plus margin).
* Approach removal: the part of each drone's commanded motion (target - position, and
  its velocity feed-forward) that points at the other is removed, scaled by w. A drone
  catching up from behind therefore stops behind the other; two drones meeting head on
  both stop, and each also gets a sideways nudge (both to their right) so they pass.
* Repulsion: the targets of a pair closer than `radius` are pushed apart along the line
  between them, by `gain` (0.6) x the overlap, shared equally.

Stacked pairs (0.35 to 5 m apart vertically) whose columns are
within 2 m of each other, now or `horizon` ahead, get vertical limits instead: the upper
drone's target altitude is raised to at least the lower one's altitude + 1.5 m, and the
lower one gets a ceiling at its current altitude (it may not climb into the other).
flyOverBuildings, which runs after this layer, honours the ceiling (a drone that must
climb over a building waits, held, until the one above has moved on). Contacts are counted by the simulation loop
(`urbansim.sim.ContactMonitor`), not here.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from planners.base import raster_lookup
from urbansim.city import City
from urbansim.protocols import Targets

CONTACT = 1.3      # m, horizontal distance at which a pair gets full weight
DZ_BAND = 1.5      # m, pairs further apart vertically are ignored
HORIZON = 1.0      # s, look-ahead for the predicted distance
GAIN = 0.6         # -, repulsion per metre of overlap
SIDE = 0.5         # -, sideways nudge for head-on pairs, per unit of approach
V_LEVEL = 0.35     # m, pairs closer than this vertically are at one level (no vertical limits)
V_RADIUS = 2.0     # m, stacked pairs whose columns are this close get vertical limits
V_GAP = 1.5        # m, vertical gap the upper drone of a stacked pair keeps
V_REACH = 5.0      # m, stacked pairs further apart vertically are ignored
KEEP_OUT_TOLERANCE = 0.5  # m, as flyOverBuildings' tolerance


@numba.njit(cache=True)
def _separate(pos, vel, tpos, tvel, radius, contact, dz_band, horizon, gain, side, v_level, v_radius, v_gap, v_reach,
              zgrid, res, tol, dm, dv, floor, ceiling):  # pragma: no cover - jitted
    n = pos.shape[0]
    for i in range(n):
        dm[i, 0] = 0.0
        dm[i, 1] = 0.0
        dv[i, 0] = 0.0
        dv[i, 1] = 0.0
        floor[i] = -np.inf
        ceiling[i] = np.inf
    for i in range(n):
        mix = tpos[i, 0] - pos[i, 0]
        miy = tpos[i, 1] - pos[i, 1]
        for j in range(i + 1, n):
            dz = pos[i, 2] - pos[j, 2]
            dx = pos[i, 0] - pos[j, 0]
            dy = pos[i, 1] - pos[j, 1]
            d = math.sqrt(dx * dx + dy * dy)
            adz = abs(dz)
            if v_level < adz < v_reach:
                # stacked: while their columns are close, the upper one may not descend
                # below the lower + v_gap and the lower one may not climb
                rvx = vel[i, 0] - vel[j, 0]
                rvy = vel[i, 1] - vel[j, 1]
                ex_ = dx + horizon * rvx
                ey_ = dy + horizon * rvy
                if min(d, math.sqrt(ex_ * ex_ + ey_ * ey_)) < v_radius:
                    up = i if dz > 0.0 else j
                    lo = j if dz > 0.0 else i
                    floor[up] = max(floor[up], pos[lo, 2] + v_gap)
                    # at or below where it is now, less the overshoot of a climb under way
                    ceiling[lo] = min(ceiling[lo], pos[lo, 2] - 0.3 * max(vel[lo, 2], 0.0))
            if adz >= dz_band:
                continue
            rvx = vel[i, 0] - vel[j, 0]
            rvy = vel[i, 1] - vel[j, 1]
            # closest distance within the horizon at the current relative velocity
            rv2 = rvx * rvx + rvy * rvy
            dpred = d
            if rv2 > 1e-12:
                s = -(dx * rvx + dy * rvy) / rv2
                s = min(max(s, 0.0), horizon)
                px = dx + s * rvx
                py = dy + s * rvy
                dpred = math.sqrt(px * px + py * py)
            if dpred >= radius:
                continue
            if d > 1e-9:
                ex = dx / d
                ey = dy / d
            else:  # coincident: split along a direction fixed by the indices
                ang = 2.399963 * (i + 1) + 0.7 * j
                ex = math.cos(ang)
                ey = math.sin(ang)
            w = (radius - dpred) / (radius - contact)
            w = min(max(w, 0.0), 1.0)
            mjx = tpos[j, 0] - pos[j, 0]
            mjy = tpos[j, 1] - pos[j, 1]
            # approach components: i moves along -e toward j, j along +e toward i
            ai = -(mix * ex + miy * ey)
            aj = mjx * ex + mjy * ey
            if ai > 0.0:
                dm[i, 0] += w * ai * ex
                dm[i, 1] += w * ai * ey
            if aj > 0.0:
                dm[j, 0] -= w * aj * ex
                dm[j, 1] -= w * aj * ey
            if ai > 0.0 and aj > 0.0:  # head on: both keep right
                k = side * w * min(ai, aj)
                dm[i, 0] -= k * ey   # right of i's heading -e
                dm[i, 1] += k * ex
                dm[j, 0] += k * ey   # right of j's heading +e
                dm[j, 1] -= k * ex
            bi = -(tvel[i, 0] * ex + tvel[i, 1] * ey)
            bj = tvel[j, 0] * ex + tvel[j, 1] * ey
            if bi > 0.0:
                dv[i, 0] += w * bi * ex
                dv[i, 1] += w * bi * ey
            if bj > 0.0:
                dv[j, 0] -= w * bj * ex
                dv[j, 1] -= w * bj * ey
            if d < radius:
                push = 0.5 * gain * (radius - d)
                dm[i, 0] += push * ex
                dm[i, 1] += push * ey
                dm[j, 0] -= push * ex
                dm[j, 1] -= push * ey
    for i in range(n):
        nx_ = tpos[i, 0] + dm[i, 0]
        ny_ = tpos[i, 1] + dm[i, 1]
        z_new = raster_lookup(zgrid, res, nx_, ny_)
        # a push that would send a low drone into a keep-out is dropped
        if not (z_new - tol > pos[i, 2] and z_new > raster_lookup(zgrid, res, tpos[i, 0], tpos[i, 1])):
            tpos[i, 0] = nx_
            tpos[i, 1] = ny_
            tvel[i, 0] += dv[i, 0]
            tvel[i, 1] += dv[i, 1]
        if tpos[i, 2] < floor[i]:
            tpos[i, 2] = floor[i]
            tvel[i, 2] = max(tvel[i, 2], 0.0)
        if tpos[i, 2] > ceiling[i]:
            tpos[i, 2] = ceiling[i]
            tvel[i, 2] = min(tvel[i, 2], 0.0)


class Separation:
    """The separation layer (see the module docstring).

    `keep_out`, if given, is the flyOverBuildings layer that runs before this one: a push
    that would move a drone's target into a keep-out the drone is too low for is dropped.
    """

    def __init__(self, radius: float = 3.0, contact: float = CONTACT, dz_band: float = DZ_BAND,
                 horizon: float = HORIZON, gain: float = GAIN, side: float = SIDE, keep_out=None) -> None:
        self.keep_out = keep_out
        self._open = np.full((1, 1), -np.inf)
        self.radius = float(radius)
        self.contact = min(float(contact), 0.9 * self.radius)
        self.dz_band = float(dz_band)
        self.horizon = float(horizon)
        self.gain = float(gain)
        self.side = float(side)
        self._dm = np.zeros((0, 2))
        self._dv = np.zeros((0, 2))
        self.floor = np.zeros(0)     # (n,) m, lowest altitude target allowed this tick
        self.ceiling = np.zeros(0)   # (n,) m, highest altitude target allowed this tick

    def reset(self, city: City, n_agents: int) -> None:
        self._dm = np.zeros((n_agents, 2))
        self._dv = np.zeros((n_agents, 2))
        self.floor = np.full(n_agents, -np.inf)
        self.ceiling = np.full(n_agents, np.inf)

    def apply(self, t: float, positions: np.ndarray, velocities: np.ndarray, targets: Targets) -> Targets:
        raster = getattr(self.keep_out, "raster", None)
        zgrid, res = (raster.z, raster.res) if raster is not None else (self._open, 1.0)
        _separate(positions, velocities, targets.position, targets.velocity, self.radius, self.contact,
                  self.dz_band, self.horizon, self.gain, self.side, V_LEVEL, V_RADIUS, V_GAP, V_REACH, zgrid, res, KEEP_OUT_TOLERANCE, self._dm, self._dv,
                  self.floor, self.ceiling)
        return targets
