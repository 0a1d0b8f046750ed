"""Keep targets flyable: inside the map, above roofs, below the ceiling; never silently.

`TargetGuard.apply(positions)` returns cleaned (n, 3) targets and the (n,) mask of drones
whose target it moved. Rules, in order:
1. x, y clipped to the map box, the spec's `edge_margin` inside the map (the same code as
   the planners' map bounds, `urbansim.bounds`);
2. z clipped to [`min_altitude`, `max_altitude`] (m);
3. a target inside a building's footprint (grown by `footprint_margin`) and below its
   roof + the spec's `clearance` is raised to roof + `clearance`.
Every clip is counted per drone in `clipped` (and per rule in `clipped_by`), and the first
clip of each drone emits one `RuntimeWarning` naming the drone, the target and the rule.
`report()` summarises the counts.
"""

from __future__ import annotations

import warnings

import numba
import numpy as np

from urbansim.bounds import clamp_to_box, map_box
from urbansim.errors import ConfigError
from urbansim.spec import MissionSpec

RULES = ("map", "altitude", "building")
MOVED_MAP, MOVED_ALTITUDE, MOVED_BUILDING = 1, 2, 4


@numba.njit(cache=True)
def _guard_kernel(p, box, z_lo, z_hi, bounds, normals, offsets, roof, moved):  # pragma: no cover - jitted
    # runs every planner tick; numpy's per-call overhead on (n, n_buildings) arrays cost ~40 us
    for i in range(p.shape[0]):
        code = 0
        x, y = clamp_to_box(p[i, 0], p[i, 1], box)
        if x != p[i, 0] or y != p[i, 1]:
            code |= MOVED_MAP
        z = min(max(p[i, 2], z_lo), z_hi)
        if z != p[i, 2]:
            code |= MOVED_ALTITUDE
        for j in range(bounds.shape[0]):
            if z >= roof[j] or x < bounds[j, 0] or x > bounds[j, 2] or y < bounds[j, 1] or y > bounds[j, 3]:
                continue
            inside = True
            for k in range(normals.shape[1]):
                if normals[j, k, 0] * x + normals[j, k, 1] * y > offsets[j, k] + 1e-12:
                    inside = False
                    break
            if inside:
                z = roof[j]
                code |= MOVED_BUILDING
        p[i, 0] = x
        p[i, 1] = y
        p[i, 2] = z
        moved[i] = code


def _half_planes(footprints: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Outward edge normals (nb, V, 2) and offsets (nb, V) of convex CCW footprints, padded
    with always-true rows, so that a point is inside iff normal . p <= offset on every row."""
    width = max((len(f) for f in footprints), default=1)
    normals = np.zeros((len(footprints), width, 2))
    offsets = np.zeros((len(footprints), width))
    for j, f in enumerate(footprints):
        edges = np.roll(f, -1, axis=0) - f
        normals[j, :len(f)] = np.column_stack([edges[:, 1], -edges[:, 0]])
        offsets[j, :len(f)] = np.einsum("ij,ij->i", normals[j, :len(f)], f)
    return normals, offsets


class TargetGuard:
    """Clips targets against one city; counts and reports every clip."""

    def __init__(self, spec: MissionSpec, min_altitude: float = 0.5, max_altitude: float | None = None,
                 footprint_margin: float = 0.0, warn: bool = True) -> None:
        city = spec.city
        clearance = spec.clearance
        if max_altitude is None:
            max_altitude = city.tallest + clearance + 10.0
        if not (np.isfinite(min_altitude) and np.isfinite(max_altitude) and 0.0 <= min_altitude < max_altitude):
            raise ConfigError("guard.min_altitude", f"needs 0 <= min_altitude < max_altitude, got "
                                                    f"{min_altitude!r}, {max_altitude!r}")
        if max_altitude < city.tallest + clearance:
            raise ConfigError("guard.max_altitude", f"must be >= tallest roof + clearance = "
                                                    f"{city.tallest + clearance:g} m, got {max_altitude!r}")
        self.city = city
        self.clearance = float(clearance)
        self.min_altitude = float(min_altitude)
        self.max_altitude = float(max_altitude)
        self.warn = warn
        self._box = map_box(spec)
        polys = [b.polygon.buffer(footprint_margin, join_style="mitre") if footprint_margin > 0 else b.polygon
                 for b in city.buildings]
        self._bounds = np.array([p.bounds for p in polys], dtype=float).reshape(-1, 4)
        self._roof = np.array([b.height for b in city.buildings], dtype=float) + clearance
        # footprints are convex (City.validate), and so are their mitred buffers
        self._normals, self._offsets = _half_planes(
            [np.asarray(p.exterior.coords[:-1]) if p.exterior.is_ccw else np.asarray(p.exterior.coords[:-1])[::-1]
             for p in polys])
        self.reset(0)

    def reset(self, n_agents: int) -> None:
        """Zero the counters for a swarm of `n_agents`."""
        self.clipped = np.zeros(n_agents, dtype=np.int64)          # per drone: targets moved
        self.clipped_by = {rule: np.zeros(n_agents, dtype=np.int64) for rule in RULES}
        self._warned = np.zeros(n_agents, dtype=bool)

    def apply(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(cleaned (n, 3) copy, (n,) bool moved) for finite target positions (m)."""
        p = np.array(positions, dtype=float)
        n = p.shape[0]
        if self.clipped.shape[0] != n:
            self.reset(n)
        original = p.copy()
        codes = np.zeros(n, dtype=np.int8)
        _guard_kernel(p, self._box, self.min_altitude, self.max_altitude, self._bounds,
                      self._normals, self._offsets, self._roof, codes)
        if not codes.any():
            return p, codes.astype(bool)
        by_map = (codes & MOVED_MAP) != 0
        by_alt = (codes & MOVED_ALTITUDE) != 0
        by_building = (codes & MOVED_BUILDING) != 0
        moved = by_map | by_alt | by_building
        if moved.any():
            self.clipped += moved
            for rule, mask in zip(RULES, (by_map, by_alt, by_building)):
                self.clipped_by[rule] += mask
            if self.warn:
                for i in np.flatnonzero(moved & ~self._warned):
                    rules = [r for r, m in zip(RULES, (by_map, by_alt, by_building)) if m[i]]
                    warnings.warn(f"drone {i}: target {np.round(original[i], 3).tolist()} m moved to "
                                  f"{np.round(p[i], 3).tolist()} m ({', '.join(rules)}); further clips of this "
                                  "drone are counted in TargetGuard.clipped without a warning",
                                  RuntimeWarning, stacklevel=3)
            self._warned |= moved
        return p, moved

    def report(self) -> str:
        """One line per drone that was clipped, or a line saying none was."""
        if not self.clipped.any():
            return "target guard: no target clipped"
        lines = [f"target guard: {int(self.clipped.sum())} targets clipped"]
        for i in np.flatnonzero(self.clipped):
            rules = ", ".join(f"{r} {int(self.clipped_by[r][i])}" for r in RULES if self.clipped_by[r][i])
            lines.append(f"  drone {i}: {int(self.clipped[i])} ({rules})")
        return "\n".join(lines)
