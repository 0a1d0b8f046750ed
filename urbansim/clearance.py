"""Contact gating: leave out of MuJoCo's collision pass the drones that cannot touch anything
this tick.

Collision detection is about a third of a physics step, and most drones, most of the time,
are metres from every wall, the ground and each other. Once per tick, before its physics
steps, `ContactGate.update` finds the drones that provably cannot make contact during the
tick and switches their hulls out of collision (`geom_contype`/`conaffinity` and the body's
broadphase filter, `body_contype`/`conaffinity`); all others stay in. Since MuJoCo's
contacts need penetration (margin 0), a drone left out would have produced no contact
anyway: the flight, the contacts and every metric are bit-identical with the gate on or
off (tested), only cheaper. When no drone takes part, MuJoCo's whole collision pass is
switched off for the tick (`mjDSBL_CONTACT`), which also skips sorting the static building
bodies: on a large imported city that sort is most of a physics step.

"Provably" is a bound on how far a drone can move in one tick: its bounding sphere
(radius `sphere`, from the compiled hull) grows by the reach `(|v| + 2 |w|) T + a_max T^2 / 2
+ 5 cm`. `a_max` is the largest acceleration thrust and gravity can give, (k + 1) g for a
vehicle of thrust-to-weight k (3 g for the 2:1 quadrotor); the hull's drag is left out
because it only ever slows the drone relative to the air (it opposes the air-relative
velocity u = v - w face by face, so d|u|/dt <= a_max). In still air that bounds the speed
by |v| + a_max t. In a steady mean wind w, |u| <= |u_0| + a_max t gives
|v| <= |v_0| + 2 |w| + a_max t: the `2 |w|` term. Ground effect raises each rotor's thrust
by at most its held Cheeseman-Bennett factor (4/3 at half a rotor radius), so with it on
a_max becomes (4/3 k + 1) g; downwash only lowers thrust and the estimation noise changes
the commands, not what the rotors can give, so neither needs a term. Dryden turbulence is
Gaussian (no bound on its speed) and gusts arrive at random and add up, so with either on
no bound holds and the gate stays off: every drone stays in the collision pass every tick
(`ContactGate.active` is False), which is always exact.

A drone is clear when that grown sphere is off the ground, off every other drone's grown
sphere, and off every building: either horizontally further from every footprint than the
reach, or above every roof within `NEAR` metres. Both building tests read precomputed
rasters (`ClearanceField`), so a tick's test costs O(n^2) for the pairs plus O(n) lookups.
"""

from __future__ import annotations

import math

import mujoco
import numba
import numpy as np
import shapely

from urbansim.city import City
from urbansim.disturbance import GROUND_EFFECT_MIN_HEIGHT, DisturbanceSpec

G = 9.81
A_MAX = 3.0 * G      # m/s^2, bound on a 2:1 drone's acceleration in still air (2 g of thrust, gravity)
#: the largest Cheeseman-Bennett thrust ratio, held below GROUND_EFFECT_MIN_HEIGHT rotor radii
GROUND_EFFECT_MAX = 1.0 / (1.0 - (1.0 / (4.0 * GROUND_EFFECT_MIN_HEIGHT)) ** 2)
SLACK = 0.05         # m, added to every reach
NEAR = 3.0           # m, horizontal radius of the "above every roof nearby" raster
MAX_CELLS = 1_000_000


class ClearanceField:
    """Two rasters over the map, cell `res` m: the horizontal distance from each cell's
    centre to the nearest footprint (less the cell's half diagonal, so it bounds every point
    of the cell from below), and the tallest roof within `NEAR` m of any point of the cell."""

    def __init__(self, city: City, res: float = 0.5) -> None:
        l1, l2 = city.extent
        res = max(float(res), math.sqrt(l1 * l2 / MAX_CELLS))
        nx, ny = max(int(math.ceil(l1 / res)), 1), max(int(math.ceil(l2 / res)), 1)
        self.res = res
        half_diag = res * math.sqrt(0.5)
        xs = (np.arange(nx) + 0.5) * res
        ys = (np.arange(ny) + 0.5) * res
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        centres = shapely.points(gx.ravel(), gy.ravel())
        polygons = [b.polygon for b in city.buildings]
        if polygons:
            footprints = shapely.union_all(polygons)
            distance = shapely.distance(footprints, centres) - half_diag
            tree = shapely.STRtree(polygons)
            cell, building = tree.query(centres, predicate="dwithin", distance=NEAR + half_diag)
            tallest = np.zeros(len(centres))
            np.maximum.at(tallest, cell, np.array([b.height for b in city.buildings])[building])
        else:
            distance = np.full(len(centres), np.inf)
            tallest = np.zeros(len(centres))
        self.distance = np.ascontiguousarray(distance.reshape(nx, ny))   # m
        self.tallest = np.ascontiguousarray(tallest.reshape(nx, ny))     # m


def motion_bound(thrust_to_weight: float, disturbance: DisturbanceSpec | None = None) -> tuple[float, float] | None:
    """(a_max m/s^2, extra speed m/s) bounding a drone's motion over a tick in this air (see
    the module docstring), or None where no bound holds (turbulence or gusts on)."""
    d = disturbance if disturbance is not None else DisturbanceSpec()
    if d.turbulence != "none" or d.gusts:
        return None
    thrust = thrust_to_weight * (GROUND_EFFECT_MAX if d.ground_effect else 1.0)
    return (thrust + 1.0) * G, 2.0 * d.wind_speed


@numba.njit(cache=True)
def clear_of_contact(pos, vel, tick, sphere, distance, tallest, res, near, out,
                     a_max=A_MAX, extra_speed=0.0):  # pragma: no cover - jitted
    """out[i] = True where drone i cannot touch the ground, a building or another drone
    within the next `tick` seconds, accelerating at most `a_max` and moving at most
    `extra_speed` faster than its speed now plus a_max t (see the module docstring)."""
    n = pos.shape[0]
    nx, ny = distance.shape
    reach = np.empty(n)
    for i in range(n):
        speed = math.sqrt(vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2) + extra_speed
        reach[i] = sphere + speed * tick + 0.5 * a_max * tick * tick + SLACK
    for i in range(n):
        r = reach[i]
        ok = pos[i, 2] - r > 0.0 and math.isfinite(r)
        if ok:
            cx = int(pos[i, 0] / res) if pos[i, 0] > 0.0 else -1
            cy = int(pos[i, 1] / res) if pos[i, 1] > 0.0 else -1
            if 0 <= cx < nx and 0 <= cy < ny:
                ok = distance[cx, cy] > r or (r <= near and pos[i, 2] - r > tallest[cx, cy])
            else:
                ok = False   # off the map: not worth the bookkeeping
        out[i] = ok
    for i in range(n):
        for j in range(i + 1, n):
            dx = pos[i, 0] - pos[j, 0]
            dy = pos[i, 1] - pos[j, 1]
            dz = pos[i, 2] - pos[j, 2]
            if dx * dx + dy * dy + dz * dz <= (reach[i] + reach[j]) ** 2:
                out[i] = False
                out[j] = False


class ContactGate:
    """Switches drones out of the collision pass for a tick when they are clear of contact.

    `thrust_to_weight` and `disturbance` give the motion bound (`motion_bound`); where the
    air allows none, `active` is False and `update` leaves every drone in.
    """

    def __init__(self, model: mujoco.MjModel, city: City, body_ids: np.ndarray, geom_ids: np.ndarray,
                 tick: float, thrust_to_weight: float = 2.0, disturbance: DisturbanceSpec | None = None) -> None:
        bound = motion_bound(thrust_to_weight, disturbance)
        self.active = bound is not None
        self.a_max, self.extra_speed = bound if bound is not None else (math.inf, math.inf)
        self.model = model
        self.body_ids = np.asarray(body_ids)
        self.geom_ids = np.asarray(geom_ids)
        self.tick = float(tick)
        # the hull's bounding sphere about the body origin
        self.sphere = float(np.max(model.geom_rbound[self.geom_ids]
                                   + np.linalg.norm(model.geom_pos[self.geom_ids], axis=1)))
        self.field = ClearanceField(city)
        n = len(self.body_ids)
        self.clear = np.zeros(n, dtype=bool)
        self.enabled = np.ones(n, dtype=bool)   # drones that take part in contacts at all
        self._in = np.ones(n, dtype=bool)       # what the model holds now
        self._base_flags = int(model.opt.disableflags)
        self._off_flags = self._base_flags | int(mujoco.mjtDisableBit.mjDSBL_CONTACT)

    def release(self, mask: np.ndarray) -> None:
        """Drones in `mask` leave contacts for good (a parked drone); the model is updated."""
        self.enabled &= ~mask
        self._write(self.enabled & ~self.clear)

    def reset(self, contacts: bool) -> None:
        self.enabled[:] = contacts
        self.clear[:] = False
        self._in = ~self.enabled   # every drone written, whatever the model held before
        self._write(self.enabled.copy())

    def update(self, positions: np.ndarray, velocities: np.ndarray) -> None:
        if not self.active:
            return  # no bound in this air: every enabled drone stays in (clear stays all False)
        clear_of_contact(positions, velocities, self.tick, self.sphere, self.field.distance,
                         self.field.tallest, self.field.res, NEAR, self.clear, self.a_max, self.extra_speed)
        self._write(self.enabled & ~self.clear)

    def _write(self, collide: np.ndarray) -> None:
        self.model.opt.disableflags = self._base_flags if collide.any() else self._off_flags
        changed = collide != self._in
        if not changed.any():
            return
        value = collide[changed].astype(self.model.geom_contype.dtype)
        geoms = self.geom_ids[changed]
        bodies = self.body_ids[changed]
        self.model.geom_contype[geoms] = value
        self.model.geom_conaffinity[geoms] = value
        self.model.body_contype[bodies] = value
        self.model.body_conaffinity[bodies] = value
        self._in = collide.copy()
