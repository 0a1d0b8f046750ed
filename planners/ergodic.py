"""Multi-agent ergodic coverage (spectral multiscale coverage, Mathew and Mezic), three ways.

Shared control law, per drone j, with coefficients shared by the team:

    f_k(x) = cos(k1 x1) cos(k2 x2) / h_k,  k1 = K1 pi / L1, k2 = K2 pi / L2, K1, K2 = 0..K-1
    h_k    = (integral over the map of cos^2(k1 x1) cos^2(k2 x2))^(1/2)
    C_k(t) = sum_j integral_0^t f_k(x_j) dtau     (accumulated from the drones' *actual*
                                                   positions each tick: closed loop)
    S_k    = C_k - N t mu_k,  mu_k = <mu, f_k>,  Lambda_k = (1 + |k|^2)^(-3/2)
    B_j    = sum_k Lambda_k S_k grad f_k(x_j),   u_j = -u_max B_j / |B_j|

The target is x_j + u_j * lookahead at the sensing altitude, with u_j as velocity
feed-forward. The ergodic metric sum_k Lambda_k (C_k / (N t) - mu_k)^2 is `metric()`.

* ergodic: mu uniform over the whole rectangle (f_vacant), then flyOverBuildings.
* biased-ergodic: mu uniform over free space only (f_free): mu_k is the integral of f_k
  over the map minus its integrals over the footprints, divided by the free area; exact
  for axis-aligned box footprints, midpoint quadrature on a `quadrature` grid for other
  convex footprints. Then flyOverBuildings where still needed.
* avoiding-ergodic: f_free, blended with a repulsive field and never climbing (below).

Avoidance (avoiding-ergodic only). The obstacles are the buildings too tall to pass over
at h~ with `clearance`. With V the ergodic unit direction (-B / |B|; the paper's signs are
read so that alpha = 1 is plain ergodic control), each obstacle b within `influence` of
the drone contributes beta_b n_b, n_b the unit vector from its nearest footprint point to
the drone and beta_b falling linearly from 1 at the wall distance d_wall = half-width
0.5 m + `wall_margin` to 0 at `influence`; F_o = sum_b beta_b n_b (opposite walls of a
street cancel), alpha = 1 - min(|F_o|, 1) (1 far away, 0 at a wall), and

    V* = alpha V + (1 - alpha) F_o / |F_o|,    u = u_max V* / |V*|.

The hard guard (`AvoidanceGuard`, the last layer, after separation) then limits the
commanded speed toward every obstacle to v_lim = sqrt(2 a_brake (d - d_wall - 0.15 s x v)),
v the drone's own speed toward it (and asks for v_lim - (v - v_lim) when the drone is
already faster), and projects any target inside a footprint inflated by d_wall back
onto its boundary; the altitude stays h~.

Departures from the paper's blend (all off with `paper_blend=True`; planners/README.md
says why): the map edge is a wall of the field (alpha reaches 0 on the line the map bounds
hold targets to), the field's tangent is filled in where the blend is shorter than
`vanish`, and a drone slower than 0.3 m/s for `stuck_time` near an obstacle follows the
nearest wall's tangent in place of the law for `escape_time`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import shapely

from planners.base import PLANNERS, FlyoverConfig, LayeredPlanner, PlannerConfig, PlannerEntry, param, standard_layers
from planners.flyover import flying_over
from planners.geometry import PackedPolygons, convex_sdist, pack_buildings
from urbansim.city import City
from urbansim.bounds import map_box
from urbansim.config import require
from urbansim.protocols import BRAKING_MODE, Targets
from urbansim.spec import MissionSpec

GUARD_LATENCY = 0.15   # s, controller reaction assumed by the avoidance guard
EDGE_REFLECT = 0.5     # m from the map box where the ergodic direction is mirrored back in
STUCK_SPEED = 0.3      # m/s, below this a drone the law asks to fly at u_max counts as stuck
BRAKE_SHARE = 0.5      # the guard cutting the commanded speed below this share is braking


@dataclass(frozen=True)
class SpectralFields:
    """The ergodic law's own fields, shared by the three ergodic planners."""

    K: int = param(10, "terms per axis", low=1, high=64, doc="Fourier basis terms per axis")
    lookahead: float = param(0.05, "s", low=0.0, high=5.0,
                             doc="target = reference position + velocity x lookahead")
    accel: float = param(4.0, "m/s^2", low=0.0, low_open=True, high=100.0,
                         doc="the velocity command turns toward u_j at most this fast")
    leash: float = param(0.2, "m", low=0.0, high=10.0,
                         doc="the reference position is kept this close to the drone's actual one")
    quadrature: float = param(0.05, "m", low=0.005, high=1.0,
                              doc="grid step for mu_k over footprints that are not axis-aligned boxes "
                                  "(free-space densities)")


@dataclass(frozen=True)
class ErgodicConfig(FlyoverConfig, SpectralFields):
    """Ergodic: SMC toward the uniform density over the whole map, then flyOverBuildings."""


@dataclass(frozen=True)
class BiasedErgodicConfig(ErgodicConfig):
    """Biased ergodic: SMC toward the uniform density over free space, then flyOverBuildings."""


@dataclass(frozen=True)
class AvoidingErgodicConfig(PlannerConfig, SpectralFields):
    """Obstacle-avoiding ergodic: SMC toward free space blended with a repulsive field."""

    influence: float = param(3.5, "m", low=0.5, high=50.0,
                             doc="distance from a footprint where the repulsive field starts (alpha = 1)")
    wall_margin: float = param(0.5, "m", low=0.0, high=5.0,
                               doc="gap beyond the vehicle's half-width where alpha reaches 0")
    paper_blend: bool = param(False, doc="the paper's blend alone: no map edge in the field, no tangent where "
                                         "the blend vanishes, no escape (drones can be pinned)")
    vanish: float = param(0.5, "-", low=0.0, high=1.0,
                          doc="blends shorter than this get the field's tangent filled in (0 at this length, "
                              "all of it at 0)")
    stuck_time: float = param(2.0, "s", low=0.1, high=600.0,
                              doc="a drone slower than 0.3 m/s this long near an obstacle escapes along it")
    escape_time: float = param(3.0, "s", low=0.1, high=600.0,
                               doc="how long an escape follows the nearest wall's tangent")

    def check_spec(self, spec: MissionSpec) -> None:
        super().check_spec(spec)
        wall = spec.half_width + self.wall_margin
        require(self.influence > wall, "influence",
                f"must exceed the wall distance {wall:g} m (the vehicle's half-width {spec.half_width:g} m + "
                f"wall_margin), got {self.influence:g}")


# -- Fourier terms ---------------------------------------------------------------------
def wavenumbers(extent: tuple[float, float], K: int) -> tuple[np.ndarray, np.ndarray]:
    l1, l2 = extent
    return np.arange(K) * math.pi / l1, np.arange(K) * math.pi / l2


def normalisers(extent: tuple[float, float], K: int) -> np.ndarray:
    """h_k, (K, K)."""
    l1, l2 = extent
    a = np.where(np.arange(K) == 0, 1.0, 0.5)
    return np.sqrt(np.outer(l1 * a, l2 * a))


def sobolev_weights(extent: tuple[float, float], K: int) -> np.ndarray:
    k1, k2 = wavenumbers(extent, K)
    return (1.0 + k1[:, None] ** 2 + k2[None, :] ** 2) ** -1.5


def _cos_integral(k: np.ndarray, a: float, b: float) -> np.ndarray:
    """integral_a^b cos(k x) dx for every k."""
    out = np.full(k.shape, b - a, dtype=float)
    nz = k != 0
    out[nz] = (np.sin(k[nz] * b) - np.sin(k[nz] * a)) / k[nz]
    return out


def footprint_integrals(city: City, K: int, quadrature: float = 0.05) -> np.ndarray:
    """sum over buildings of integral over the footprint of cos(k1 x) cos(k2 y), (K, K)."""
    k1, k2 = wavenumbers(city.extent, K)
    total = np.zeros((K, K))
    for b in city.buildings:
        x0, y0, x1, y1 = b.bounds
        if b.is_axis_aligned_box:
            total += np.outer(_cos_integral(k1, x0, x1), _cos_integral(k2, y0, y1))
            continue
        xs = np.arange(x0 + quadrature / 2, x1, quadrature)
        ys = np.arange(y0 + quadrature / 2, y1, quadrature)
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        inside = shapely.contains_xy(b.polygon, gx.ravel(), gy.ravel())
        px, py = gx.ravel()[inside], gy.ravel()[inside]
        total += (np.cos(np.outer(k1, px)) @ np.cos(np.outer(py, k2))) * quadrature ** 2
    return total


def target_coefficients(city: City, K: int, density: str, quadrature: float = 0.05) -> np.ndarray:
    """mu_k = <mu, f_k> for the uniform density over the map ("vacant") or free space ("free")."""
    l1, l2 = city.extent
    h = normalisers(city.extent, K)
    whole = np.zeros((K, K))
    whole[0, 0] = l1 * l2
    if density == "vacant":
        return whole / h / (l1 * l2)
    if density != "free":
        raise ValueError(f"unknown density {density!r}")
    built_area = sum(b.polygon.area for b in city.buildings)
    free_area = l1 * l2 - built_area
    return (whole - footprint_integrals(city, K, quadrature)) / h / free_area


@numba.njit(cache=True)
def _ergodic_step(xy, dt, t_total, k1, k2, inv_h, lam, mu, C, prev_dir, out_dir):  # pragma: no cover - jitted
    n = xy.shape[0]
    K1 = k1.shape[0]
    K2 = k2.shape[0]
    cx = np.empty((n, K1))
    sx = np.empty((n, K1))
    cy = np.empty((n, K2))
    sy = np.empty((n, K2))
    for i in range(n):
        for a in range(K1):
            cx[i, a] = math.cos(k1[a] * xy[i, 0])
            sx[i, a] = math.sin(k1[a] * xy[i, 0])
        for b in range(K2):
            cy[i, b] = math.cos(k2[b] * xy[i, 1])
            sy[i, b] = math.sin(k2[b] * xy[i, 1])
    W = np.empty((K1, K2))
    for a in range(K1):
        for b in range(K2):
            acc = 0.0
            for i in range(n):
                acc += cx[i, a] * cy[i, b]
            C[a, b] += dt * acc * inv_h[a, b]
            W[a, b] = lam[a, b] * (C[a, b] - n * t_total * mu[a, b]) * inv_h[a, b]
    for i in range(n):
        bx = 0.0
        by = 0.0
        for a in range(K1):
            ka = k1[a] * sx[i, a]
            ca = cx[i, a]
            for b in range(K2):
                w = W[a, b]
                bx -= w * ka * cy[i, b]
                by -= w * k2[b] * ca * sy[i, b]
        nb = math.sqrt(bx * bx + by * by)
        if nb > 1e-300:
            out_dir[i, 0] = -bx / nb
            out_dir[i, 1] = -by / nb
        else:
            out_dir[i, 0] = prev_dir[i, 0]
            out_dir[i, 1] = prev_dir[i, 1]


@numba.njit(cache=True)
def _outward(px, py, sd, qx, qy, verts, nv):  # pragma: no cover - jitted
    """Unit vector out of a footprint at a point with signed distance sd and nearest point q."""
    if sd > 1e-9:
        return (px - qx) / sd, (py - qy) / sd
    if sd < -1e-9:
        return (qx - px) / -sd, (qy - py) / -sd
    cx = 0.0
    cy = 0.0
    for e in range(nv):
        cx += verts[e, 0]
        cy += verts[e, 1]
    dx = px - cx / nv
    dy = py - cy / nv
    d = math.sqrt(dx * dx + dy * dy)
    if d < 1e-12:
        return 1.0, 0.0
    return dx / d, dy / d


@numba.njit(cache=True)
def _bbox_distance(px, py, bounds):  # pragma: no cover - jitted
    dx = max(bounds[0] - px, 0.0, px - bounds[2])
    dy = max(bounds[1] - py, 0.0, py - bounds[3])
    return math.sqrt(dx * dx + dy * dy)


@numba.njit(cache=True, inline="always")
def _add_wall(fx, fy, near, nx_c, ny_c, sd, nx, ny, d_inf, d_wall):  # pragma: no cover - jitted
    """One wall's share of the repulsive field (beta linear from 0 at `d_inf` to 1 at
    `d_wall`, along its outward normal), and the nearest wall so far."""
    beta = min(max((d_inf - sd) / (d_inf - d_wall), 0.0), 1.0)
    if sd < near:
        return fx + beta * nx, fy + beta * ny, sd, nx, ny
    return fx + beta * nx, fy + beta * ny, near, nx_c, ny_c


@numba.njit(cache=True)
def _avoid_blend(pos, vel, V, verts, counts, bounds, d_wall, d_inf, extent, edge_wall, vanish, dt, stuck_speed,
                 stuck_time, escape_time, side, stuck, escape, out):  # pragma: no cover - jitted
    for i in range(pos.shape[0]):
        px = pos[i, 0]
        py = pos[i, 1]
        fx = 0.0
        fy = 0.0
        near = math.inf   # the nearest obstacle's distance and outward normal (for the escape)
        nx_c = 0.0
        ny_c = 0.0
        for b in range(counts.shape[0]):
            if _bbox_distance(px, py, bounds[b]) >= d_inf:
                continue
            sd, qx, qy = convex_sdist(px, py, verts[b], counts[b])
            if sd >= d_inf:
                continue
            nx, ny = _outward(px, py, sd, qx, qy, verts[b], counts[b])
            fx, fy, near, nx_c, ny_c = _add_wall(fx, fy, near, nx_c, ny_c, sd, nx, ny, d_inf, d_wall)
        # the map edge is a wall of the field too, placed so that alpha reaches 0 on the
        # line the map-bounds layer holds targets to: its push and the edge never cancel
        for e in range(4):
            if e == 0:
                sd, nx, ny = px - edge_wall, 1.0, 0.0
            elif e == 1:
                sd, nx, ny = extent[0] - edge_wall - px, -1.0, 0.0
            elif e == 2:
                sd, nx, ny = py - edge_wall, 0.0, 1.0
            else:
                sd, nx, ny = extent[1] - edge_wall - py, 0.0, -1.0
            if sd >= d_inf:
                continue
            fx, fy, near, nx_c, ny_c = _add_wall(fx, fy, near, nx_c, ny_c, sd, nx, ny, d_inf, d_wall)
        vx = V[i, 0]
        vy = V[i, 1]
        # escape: a drone that has stayed slower than `stuck_speed` for `stuck_time` although
        # the law asks for u_max follows the nearest wall's tangent for `escape_time`, on the
        # other side from its last escape
        sp = math.sqrt(vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1])
        if escape[i] > 0.0:
            escape[i] -= dt
        elif sp < stuck_speed:
            stuck[i] += dt
            if stuck[i] >= stuck_time and near < d_inf:
                side[i] = -side[i]
                escape[i] = escape_time
                stuck[i] = 0.0
        else:
            stuck[i] = 0.0
        if escape[i] > 0.0 and near < d_inf:
            vx = -ny_c * side[i]
            vy = nx_c * side[i]
        fn = math.sqrt(fx * fx + fy * fy)
        if fn < 1e-12:
            out[i, 0] = vx
            out[i, 1] = vy
            continue
        alpha = 1.0 - min(fn, 1.0)
        ex = fx / fn
        ey = fy / fn
        bx = alpha * vx + (1.0 - alpha) * ex
        by = alpha * vy + (1.0 - alpha) * ey
        g = math.sqrt(bx * bx + by * by)
        if g < vanish:
            # the law points into the field and the two nearly cancel (the paper's local
            # minimum): fill in the field's tangent on the side the law leans to, so the
            # drone slides round the obstacle instead of stopping or dithering
            tside = -ey * vx + ex * vy
            s = side[i] if abs(tside) < 1e-9 else (1.0 if tside > 0.0 else -1.0)
            w = (vanish - g) / vanish
            bx += w * -ey * s
            by += w * ex * s
            g = math.sqrt(bx * bx + by * by)
        if g > 1e-9:
            out[i, 0] = bx / g
            out[i, 1] = by / g
        else:
            out[i, 0] = -ey * side[i]
            out[i, 1] = ex * side[i]


@numba.njit(cache=True)
def _guard(pos, vel, tpos, tvel, verts, counts, bounds, d_wall, brake, latency, lookahead, reach,
           altitude, brake_share, braking, mode):  # pragma: no cover - jitted
    for i in range(pos.shape[0]):
        asked = math.sqrt(tvel[i, 0] * tvel[i, 0] + tvel[i, 1] * tvel[i, 1])
        px = pos[i, 0]
        py = pos[i, 1]
        ax_ = vel[i, 0]
        ay_ = vel[i, 1]
        mx = tpos[i, 0] - px
        my = tpos[i, 1] - py
        vx = tvel[i, 0]
        vy = tvel[i, 1]
        for _ in range(2):
            for b in range(counts.shape[0]):
                if _bbox_distance(px, py, bounds[b]) > reach:
                    continue
                sd, qx, qy = convex_sdist(px, py, verts[b], counts[b])
                if sd > reach:
                    continue
                nx, ny = _outward(px, py, sd, qx, qy, verts[b], counts[b])
                act_in = -(ax_ * nx + ay_ * ny)          # the drone's own speed toward the wall
                room = sd - d_wall - max(act_in, 0.0) * latency
                vmax = math.sqrt(2.0 * brake * max(room, 0.0))
                # already too fast toward it: ask for braking beyond the limit
                want = vmax - max(act_in - vmax, 0.0)
                vin = -(vx * nx + vy * ny)
                if vin > want:
                    vx += (vin - want) * nx
                    vy += (vin - want) * ny
                lim = want * lookahead
                min_ = -(mx * nx + my * ny)
                if min_ > lim:
                    mx += (min_ - lim) * nx
                    my += (min_ - lim) * ny
        tx = px + mx
        ty = py + my
        keep = d_wall + 0.05
        for _ in range(3):
            moved = False
            for b in range(counts.shape[0]):
                if _bbox_distance(tx, ty, bounds[b]) >= keep:
                    continue
                sd, qx, qy = convex_sdist(tx, ty, verts[b], counts[b])
                if sd < keep:
                    nx, ny = _outward(tx, ty, sd, qx, qy, verts[b], counts[b])
                    tx = qx + nx * keep
                    ty = qy + ny * keep
                    moved = True
            if not moved:
                break
        tpos[i, 0] = tx
        tpos[i, 1] = ty
        tpos[i, 2] = altitude
        tvel[i, 0] = vx
        tvel[i, 1] = vy
        tvel[i, 2] = 0.0
        if asked > 0.5 and math.sqrt(vx * vx + vy * vy) < brake_share * asked:
            mode[i] = braking


@numba.njit(cache=True)
def _command(direction, velocity, reference, xy, u_max, limit, leash, lookahead, altitude, dt, position_out,
             velocity_out):  # pragma: no cover - jitted
    """The command: a reference point moving at a velocity that turns toward u_max times
    the law's direction with a bounded change `limit` (accel dt) per tick, leashed to within
    `leash` of the drone, so the controller can follow it. Updates `velocity` and
    `reference` (n, 2) in place; writes the target position (the reference `lookahead` s
    ahead, at `altitude`) and velocity (n, 3)."""
    for i in range(direction.shape[0]):
        sx = u_max * direction[i, 0] - velocity[i, 0]
        sy = u_max * direction[i, 1] - velocity[i, 1]
        norm = math.sqrt(sx * sx + sy * sy)
        scale = limit / max(norm, 1e-300) if norm > limit else 1.0
        velocity[i, 0] = velocity[i, 0] + sx * scale
        velocity[i, 1] = velocity[i, 1] + sy * scale
        lx = reference[i, 0] - xy[i, 0]
        ly = reference[i, 1] - xy[i, 1]
        lag = math.sqrt(lx * lx + ly * ly)
        if lag > leash:
            reference[i, 0] = xy[i, 0] + lx * (leash / lag)
            reference[i, 1] = xy[i, 1] + ly * (leash / lag)
        velocity_out[i, 0] = velocity[i, 0]
        velocity_out[i, 1] = velocity[i, 1]
        position_out[i, 0] = reference[i, 0] + velocity[i, 0] * lookahead
        position_out[i, 1] = reference[i, 1] + velocity[i, 1] * lookahead
        position_out[i, 2] = altitude
        reference[i, 0] = reference[i, 0] + velocity[i, 0] * dt
        reference[i, 1] = reference[i, 1] + velocity[i, 1] * dt


@numba.njit(cache=True)
def _reflect_at_box(xy, direction, box, within):  # pragma: no cover - jitted
    """Mirror the outward component of each (n, 2) unit direction for drones within
    `within` m of the (4,) map box's edge."""
    for i in range(xy.shape[0]):
        for a in range(2):
            if xy[i, a] <= box[a] + within and direction[i, a] < 0.0:
                direction[i, a] = -direction[i, a]
            elif xy[i, a] >= box[2 + a] - within and direction[i, a] > 0.0:
                direction[i, a] = -direction[i, a]


class ErgodicCore:
    """SMC for the team; `density` "vacant" or "free"; `avoid` adds the repulsive blend."""

    def __init__(self, config: ErgodicConfig | BiasedErgodicConfig | AvoidingErgodicConfig, density: str,
                 avoid: bool = False) -> None:
        self.config = config
        self.density = density
        self.avoid = avoid

    def reset(self, spec: MissionSpec, start_positions: np.ndarray, rng: np.random.Generator) -> None:
        c = self.config
        city = spec.city
        self.spec = spec
        self.n = n_agents = len(start_positions)
        self.k1, self.k2 = wavenumbers(city.extent, c.K)
        self.inv_h = 1.0 / normalisers(city.extent, c.K)
        self.lam = sobolev_weights(city.extent, c.K)
        self.mu = target_coefficients(city, c.K, self.density, c.quadrature)
        self.C = np.zeros((c.K, c.K))
        self.time = 0.0
        self.t_last: float | None = None
        ang = rng.uniform(0.0, 2 * math.pi, n_agents)
        self.direction = np.column_stack([np.cos(ang), np.sin(ang)])
        self._dir = np.zeros((n_agents, 2))
        self.reference = np.asarray(start_positions, dtype=float)[:, :2].copy()
        self.box = map_box(spec)
        self.velocity = np.zeros((n_agents, 2))
        self._blend = np.zeros((n_agents, 2))
        self.obstacles: PackedPolygons | None = None
        if self.avoid:
            assert isinstance(c, AvoidingErgodicConfig)
            self.obstacles = pack_buildings(city, min_height=spec.altitude - spec.clearance)
            self.d_wall = spec.half_width + c.wall_margin
            self.extent = np.asarray(city.extent, dtype=float)
            self.side = rng.choice([-1.0, 1.0], n_agents)     # which way an escape goes first
            self.stuck = np.zeros(n_agents)                   # s slower than STUCK_SPEED
            self.escape = np.zeros(n_agents)                  # s of escape left
            if c.paper_blend:   # the edge out of reach of the field, no fill-in, no escape
                self._edge, self._vanish, self._stuck_time = -2.0 * c.influence, 0.0, math.inf
            else:
                self._edge, self._vanish, self._stuck_time = spec.edge_margin - self.d_wall, c.vanish, c.stuck_time

    def metric(self) -> float:
        """The ergodic metric sum_k Lambda_k (C_k / (N t) - mu_k)^2 so far."""
        if self.time <= 0:
            return math.inf
        return float(np.sum(self.lam * (self.C / (self.n * self.time) - self.mu) ** 2))

    def plan(self, t: float, positions: np.ndarray, velocities: np.ndarray) -> Targets:
        c = self.config
        s = self.spec
        dt = s.tick if self.t_last is None else max(t - self.t_last, 0.0)
        self.t_last = t
        self.time += dt
        xy = np.ascontiguousarray(positions[:, :2])
        _ergodic_step(xy, dt, self.time, self.k1, self.k2, self.inv_h, self.lam, self.mu, self.C,
                      self.direction, self._dir)
        direction = self._dir
        if self.obstacles is not None:
            o = self.obstacles
            _avoid_blend(xy, velocities, direction, o.vertices, o.counts, o.bounds, self.d_wall, c.influence,
                         self.extent, self._edge, self._vanish, dt, STUCK_SPEED, self._stuck_time,
                         c.escape_time, self.side, self.stuck, self.escape, self._blend)
            direction = self._blend
        else:
            # at the map box the law can keep pointing out of it (the basis's zero normal
            # slope lies at the map's edge, the box a metre inside): the map bounds then
            # leave the drone crawling along the edge; the outward part is mirrored instead
            _reflect_at_box(xy, direction, self.box, EDGE_REFLECT)
        self.direction = direction.copy()
        n = self.n
        velocity = np.zeros((n, 3))
        position = np.empty((n, 3))
        _command(direction, self.velocity, self.reference, xy, s.u_max, c.accel * dt, c.leash, c.lookahead,
                 s.altitude, dt, position, velocity)
        # avoiding-ergodic has no flyOverBuildings layer to say so: out of the band is not observing
        observing = np.abs(positions[:, 2] - s.altitude) <= s.band
        return Targets(position=position, velocity=velocity, yaw=np.full(n, c.yaw),
                       observing=observing, mode=np.zeros(n, dtype=np.int64))


class AvoidanceGuard:
    """The hard guard of avoiding-ergodic (see the module docstring)."""

    def __init__(self, config: AvoidingErgodicConfig) -> None:
        self.config = config

    def reset(self, spec: MissionSpec, n_agents: int) -> None:
        c = self.config
        self.spec = spec
        self.obstacles = pack_buildings(spec.city, min_height=spec.altitude - spec.clearance)
        self.d_wall = spec.half_width + c.wall_margin
        self.reach = self.d_wall + spec.u_max ** 2 / (2 * spec.brake_accel) + 1.0

    def apply(self, t: float, positions: np.ndarray, velocities: np.ndarray, targets: Targets) -> Targets:
        o = self.obstacles
        c = self.config
        s = self.spec
        if targets.mode is None:
            targets.mode = np.zeros(targets.n_agents, dtype=np.int64)
        if o.size:
            _guard(positions, velocities, targets.position, targets.velocity, o.vertices, o.counts, o.bounds,
                   self.d_wall, s.brake_accel, GUARD_LATENCY, c.lookahead, self.reach, s.altitude,
                   BRAKE_SHARE, BRAKING_MODE, targets.mode)
        else:
            targets.position[:, 2] = s.altitude
        return targets


def _build(name: str, density: str):
    def build(config: ErgodicConfig) -> LayeredPlanner:
        core = ErgodicCore(config, density)
        return flying_over(name, config, core)
    return build


def _build_avoiding(config: AvoidingErgodicConfig) -> LayeredPlanner:
    core = ErgodicCore(config, "free", avoid=True)
    return LayeredPlanner("avoiding-ergodic", config, core, standard_layers(config, AvoidanceGuard(config), separation_first=True))


PLANNERS.register("ergodic", PlannerEntry(ErgodicConfig, _build("ergodic", "vacant"),
                                          "SMC toward the uniform density over the whole map + flyOverBuildings"))
PLANNERS.register("biased-ergodic", PlannerEntry(BiasedErgodicConfig, _build("biased-ergodic", "free"),
                                                 "SMC toward the uniform density over free space + flyOverBuildings"))
PLANNERS.register("avoiding-ergodic", PlannerEntry(AvoidingErgodicConfig, _build_avoiding,
                                                   "SMC toward free space blended with a repulsive field, at h~"))
