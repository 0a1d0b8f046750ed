"""The planner registry, config plumbing, the layered pipeline and shared geometry kernels.

A registered planner is a `PlannerEntry`: a frozen config dataclass (every field with a
documented default, unit and range) and a `build(config)` that returns the *whole*
pipeline the paper flies for that method:

    core method -> map bounds -> separation layer -> obstacle layer -> map bounds

where the obstacle layer is `flyOverBuildings` (planners/flyover.py) for every method but
avoiding-ergodic, whose avoidance guard keeps it at the sensing altitude instead. The
simulation loop sees only the `urbansim.protocols.Planner` contract.

Every layer works on whole-team arrays (n, ...); the per-tick work of the layers and of
the ergodic cores is in numba kernels, because numpy's per-call overhead on (n, 3) arrays
would cost more than the arithmetic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, Callable, Protocol

import numba
import numpy as np

from urbansim import defaults
from urbansim.city import City
from urbansim.errors import ConfigError
from urbansim.protocols import Planner, Targets
from urbansim.registry import Registry

HALF_WIDTH = 0.5                 # m, half the 1 m drone body (faces)
HALF_DIAGONAL = math.hypot(0.5, 0.5)  # m, centre to body corner
EDGE_MARGIN = 1.0                # m, targets stay this far inside the map (as the controller guard)


# -- config fields -------------------------------------------------------------------------
def param(default: Any, unit: str = "", *, low: float | None = None, high: float | None = None,
          low_open: bool = False, high_open: bool = False, choices: tuple[str, ...] | None = None,
          doc: str = "") -> Any:
    """A config field with its unit, allowed range and one-line meaning, checked by validate()."""
    meta = {"unit": unit, "low": low, "high": high, "low_open": low_open, "high_open": high_open,
            "choices": choices, "doc": doc}
    return field(default=default, metadata=meta)


def _check_field(name: str, value: Any, default: Any, meta: dict[str, Any]) -> None:
    unit = f" {meta['unit']}" if meta.get("unit") not in (None, "", "-") else ""
    if isinstance(default, bool):
        if not isinstance(value, (bool, np.bool_)):
            raise ConfigError(name, f"must be true or false, got {value!r}")
        return
    if isinstance(default, str):
        choices = meta.get("choices") or ()
        if value not in choices:
            raise ConfigError(name, f"must be one of {list(choices)}, got {value!r}")
        return
    if isinstance(default, int):
        if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
            raise ConfigError(name, f"must be a whole number, got {value!r}")
    else:
        ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
        if not ok or not math.isfinite(float(value)):
            raise ConfigError(name, f"must be a finite number{unit}, got {value!r}")
    low, high = meta.get("low"), meta.get("high")
    v = float(value)
    too_low = low is not None and (v <= low if meta.get("low_open") else v < low)
    too_high = high is not None and (v >= high if meta.get("high_open") else v > high)
    if too_low or too_high:
        left = "(" if meta.get("low_open") or low is None else "["
        right = ")" if meta.get("high_open") or high is None else "]"
        span = f"{left}{'-inf' if low is None else low}, {'inf' if high is None else high}{right}"
        raise ConfigError(name, f"must be in {span}{unit}, got {value!r}")


@dataclass(frozen=True)
class PlannerConfig:
    """Fields every planner has. Units SI; angles in degrees where named `_deg`."""

    altitude: float = param(defaults.SENSING_ALTITUDE, "m", low=0.5,
                            doc="sensing altitude h~ the drones observe from")
    u_max: float = param(defaults.U_MAX, "m/s", low=0.0, low_open=True, high=20.0,
                         doc="cruise speed (the controller's horizontal speed limit)")
    tick: float = param(defaults.TICK, "s", low=0.0, low_open=True, high=10.0,
                        doc="planner period; only the first tick's length is taken from it")
    fov_deg: float = param(defaults.CAMERA_FOV_DEG, "deg", low=0.0, high=180.0, low_open=True,
                           high_open=True, doc="camera field of view; footprint radius h tan(fov/2)")
    clearance: float = param(defaults.ROOF_CLEARANCE, "m", low=0.5, high=50.0,
                             doc="altitude kept above a roof while crossing it")
    climb_rate: float = param(2.5, "m/s", low=0.0, low_open=True, doc="controller's climb-rate limit")
    descent_rate: float = param(1.5, "m/s", low=0.0, low_open=True, doc="controller's descent-rate limit")
    brake_accel: float = param(3.0, "m/s^2", low=0.0, low_open=True, high=20.0,
                               doc="deceleration assumed when a drone must stop (conservative)")
    yaw: float = param(0.0, "rad", low=-math.pi, high=math.pi, doc="heading every drone holds")
    separation: bool = param(True, doc="drone-drone separation layer on (planners/separation.py)")
    separation_radius: float = param(3.0, "m", low=1.5, high=20.0,
                                     doc="pairs closer than this (or about to be) are pushed apart")

    def validate(self) -> None:
        """Raise ConfigError naming the first field out of range."""
        for f in fields(self):
            _check_field(f.name, getattr(self, f.name), f.default, dict(f.metadata))
        self.check()

    def check(self) -> None:
        """Cross-field rules; subclasses extend."""

    @property
    def footprint_radius(self) -> float:
        return self.altitude * math.tan(math.radians(self.fov_deg) / 2)

    def stop_distance(self, speed: float) -> float:
        return stop_distance(speed, self.brake_accel)

    @classmethod
    def describe(cls) -> list[tuple[str, Any, str, str]]:
        """(name, default, unit, meaning) of every field, for docs and the CLI."""
        return [(f.name, f.default, f.metadata.get("unit", ""), f.metadata.get("doc", "")) for f in fields(cls)]


@dataclass(frozen=True)
class FlyoverConfig(PlannerConfig):
    """Fields of the planners that cross buildings with flyOverBuildings."""

    flyover: bool = param(True, doc="flyOverBuildings layer on; off only for planar (kinematic) studies")
    flyover_margin: float = param(1.0, "m", low=HALF_DIAGONAL, high=10.0,
                                  doc="keep-out around a tall footprint below roof + clearance "
                                      "(body centre to wall; >= the 0.71 m half-diagonal)")
    climb_lead: float = param(2.0, "m", low=0.5, high=50.0,
                              doc="longest step a target is placed ahead of its drone; a target "
                                  "inside a keep-out already asks for roof + clearance")


LATENCY = 0.2      # s, controller reaction folded into the stop distance
STOP_MARGIN = 0.6  # m, one tick of travel plus a sample spacing


def hold_goals(goals: np.ndarray, altitude: float, yaw: float) -> Targets:
    """Targets that hold each drone at its (n, 2) goal at `altitude`, observing, at rest."""
    n = goals.shape[0]
    position = np.empty((n, 3))
    position[:, :2] = goals
    position[:, 2] = altitude
    return Targets(position=position, velocity=np.zeros((n, 3)), yaw=np.full(n, yaw),
                   observing=np.ones(n, dtype=bool))


def stop_distance(speed: float, brake_accel: float) -> float:
    """Distance (m) a drone at `speed` needs to stop, with latency and a margin."""
    return speed * speed / (2.0 * brake_accel) + speed * LATENCY + STOP_MARGIN


# -- registry ----------------------------------------------------------------------------
@dataclass(frozen=True)
class PlannerEntry:
    config_type: type
    build: Callable[[Any], Planner]
    summary: str


PLANNERS: Registry[PlannerEntry] = Registry(kind="planner", field="planner")


def planner_names() -> list[str]:
    """Registered planner names, in the paper's Table I order."""
    return PLANNERS.names()


def planner_config(name: str, **overrides: Any) -> PlannerConfig:
    """The validated config of planner `name` with `overrides` applied."""
    entry = PLANNERS.get(name)
    known = {f.name for f in fields(entry.config_type)}
    for key in overrides:
        if key not in known:
            raise ConfigError(key, f"unknown option of planner {name!r}; allowed: {sorted(known)}")
    config = entry.config_type(**overrides)
    config.validate()
    return config


def make_planner(name: str, **overrides: Any) -> "LayeredPlanner":
    """The full pipeline of planner `name`: core method + separation + obstacle layer."""
    config = planner_config(name, **overrides)
    return PLANNERS.get(name).build(config)


# -- the pipeline -------------------------------------------------------------------------
class Layer(Protocol):
    """One stage after the core method; edits the targets in place and returns them."""

    def reset(self, city: City, n_agents: int) -> None: ...

    def apply(self, t: float, positions: np.ndarray, velocities: np.ndarray, targets: Targets) -> Targets: ...


class Core(Protocol):
    """A coverage method alone; its `plan` fills every field of `Targets`."""

    def reset(self, city: City, n_agents: int, start_positions: np.ndarray, rng: np.random.Generator) -> None: ...

    def plan(self, t: float, positions: np.ndarray, velocities: np.ndarray) -> Targets: ...


class MapBounds:
    """Keeps targets `EDGE_MARGIN` inside the map, and limits the feed-forward toward an
    edge to what the drone can brake (at `brake_accel`) before that line."""

    def __init__(self, brake_accel: float = 3.0) -> None:
        self.brake_accel = float(brake_accel)

    def reset(self, city: City, n_agents: int) -> None:
        l1, l2 = city.extent
        m = min(EDGE_MARGIN, l1 / 2, l2 / 2)
        self.lo = np.array([m, m])
        self.hi = np.array([l1 - m, l2 - m])

    def apply(self, t: float, positions: np.ndarray, velocities: np.ndarray, targets: Targets) -> Targets:
        _clamp_to_map(positions, targets.position, targets.velocity, self.lo[0], self.lo[1], self.hi[0],
                      self.hi[1], self.brake_accel)
        return targets


@numba.njit(cache=True)
def _clamp_to_map(pos, tpos, tvel, x0, y0, x1, y1, brake):  # pragma: no cover - jitted
    lo = (x0, y0)
    hi = (x1, y1)
    for i in range(tpos.shape[0]):
        for a in range(2):
            if tpos[i, a] < lo[a]:
                tpos[i, a] = lo[a]
            elif tpos[i, a] > hi[a]:
                tpos[i, a] = hi[a]
            up = math.sqrt(2.0 * brake * max(hi[a] - pos[i, a], 0.0))
            down = math.sqrt(2.0 * brake * max(pos[i, a] - lo[a], 0.0))
            if tvel[i, a] > up:
                tvel[i, a] = up
            elif tvel[i, a] < -down:
                tvel[i, a] = -down


class LayeredPlanner:
    """A core coverage method followed by its layers; implements the Planner protocol."""

    def __init__(self, name: str, config: PlannerConfig, core: Core, layers: list[Layer]) -> None:
        self.name = name
        self.config = config
        self.core = core
        self.layers = layers
        self.n_agents = 0

    def layer(self, kind: type) -> Any:
        """The first layer of type `kind`, or None."""
        return next((layer for layer in self.layers if isinstance(layer, kind)), None)

    def reset(self, city: City, n_agents: int, start_positions: np.ndarray, rng: np.random.Generator) -> None:
        if not isinstance(n_agents, (int, np.integer)) or isinstance(n_agents, bool) or n_agents < 1:
            raise ConfigError("agents", f"must be a whole number >= 1, got {n_agents!r}")
        starts = np.asarray(start_positions, dtype=float)
        if starts.shape != (n_agents, 3) or not np.isfinite(starts).all():
            raise ConfigError("start_positions", f"must be a finite ({n_agents}, 3) array in metres, "
                                                 f"got shape {starts.shape}")
        if not isinstance(rng, np.random.Generator):
            raise ConfigError("rng", f"must be a numpy Generator, got {type(rng).__name__}")
        self.n_agents = int(n_agents)
        self.core.reset(city, int(n_agents), starts.copy(), rng)
        for layer in self.layers:
            layer.reset(city, int(n_agents))

    def plan(self, t: float, positions: np.ndarray, velocities: np.ndarray) -> Targets:
        positions = np.ascontiguousarray(positions, dtype=float)
        velocities = np.ascontiguousarray(velocities, dtype=float)
        targets = self.core.plan(t, positions, velocities)
        for layer in self.layers:
            targets = layer.apply(t, positions, velocities, targets)
        return targets


def standard_layers(config: PlannerConfig, obstacle_layer: Layer | None, separation_first: bool = False) -> list[Layer]:
    """The layers after a core method.

    flyOverBuildings planners: map bounds -> flyOverBuildings -> separation -> map bounds
    (separation sees the final motion; a push into a keep-out the drone is too low for
    makes it wait instead). avoiding-ergodic (`separation_first`): map bounds ->
    separation -> map bounds -> avoidance guard -> map bounds (generated cities keep
    buildings at least 2 m inside the map, so there the last clamp never moves a target
    toward a wall).
    """
    from planners.separation import Separation

    bounds = lambda: MapBounds(config.brake_accel)  # noqa: E731
    layers: list[Layer] = [bounds()]
    separation = None
    if config.separation:
        keep_out = None if separation_first else obstacle_layer
        separation = Separation(config.separation_radius, keep_out=keep_out, yaw=config.yaw)
    if separation_first:
        if separation is not None:
            layers += [separation, bounds()]
        if obstacle_layer is not None:
            layers += [obstacle_layer, bounds()]
    else:
        if obstacle_layer is not None:
            layers.append(obstacle_layer)
        if separation is not None:
            layers += [separation, bounds()]
    return layers


# -- geometry ------------------------------------------------------------------------------
@dataclass(frozen=True)
class PackedPolygons:
    """Convex CCW footprints packed for the kernels: vertices (B, V, 2), counts, boxes, heights."""

    vertices: np.ndarray   # (B, V, 2) m, padded with the last vertex
    counts: np.ndarray     # (B,) vertices used
    bounds: np.ndarray     # (B, 4) x0, y0, x1, y1
    heights: np.ndarray    # (B,) m
    index: np.ndarray      # (B,) index of each building in city.buildings

    @property
    def size(self) -> int:
        return int(self.counts.shape[0])


def pack_buildings(city: City, min_height: float = -math.inf) -> PackedPolygons:
    """Footprints of the buildings taller than `min_height` (m), packed for the kernels."""
    chosen = [(i, b) for i, b in enumerate(city.buildings) if b.height > min_height]
    vmax = max((len(b.footprint) for _, b in chosen), default=3)
    vertices = np.zeros((len(chosen), vmax, 2))
    counts = np.zeros(len(chosen), dtype=np.int64)
    bounds = np.zeros((len(chosen), 4))
    heights = np.zeros(len(chosen))
    for k, (_, b) in enumerate(chosen):
        fp = np.asarray(b.footprint, dtype=float)
        vertices[k, :len(fp)] = fp
        vertices[k, len(fp):] = fp[-1]
        counts[k] = len(fp)
        bounds[k] = b.bounds
        heights[k] = b.height
    return PackedPolygons(vertices, counts, bounds, heights, np.array([i for i, _ in chosen], dtype=np.int64))


@numba.njit(cache=True)
def convex_sdist(px, py, verts, nv):  # pragma: no cover - jitted
    """Signed distance (m, negative inside) from (px, py) to a convex CCW polygon and its
    nearest boundary point."""
    inside = True
    best = np.inf
    qx = verts[0, 0]
    qy = verts[0, 1]
    for e in range(nv):
        ax = verts[e, 0]
        ay = verts[e, 1]
        f = e + 1 if e + 1 < nv else 0
        ex = verts[f, 0] - ax
        ey = verts[f, 1] - ay
        if ex * (py - ay) - ey * (px - ax) < 0.0:
            inside = False
        l2 = ex * ex + ey * ey
        s = 0.0
        if l2 > 0.0:
            s = ((px - ax) * ex + (py - ay) * ey) / l2
            s = min(max(s, 0.0), 1.0)
        cx = ax + s * ex
        cy = ay + s * ey
        d2 = (px - cx) * (px - cx) + (py - cy) * (py - cy)
        if d2 < best:
            best = d2
            qx = cx
            qy = cy
    d = math.sqrt(best)
    return (-d if inside else d), qx, qy


@numba.njit(cache=True)
def _sdist_many(points, verts, counts, out_d, out_k):  # pragma: no cover - jitted
    for i in range(points.shape[0]):
        best = np.inf
        kb = -1
        for b in range(counts.shape[0]):
            d, _, _ = convex_sdist(points[i, 0], points[i, 1], verts[b], counts[b])
            if d < best:
                best = d
                kb = b
        out_d[i] = best
        out_k[i] = kb


def signed_distance(points: np.ndarray, polys: PackedPolygons) -> tuple[np.ndarray, np.ndarray]:
    """(m,) signed distance from each (x, y) point to the nearest packed footprint, and its
    index into `polys` (-1, +inf where there are none)."""
    pts = np.ascontiguousarray(np.asarray(points, dtype=float).reshape(-1, 2))
    d = np.full(len(pts), np.inf)
    k = np.full(len(pts), -1, dtype=np.int64)
    if polys.size:
        _sdist_many(pts, polys.vertices, polys.counts, d, k)
    return d, k


@numba.njit(cache=True)
def _raise_raster(z, res, verts, counts, bounds, values, margin):  # pragma: no cover - jitted
    nx, ny = z.shape
    reach = margin + 0.7072 * res  # any point of a cell within `margin` of the footprint
    for b in range(counts.shape[0]):
        i0 = max(int(math.floor((bounds[b, 0] - reach) / res)), 0)
        i1 = min(int(math.ceil((bounds[b, 2] + reach) / res)), nx - 1)
        j0 = max(int(math.floor((bounds[b, 1] - reach) / res)), 0)
        j1 = min(int(math.ceil((bounds[b, 3] + reach) / res)), ny - 1)
        for i in range(i0, i1 + 1):
            cx = (i + 0.5) * res
            for j in range(j0, j1 + 1):
                if z[i, j] >= values[b]:
                    continue
                d, _, _ = convex_sdist(cx, (j + 0.5) * res, verts[b], counts[b])
                if d <= reach:
                    z[i, j] = values[b]


class AltitudeRaster:
    """Required altitude over the map, on a grid: `floor` in the open, roof + clearance
    within `margin` of a footprint of a building taller than `floor - clearance`.

    Conservative: a cell takes a building's value if any point of it is within `margin`.
    Lookups outside the map read the nearest edge cell.
    """

    def __init__(self, city: City, floor: float, clearance: float, margin: float, res: float = 0.2) -> None:
        self.res = float(res)
        self.margin = float(margin)
        l1, l2 = city.extent
        nx = max(int(math.ceil(l1 / res)), 1)
        ny = max(int(math.ceil(l2 / res)), 1)
        self.z = np.full((nx, ny), float(floor))
        polys = pack_buildings(city, min_height=floor - clearance)
        self.polys = polys
        if polys.size:
            _raise_raster(self.z, self.res, polys.vertices, polys.counts, polys.bounds,
                          polys.heights + clearance, self.margin)

    def lookup(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        nx, ny = self.z.shape
        i = np.clip((xy[:, 0] / self.res).astype(np.int64), 0, nx - 1)
        j = np.clip((xy[:, 1] / self.res).astype(np.int64), 0, ny - 1)
        return self.z[i, j]


@numba.njit(cache=True)
def raster_lookup(z, res, x, y):  # pragma: no cover - jitted
    nx, ny = z.shape
    i = int(x / res) if x > 0.0 else 0
    j = int(y / res) if y > 0.0 else 0
    if i >= nx:
        i = nx - 1
    if j >= ny:
        j = ny - 1
    return z[i, j]
