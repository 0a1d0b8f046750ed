"""A city is data: a frozen dataclass that round-trips to JSON exactly.

Map frame: ENU, origin at the map's south-west corner, x in [0, L1], y in [0, L2], metres.
The search space chi_free is the ground minus the buildings' footprints.

Buildings normally stand apart (the generator keeps at least a street width between any two).
The exception is a building complex: buildings sharing a `complex_id` may touch along their
walls, so that together they can close a ring around an enclosed courtyard, free ground that
no street reaches.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from functools import cached_property
from pathlib import Path
from typing import Any

import shapely
from shapely.geometry import Polygon, box
from shapely.geometry.base import BaseGeometry

from urbansim.config import reject_unknown
from urbansim.errors import ConfigError
from urbansim.limits import load_json, parse_json

JSON_FORMAT = "urbansim.city/1"
MAX_CITY_EXTENT = 2000.0    # m, the longest map side a city may have (the sensing grid scales with it)
MAX_CITY_BUILDINGS = 10000  # buildings in one city
MAX_FOOTPRINT_VERTICES = 1000  # vertices of one building's footprint
CITY_KEYS = ("format", "name", "extent", "seed", "params", "buildings")
BUILDING_KEYS = ("footprint", "height", "complex_id")


@dataclass(frozen=True)
class Building:
    """A prism: a convex footprint polygon extruded from the ground to `height`.

    `complex_id` groups buildings that are one built complex (e.g. the four wings around a
    courtyard): members of one complex may touch each other, never overlap.
    """

    footprint: tuple[tuple[float, float], ...]  # counter-clockwise (x, y) vertices, m
    height: float  # m above ground
    complex_id: int | None = None  # buildings with the same id may share walls

    @cached_property
    def polygon(self) -> Polygon:
        return Polygon(self.footprint)

    @cached_property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the footprint, m."""
        return self.polygon.bounds

    @cached_property
    def is_axis_aligned_box(self) -> bool:
        return len(self.footprint) == 4 and math.isclose(
            self.polygon.area, box(*self.bounds).area, rel_tol=1e-12, abs_tol=1e-12)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"footprint": [list(v) for v in self.footprint], "height": self.height}
        # written only when set, so files of cities without complexes keep their old form
        if self.complex_id is not None:
            out["complex_id"] = self.complex_id
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "building") -> "Building":
        reject_unknown(data, BUILDING_KEYS, where)
        raw = data.get("footprint")
        if isinstance(raw, list) and len(raw) > MAX_FOOTPRINT_VERTICES:
            raise ConfigError(f"{where}.footprint", f"at most {MAX_FOOTPRINT_VERTICES} vertices, got {len(raw)}")
        try:
            footprint = tuple((float(x), float(y)) for x, y in data["footprint"])
            height = float(data["height"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(where, f"needs 'footprint' [[x, y], ...] and 'height' (m): {exc}") from None
        complex_id = data.get("complex_id")
        if complex_id is not None and (not isinstance(complex_id, int) or isinstance(complex_id, bool)):
            raise ConfigError(f"{where}.complex_id", f"must be an integer or null, got {complex_id!r}")
        return cls(footprint=footprint, height=height, complex_id=complex_id)


@dataclass(frozen=True)
class CityParams:
    """The generator parameters a city was made from (kept for provenance and re-generation).

    `urbansim.citygen.generate_city(params, seed)` turns these into a `City`; it documents
    the ranges each field accepts.
    """

    extent: tuple[float, float]           # (L1, L2) map size, m
    n_buildings: int                      # exact number of buildings (courtyard wings included)
    height_range: tuple[float, float]     # (lowest, tallest) building height, m; one is the tallest
    street_width: float = 6.0             # m, minimum gap between buildings (>= 4 m)
    layout: str = "grid"                  # "grid", or "mixed" (districts of different classes)
    courtyards: int = 0                   # enclosed courtyards, each a ring of 4 touching buildings
    short_height_range: tuple[float, float] | None = None  # m, short districts of "mixed"; None: derived

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "CityParams":
        if not isinstance(data, dict):
            raise ConfigError("params", f"must be an object of generator parameters or null, got {data!r}")
        reject_unknown(data, [f.name for f in fields(cls)], "params")
        try:
            kwargs = dict(data)
            kwargs["extent"] = tuple(float(v) for v in data["extent"])
            kwargs["height_range"] = tuple(float(v) for v in data["height_range"])
            kwargs["n_buildings"] = int(data["n_buildings"])
            if "street_width" in data:
                kwargs["street_width"] = float(data["street_width"])
            if "courtyards" in data:
                kwargs["courtyards"] = int(data["courtyards"])
            if data.get("short_height_range") is not None:
                kwargs["short_height_range"] = tuple(float(v) for v in data["short_height_range"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError("params", f"malformed generator parameters: {exc}") from None
        return cls(**kwargs)


@dataclass(frozen=True)
class City:
    """A map extent, its buildings, and where they came from."""

    name: str
    extent: tuple[float, float]           # (L1, L2), m
    buildings: tuple[Building, ...]
    params: CityParams | None = None      # None for hand-made cities
    seed: int | None = None

    # -- geometry ---------------------------------------------------------------------
    @cached_property
    def map_polygon(self) -> Polygon:
        return box(0.0, 0.0, self.extent[0], self.extent[1])

    @cached_property
    def footprints(self) -> BaseGeometry:
        """Union of all building footprints."""
        return shapely.union_all([b.polygon for b in self.buildings])

    @cached_property
    def free_space(self) -> BaseGeometry:
        """chi_free: the ground inside the map that no building stands on."""
        return self.map_polygon.difference(self.footprints)

    @property
    def free_area(self) -> float:
        return float(self.free_space.area)

    @property
    def map_area(self) -> float:
        return self.extent[0] * self.extent[1]

    @property
    def tallest(self) -> float:
        return max((b.height for b in self.buildings), default=0.0)

    @property
    def lowest(self) -> float:
        """Height of the lowest building, m (0 for a city without buildings)."""
        return min((b.height for b in self.buildings), default=0.0)

    @cached_property
    def courtyards(self) -> tuple[Polygon, ...]:
        """Enclosed courtyards: parts of chi_free that do not touch the map edge.

        Disjoint convex buildings cannot enclose ground, so these only occur inside building
        complexes. A drone at the sensing altitude can reach them only by flying over a roof.
        """
        free = self.free_space
        parts = list(getattr(free, "geoms", [free]))
        edge = self.map_polygon.exterior
        return tuple(p for p in parts
                     if isinstance(p, Polygon) and p.area > 1e-9 and p.distance(edge) > 1e-9)

    # -- JSON -------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": JSON_FORMAT,
            "name": self.name,
            "extent": list(self.extent),
            "seed": self.seed,
            "params": None if self.params is None else self.params.to_dict(),
            "buildings": [b.to_dict() for b in self.buildings],
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)

    @classmethod
    def from_dict(cls, data: Any, where: str = "city") -> "City":
        if not isinstance(data, dict):
            raise ConfigError(where, "must be a JSON object with 'extent' and 'buildings'")
        # a key the schema does not know would be silently ignored: refuse it instead
        reject_unknown(data, CITY_KEYS, where)
        if data.get("format", JSON_FORMAT) != JSON_FORMAT:
            raise ConfigError(f"{where}.format", f"expected {JSON_FORMAT!r}, got {data.get('format')!r}")
        try:
            extent = tuple(float(v) for v in data["extent"])
        except (KeyError, TypeError, ValueError):
            raise ConfigError(f"{where}.extent", f"needs [L1, L2] in metres, got {data.get('extent')!r}") from None
        if len(extent) != 2:
            raise ConfigError(f"{where}.extent", f"needs exactly two numbers [L1, L2], got {len(extent)}")
        raw_buildings = data.get("buildings")
        if not isinstance(raw_buildings, list):
            raise ConfigError(f"{where}.buildings", "must be a list of {footprint, height}")
        if len(raw_buildings) > MAX_CITY_BUILDINGS:  # before one Building is made
            raise ConfigError(f"{where}.buildings", f"at most {MAX_CITY_BUILDINGS} buildings, got {len(raw_buildings)}")
        buildings = tuple(Building.from_dict(b, f"{where}.buildings[{i}]") if isinstance(b, dict)
                          else _bad_building(where, i) for i, b in enumerate(raw_buildings))
        params = data.get("params")
        seed = data.get("seed")
        if seed is not None and not isinstance(seed, int):
            raise ConfigError(f"{where}.seed", f"must be an integer or null, got {seed!r}")
        city = cls(
            name=str(data.get("name", "custom")),
            extent=extent,  # type: ignore[arg-type]
            buildings=buildings,
            params=None if params is None else CityParams.from_dict(params),
            seed=seed,
        )
        city.validate(where)
        return city

    @classmethod
    def from_json(cls, text: str, where: str = "city") -> "City":
        return cls.from_dict(parse_json(text, where), where)

    @classmethod
    def load(cls, path: str | Path) -> "City":
        """A city JSON file, bounded in size and nesting (`urbansim.limits`)."""
        return cls.from_dict(load_json(path, "city file"), where=str(path))

    # -- validation -------------------------------------------------------------------
    def validate(self, where: str = "city", min_street_width: float = 0.0) -> None:
        """Raise `ConfigError` unless the city is geometrically sound.

        Checks: positive finite extent; every footprint a convex, counter-clockwise,
        non-degenerate polygon inside the map; positive finite heights; footprints
        pairwise disjoint and at least `min_street_width` (m) apart, except members of one
        complex (same `complex_id`), which may touch but not overlap.
        """
        l1, l2 = self.extent
        # the bounds come before any geometry: a huge map or building list would exhaust memory
        if not all(math.isfinite(v) and 0 < v <= MAX_CITY_EXTENT for v in (l1, l2)):
            raise ConfigError(f"{where}.extent", f"must be two lengths in (0, {MAX_CITY_EXTENT:g}] m, "
                                                 f"got {list(self.extent)}")
        if len(self.buildings) > MAX_CITY_BUILDINGS:
            raise ConfigError(f"{where}.buildings", f"at most {MAX_CITY_BUILDINGS} buildings, got {len(self.buildings)}")
        map_poly = self.map_polygon
        for i, b in enumerate(self.buildings):
            name = f"{where}.buildings[{i}]"
            if len(b.footprint) < 3 or not all(math.isfinite(c) for v in b.footprint for c in v):
                raise ConfigError(f"{name}.footprint", "needs at least 3 finite (x, y) vertices in metres")
            if not (math.isfinite(b.height) and b.height > 0):
                raise ConfigError(f"{name}.height", f"must be a finite height > 0 m, got {b.height!r}")
            poly = b.polygon
            if not poly.is_valid or poly.area <= 1e-9:
                raise ConfigError(f"{name}.footprint", "must be a simple polygon with positive area")
            if not poly.exterior.is_ccw:
                raise ConfigError(f"{name}.footprint", "vertices must be counter-clockwise")
            if not math.isclose(poly.area, poly.convex_hull.area, rel_tol=1e-9):
                raise ConfigError(f"{name}.footprint", "must be convex")
            if not map_poly.buffer(1e-9).contains(poly):
                raise ConfigError(f"{name}.footprint",
                                  f"must lie inside the map [0, {l1}] x [0, {l2}] m")
        polys = [b.polygon for b in self.buildings]
        tree = shapely.STRtree(polys)
        gap = max(min_street_width, 0.0)
        for i, poly in enumerate(polys):
            for j in tree.query(poly.buffer(gap - 1e-9) if gap > 0 else poly):
                if j <= i:
                    continue
                cid = self.buildings[i].complex_id
                if cid is not None and cid == self.buildings[j].complex_id:
                    # shared walls give an intersection of zero area up to rounding
                    if poly.intersects(polys[j]) and poly.intersection(polys[j]).area > 1e-9:
                        raise ConfigError(
                            f"{where}.buildings[{j}]",
                            f"overlaps building {i} of the same complex {cid}; "
                            "members of a complex may touch but not overlap")
                    continue
                distance = poly.distance(polys[j])
                overlap = poly.intersects(polys[j]) and poly.intersection(polys[j]).area > 0
                # touching walls are not disjoint: only a complex's members may share one
                if overlap or distance <= 1e-9 or distance < gap - 1e-9:
                    raise ConfigError(
                        f"{where}.buildings[{j}]",
                        f"overlaps or stands {distance:.3f} m from building {i}; buildings must be disjoint, "
                        f"not touching{f', and at least {gap:g} m apart' if gap > 0 else ''} (only members "
                        f"of one complex, the same complex_id, may share a wall)")


def _bad_building(where: str, index: int) -> Building:
    raise ConfigError(f"{where}.buildings[{index}]", "must be an object {footprint, height}")
