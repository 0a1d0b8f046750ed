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
(radius `sphere`, from the compiled hull) grows by the reach `|v| T + a_max T^2 / 2 + 5 cm`
plus what the wind adds (below). `a_max` is the largest acceleration thrust and gravity can give, (k + 1) g for a
vehicle of thrust-to-weight k (3 g for the 2:1 quadrotor); the hull's drag is left out
because it only ever slows the drone relative to the air (it opposes the air-relative
velocity u = v - w face by face, so d|u|/dt <= a_max). In still air that bounds the speed
by |v| + a_max t. In wind the drag pushes: it opposes u = v - w, the velocity relative to
the air, so between changes of the wind |u| still grows at most at a_max, and when the wind
changes (turbulence and gusts do, once a frame: `urbansim.disturbance`) u jumps by the
wind's change. By time s, then, |u| <= |u_0| + J + a_max s, J the summed |jumps| over the
tick, and three bounds hold; each drone takes the smallest:
  * the wind's: |v| <= |u| + |w| <= |v_0| + |w_0| + max|w| + J + a_max t, an extra speed
    E = |w_0| + max|w| + J (2 |w| in a steady wind);
  * the drag's: the drag's acceleration at time s is at most k (c + a_max s)^2, c = |u_0| + J
    (k the largest face drag constant over the mass: |F|^2 = sum_i (c_i u_i^2)^2 <=
    (max c_i)^2 |u|^4), so it adds at most the integral of (T - s) k (c + a_max s)^2 over
    the tick: k (c^2 T^2 / 2 + c a_max T^3 / 3 + a_max^2 T^4 / 12);
  * the ground speed's: the drag can speed a drone up only while it is slower than the air
    about it. In the body frame, with b = R^T u the air-relative and w_b the wind's
    components, the drag's power per mass is v.F/m = -sum_i k_i |b_i| b_i (b_i + w_b,i) <=
    sum_i k_i b_i^2 (|w_b,i| - |b_i|) <= (4/27) k sum_i |w_b,i|^3 <= (4/27) k W^3, W = max|w|
    over the tick (x^2 (c - x) peaks at x = 2c / 3). So wherever |v| >= W, d|v|/dt <= a_max
    + (4/27) k W^2, and |v| never crosses max(|v_0|, W) + (a_max + (4/27) k W^2) t: it adds
    max(0, W - |v_0|) T + (2/27) k W^2 T^2, nothing but a few mm for a drone flying faster
    than the wind, which is most of them.
Dryden turbulence is Gaussian and gusts arrive at random, so no constant bounds their wind;
but each tick's wind is a function of the noise block already drawn, and the rotor bank reads
it ahead without changing anything (`RotorBank.wind_ahead`). A tick that runs past the drawn
block keeps every drone in, which is always exact. Ground effect raises each rotor's thrust
by at most its held Cheeseman-Bennett factor (4/3 at half a rotor radius), so with it on
a_max becomes (4/3 k + 1) g; downwash only lowers thrust and the estimation noise changes
the commands, not what the rotors can give, so neither needs a term.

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


def max_acceleration(thrust_to_weight: float, disturbance: DisturbanceSpec | None = None) -> float:
    """m/s^2: the most thrust and gravity can accelerate a drone in this air (ground effect's
    held factor included; see the module docstring)."""
    d = disturbance if disturbance is not None else DisturbanceSpec()
    thrust = thrust_to_weight * (GROUND_EFFECT_MAX if d.ground_effect else 1.0)
    return (thrust + 1.0) * G


@numba.njit(cache=True)
def clear_of_contact(pos, vel, tick, sphere, distance, tallest, res, near, out,
                     a_max, wind, drag_per_mass, reach):  # pragma: no cover - jitted
    """out[i] = True where drone i cannot touch the ground, a building or another drone
    within the next `tick` seconds, accelerating at most `a_max` (m/s^2) in the wind
    `wind[i]` = (w_0 x y z, extra speed E, summed jumps J, largest speed W)
    (`RotorBank.wind_ahead`) with a drag of at most `drag_per_mass` |u|^2 (see the module
    docstring). reach[i]: the radius about drone i's origin its hull stays within over the tick."""
    n = pos.shape[0]
    nx, ny = distance.shape
    for i in range(n):
        speed = math.sqrt(vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2)
        c = math.sqrt((vel[i, 0] - wind[i, 0]) ** 2 + (vel[i, 1] - wind[i, 1]) ** 2
                      + (vel[i, 2] - wind[i, 2]) ** 2) + wind[i, 4]
        by_drag = drag_per_mass * tick * tick * (0.5 * c * c + c * a_max * tick / 3.0
                                                 + (a_max * tick) ** 2 / 12.0)
        pushed = min(wind[i, 3] * tick, by_drag)
        largest = wind[i, 5]
        if largest > 0.0:   # (in still air the term is 0, also where drag_per_mass is inf)
            by_speed = (max(0.0, largest - speed) * tick
                        + 2.0 / 27.0 * drag_per_mass * largest * largest * tick * tick)
            pushed = min(pushed, by_speed)
        reach[i] = sphere + speed * tick + 0.5 * a_max * tick * tick + pushed + SLACK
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


@numba.njit(cache=True)
def bodies_within_reach(pos, reach, collide, lo, hi, out):  # pragma: no cover - jitted
    """out[b] = True where static body b's box [lo[b], hi[b]] comes within reach[i] of a
    drone i in `collide`: the bodies a drone of the tick's collision pass may touch."""
    out[:] = False
    for i in range(pos.shape[0]):
        if not collide[i]:
            continue
        r = reach[i]
        if not math.isfinite(r):
            out[:] = True
            return
        for b in range(lo.shape[0]):
            if not out[b] and _box_distance2(pos, i, lo, hi, b) <= r * r:
                out[b] = True


@numba.njit(cache=True, inline="always")
def _box_distance2(pos, i, lo, hi, b):  # pragma: no cover - jitted
    """Squared distance from point pos[i] to the box [lo[b], hi[b]] (0 inside it)."""
    d2 = 0.0
    for k in range(3):
        x = pos[i, k]
        d = lo[b, k] - x if x < lo[b, k] else (x - hi[b, k] if x > hi[b, k] else 0.0)
        d2 += d * d
    return d2


@numba.njit(cache=True)
def pairs_within_reach(pos, reach, collide, lo, hi):  # pragma: no cover - jitted
    """How many geom pairs of drones and buildings can touch this tick: for each drone i in
    `collide`, the other drones in it within reach[i] + reach[j], and the static geoms whose
    box [lo[g], hi[g]] comes within reach[i] of it (all of them where the reach is unbounded)."""
    total = 0
    for i in range(pos.shape[0]):
        if not collide[i]:
            continue
        r = reach[i]
        for j in range(i + 1, pos.shape[0]):
            if collide[j]:
                d2 = (pos[i, 0] - pos[j, 0]) ** 2 + (pos[i, 1] - pos[j, 1]) ** 2 + (pos[i, 2] - pos[j, 2]) ** 2
                if not d2 > (r + reach[j]) ** 2:   # within reach, or a reach that is unbounded
                    total += 1
        if not math.isfinite(r):
            total += lo.shape[0]
            continue
        for g in range(lo.shape[0]):
            if _box_distance2(pos, i, lo, hi, g) <= r * r:
                total += 1
    return total


def static_geom_boxes(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The colliding geoms of the bodies welded to the world, the world's own (the infinite
    ground plane) left out, and each one's world-frame box (lo, hi, m) grown by its margin."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    colliding = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    body = model.geom_bodyid
    static = colliding & (model.body_weldid[body] == 0) & (body > 0) & (model.body_mocapid[body] < 0)
    geoms = np.flatnonzero(static)
    rot = data.geom_xmat[geoms].reshape(-1, 3, 3)
    centre = data.geom_xpos[geoms] + np.einsum("gij,gj->gi", rot, model.geom_aabb[geoms, :3])
    half = np.einsum("gij,gj->gi", np.abs(rot), model.geom_aabb[geoms, 3:]) + model.geom_margin[geoms, None]
    return geoms, centre - half, centre + half


def static_body_boxes(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The bodies welded to the world (other than the world itself and mocap bodies, which
    move) that take part in collisions, and each one's world-frame box (lo, hi, m) over its
    colliding geoms, grown by their margins."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    colliding = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    static = np.flatnonzero((model.body_weldid == 0) & (np.arange(model.nbody) > 0) & (model.body_mocapid < 0)
                            & ((model.body_contype != 0) | (model.body_conaffinity != 0)))
    lo = np.full((len(static), 3), np.inf)
    hi = np.full((len(static), 3), -np.inf)
    index = {int(b): k for k, b in enumerate(static)}
    for g in np.flatnonzero(colliding):
        k = index.get(int(model.geom_bodyid[g]))
        if k is None:
            continue
        rot = data.geom_xmat[g].reshape(3, 3)
        centre = data.geom_xpos[g] + rot @ model.geom_aabb[g, :3]
        half = np.abs(rot) @ model.geom_aabb[g, 3:] + model.geom_margin[g]
        lo[k] = np.minimum(lo[k], centre - half)
        hi[k] = np.maximum(hi[k], centre + half)
    return static, lo, hi


class ContactGate:
    """Switches drones out of the collision pass for a tick when they are clear of contact,
    and the static bodies (building tiles) out of it when no drone left in can reach them.

    `thrust_to_weight` and `disturbance` bound the acceleration (`max_acceleration`),
    `drag_per_mass` the drag's (`RotorBank.drag_per_mass`; inf: the wind's bound alone).
    A static body is out for a tick when its box (`static_body_boxes`) is further than the
    reach from every drone still in, so it could have given no contact: MuJoCo's broadphase
    then never sorts it, which is most of what a collision pass with a few drones costs.
    """

    def __init__(self, model: mujoco.MjModel, city: City, body_ids: np.ndarray, geom_ids: np.ndarray,
                 tick: float, thrust_to_weight: float = 2.0, disturbance: DisturbanceSpec | None = None,
                 drag_per_mass: float = math.inf) -> None:
        self.a_max = max_acceleration(thrust_to_weight, disturbance)
        self.drag_per_mass = float(drag_per_mass)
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
        self.reach = np.full(n, np.inf)         # m, this tick's hull reach per drone
        self.static_ids, self._static_lo, self._static_hi = static_body_boxes(model)
        self._static_contype = model.body_contype[self.static_ids].copy()
        self._static_conaffinity = model.body_conaffinity[self.static_ids].copy()
        self.static_needed = np.ones(len(self.static_ids), dtype=bool)
        self._static_in = np.ones(len(self.static_ids), dtype=bool)
        _, self._geom_lo, self._geom_hi = static_geom_boxes(model)
        colliding = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
        self._world_geoms = int(np.count_nonzero(model.geom_bodyid[colliding] == 0))   # the ground
        self.pairs = 0   # this tick's possible_pairs

    def possible_pairs(self) -> int:
        """How many geom pairs can touch in this tick's physics steps, at most (as of the
        last `update`): each pair of drones still in within their reaches, each drone still
        in with the world's own geoms (the ground), and each with every static geom within
        its reach."""
        return self.pairs

    def release(self, mask: np.ndarray) -> None:
        """Drones in `mask` leave contacts for good (a parked drone); the model is updated."""
        self.enabled &= ~mask
        self._write(self.enabled & ~self.clear)

    def reset(self, contacts: bool) -> None:
        self.enabled[:] = contacts
        self.clear[:] = False
        self._in = ~self.enabled   # every drone written, whatever the model held before
        self._write(self.enabled.copy())
        self.static_needed[:] = True
        self._static_in[:] = False
        self._write_static()

    def update(self, positions: np.ndarray, velocities: np.ndarray, wind: np.ndarray | None) -> None:
        """Decide this tick's drones. `wind`: what each drone meets over the tick
        (`RotorBank.wind_ahead`); None (not known) keeps every drone in."""
        if wind is None:
            self.clear[:] = False
            self.reach[:] = np.inf
        else:
            clear_of_contact(positions, velocities, self.tick, self.sphere, self.field.distance,
                             self.field.tallest, self.field.res, NEAR, self.clear, self.a_max, wind,
                             self.drag_per_mass, self.reach)
        collide = self.enabled & ~self.clear
        self._write(collide)
        self.pairs = 0
        if collide.any():
            m = int(np.count_nonzero(collide))
            self.pairs = m * self._world_geoms + pairs_within_reach(positions, self.reach, collide, self._geom_lo,
                                                                    self._geom_hi)
            if len(self.static_ids):
                bodies_within_reach(positions, self.reach, collide, self._static_lo, self._static_hi,
                                    self.static_needed)
                self._write_static()

    def _write_static(self) -> None:
        changed = self.static_needed != self._static_in
        if not changed.any():
            return
        ids = self.static_ids[changed]
        on = self.static_needed[changed]
        self.model.body_contype[ids] = np.where(on, self._static_contype[changed], 0)
        self.model.body_conaffinity[ids] = np.where(on, self._static_conaffinity[changed], 0)
        self._static_in = self.static_needed.copy()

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
