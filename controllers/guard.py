"""Keep targets flyable: inside the map, above roofs, below the ceiling; never silently.

`TargetGuard.apply(positions)` returns cleaned (n, 3) targets and the (n,) mask of drones
whose target it moved. Rules, in order:
1. x, y clipped to the map minus `margin` (m);
2. z clipped to [`min_altitude`, `max_altitude`] (m);
3. a target inside a building's footprint (grown by `footprint_margin`) and below its
   roof + `clearance` is raised to roof + `clearance`.
Every clip is counted per drone in `clipped` (and per rule in `clipped_by`), and the first
clip of each drone emits one `RuntimeWarning` naming the drone, the target and the rule.
`report()` summarises the counts.
"""

from __future__ import annotations

import warnings

import numpy as np
import shapely

from urbansim import defaults
from urbansim.city import City
from urbansim.errors import ConfigError

RULES = ("map", "altitude", "building")


class TargetGuard:
    """Clips targets against one city; counts and reports every clip."""

    def __init__(self, city: City, margin: float = 1.0, clearance: float = defaults.ROOF_CLEARANCE,
                 min_altitude: float = 0.5, max_altitude: float | None = None,
                 footprint_margin: float = 0.0, warn: bool = True) -> None:
        l1, l2 = city.extent
        if not (0.0 <= margin < min(l1, l2) / 2):
            raise ConfigError("guard.margin", f"must be in [0, {min(l1, l2) / 2:g}) m, got {margin!r}")
        if not (np.isfinite(clearance) and clearance >= 0):
            raise ConfigError("guard.clearance", f"must be a finite number >= 0 m, got {clearance!r}")
        if max_altitude is None:
            max_altitude = city.tallest + clearance + 10.0
        if not (np.isfinite(min_altitude) and np.isfinite(max_altitude) and 0.0 <= min_altitude < max_altitude):
            raise ConfigError("guard.min_altitude", f"needs 0 <= min_altitude < max_altitude, got "
                                                    f"{min_altitude!r}, {max_altitude!r}")
        if max_altitude < city.tallest + clearance:
            raise ConfigError("guard.max_altitude", f"must be >= tallest roof + clearance = "
                                                    f"{city.tallest + clearance:g} m, got {max_altitude!r}")
        self.city = city
        self.margin = float(margin)
        self.clearance = float(clearance)
        self.min_altitude = float(min_altitude)
        self.max_altitude = float(max_altitude)
        self.warn = warn
        self._lo = np.array([margin, margin])
        self._hi = np.array([l1 - margin, l2 - margin])
        polys = [b.polygon.buffer(footprint_margin, join_style="mitre") if footprint_margin > 0 else b.polygon
                 for b in city.buildings]
        self._polys = polys
        self._bounds = np.array([p.bounds for p in polys]).reshape(-1, 4)
        self._roof = np.array([b.height for b in city.buildings]) + clearance
        self._exact = np.array([not (b.is_axis_aligned_box and footprint_margin == 0) for b in city.buildings],
                               dtype=bool)
        for p in polys:
            shapely.prepare(p)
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
        xy = np.clip(p[:, :2], self._lo, self._hi)
        by_map = (xy != p[:, :2]).any(axis=1)
        p[:, :2] = xy
        z = np.clip(p[:, 2], self.min_altitude, self.max_altitude)
        by_alt = z != p[:, 2]
        p[:, 2] = z
        by_building = np.zeros(n, dtype=bool)
        if len(self._polys):
            b = self._bounds
            x, y = p[:, 0:1], p[:, 1:2]
            inside = (x >= b[:, 0]) & (x <= b[:, 2]) & (y >= b[:, 1]) & (y <= b[:, 3])   # (n, nb)
            low = p[:, 2:3] < self._roof
            cand = inside & low
            if cand.any():
                for i, j in zip(*np.nonzero(cand)):
                    if self._exact[j] and not shapely.intersects_xy(self._polys[j], p[i, 0], p[i, 1]):
                        continue
                    if p[i, 2] < self._roof[j]:
                        p[i, 2] = self._roof[j]
                        by_building[i] = True
                # a raise may exceed the ceiling only if a roof does; the ceiling is above all roofs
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
