"""A city is data: a frozen dataclass that round-trips to JSON exactly.

Map frame: ENU, origin at the map's south-west corner, x in [0, L1], y in [0, L2], metres.
The search space chi_free is the ground minus the buildings' footprints.

Buildings normally stand apart (the generator keeps at least a street width between any two).
The exception is a building complex: buildings sharing a `complex_id` may touch along their
walls, so that together they can close a ring around an enclosed courtyard, free ground that
no street reaches.

`City.buildings` are always convex prisms: what MuJoCo collides, the camera's occlusion
kernel clips against and the planners steer around. A city imported from real footprints
(`urbansim.realcity`) also keeps each building's true polygon, holes included, as an
`Outline`; its convex parts in `City.buildings` are derived from it by
`urbansim.convex.convex_parts` (`City.from_outlines`), and `City.validate` checks that
they cover the polygon exactly. Outlines and their provenance (`CitySource`) are written to
JSON only when present, so generated cities keep their old files.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from functools import cached_property
from pathlib import Path
from typing import Any, Sequence

import shapely
from shapely.geometry import Polygon, box
from shapely.geometry.base import BaseGeometry

from urbansim.config import reject_unknown
from urbansim.convex import convex_parts
from urbansim.errors import ConfigError
from urbansim.limits import load_json, parse_json

JSON_FORMAT = "urbansim.city/1"
MAX_CITY_EXTENT = 2000.0    # m, the longest map side a city may have (the sensing grid scales with it)
MAX_CITY_BUILDINGS = 10000  # buildings in one city (for an imported city: convex parts)
MAX_FOOTPRINT_VERTICES = 1000  # vertices of one building's footprint
HEIGHT_RULES = ("height", "levels", "default")  # how an outline's height was found (urbansim.realcity)
CITY_KEYS = ("format", "name", "extent", "seed", "params", "buildings", "source", "outlines")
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
    height_profile: str = "uniform"       # how heights are drawn: "uniform" or "skewed" (citygen)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        # written only when not the default, so files of uniform cities keep their old form
        if out["height_profile"] == "uniform":
            del out["height_profile"]
        return out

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


Ring = tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class Outline:
    """One real building: its true footprint polygon (holes kept) and its height.

    `parts` index the convex prisms in `City.buildings` that stand for it (their union is
    the polygon); `height_rule` says which rule of `urbansim.realcity` gave the height
    ("height": a height tag, "levels": building levels x the level height, "default").
    """

    exterior: Ring                         # counter-clockwise (x, y) vertices, m, not closed
    height: float                          # m above ground
    parts: tuple[int, ...]                 # indices into City.buildings
    holes: tuple[Ring, ...] = ()           # clockwise rings of courtyards, m
    height_rule: str = "default"
    source_id: str | None = None           # e.g. "way/123", "relation/7", "feature/4"

    @cached_property
    def polygon(self) -> Polygon:
        return Polygon(self.exterior, self.holes)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"exterior": [list(v) for v in self.exterior]}
        if self.holes:
            out["holes"] = [[list(v) for v in ring] for ring in self.holes]
        out |= {"height": self.height, "height_rule": self.height_rule, "parts": list(self.parts)}
        if self.source_id is not None:
            out["source_id"] = self.source_id
        return out

    @classmethod
    def from_dict(cls, data: Any, where: str = "outline") -> "Outline":
        if not isinstance(data, dict):
            raise ConfigError(where, "must be an object {exterior, holes, height, height_rule, parts}")
        reject_unknown(data, ("exterior", "holes", "height", "height_rule", "parts", "source_id"), where)
        try:
            exterior = tuple((float(x), float(y)) for x, y in data["exterior"])
            holes = tuple(tuple((float(x), float(y)) for x, y in ring) for ring in data.get("holes", ()))
            height = float(data["height"])
            parts = data["parts"]
            if not isinstance(parts, list) or not all(isinstance(k, int) and not isinstance(k, bool) for k in parts):
                raise TypeError(f"parts must be a list of building indices, got {parts!r}")
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(where, f"needs 'exterior' [[x, y], ...], 'height' (m) and 'parts' [i, ...]: {exc}") from None
        rule = data.get("height_rule", "default")
        if rule not in HEIGHT_RULES:
            raise ConfigError(f"{where}.height_rule", f"must be one of {', '.join(HEIGHT_RULES)}, got {rule!r}")
        source_id = data.get("source_id")
        if source_id is not None and not isinstance(source_id, str):
            raise ConfigError(f"{where}.source_id", f"must be a text or null, got {source_id!r}")
        return cls(exterior=exterior, height=height, parts=tuple(parts), holes=holes, height_rule=rule,
                   source_id=source_id)


@dataclass(frozen=True)
class CitySource:
    """Where an imported city's footprints came from and how they were put on the map.

    The map frame is `crs` (a local transverse Mercator, metres) shifted by `origin`: map
    (x, y) is the point `crs` writes (x + origin[0], y + origin[1]). `bbox` is the lon/lat
    box (WGS84) the map covers; `cleaning` counts what the import changed.
    """

    format: str                                   # "osm" or "geojson"
    file: str                                     # the file's name
    crs: str                                      # PROJ string of the local metric frame
    bbox: tuple[float, float, float, float]       # (min lon, min lat, max lon, max lat), deg
    origin: tuple[float, float]                   # m in `crs`: the map's (0, 0), the bbox's south-west
    attribution: str
    source_crs: str = "EPSG:4326"
    options: tuple[tuple[str, float], ...] = ()   # the import options that shaped the city
    cleaning: tuple[tuple[str, int], ...] = ()    # what the import changed, counted

    def to_dict(self) -> dict[str, Any]:
        return {"format": self.format, "file": self.file, "crs": self.crs, "source_crs": self.source_crs,
                "bbox": list(self.bbox), "origin": list(self.origin), "attribution": self.attribution,
                "options": dict(self.options), "cleaning": dict(self.cleaning)}

    @classmethod
    def from_dict(cls, data: Any, where: str = "source") -> "CitySource":
        if not isinstance(data, dict):
            raise ConfigError(where, "must be an object {format, file, crs, bbox, origin, attribution}")
        reject_unknown(data, [f.name for f in fields(cls)], where)
        try:
            bbox = tuple(float(v) for v in data["bbox"])
            origin = tuple(float(v) for v in data["origin"])
            if len(bbox) != 4 or len(origin) != 2:
                raise ValueError("bbox needs 4 numbers and origin 2")
            text = {k: data[k] for k in ("format", "file", "crs", "attribution")}
            if not all(isinstance(v, str) for v in text.values()):
                raise TypeError("format, file, crs and attribution must be texts")
            options = tuple((str(k), float(v)) for k, v in dict(data.get("options", {})).items())
            cleaning = tuple((str(k), int(v)) for k, v in dict(data.get("cleaning", {})).items())
            source_crs = str(data.get("source_crs", "EPSG:4326"))
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(where, f"malformed source: {exc}") from None
        return cls(bbox=bbox, origin=origin, options=options, cleaning=cleaning,  # type: ignore[arg-type]
                   source_crs=source_crs, **text)


@dataclass(frozen=True)
class City:
    """A map extent, its buildings, and where they came from."""

    name: str
    extent: tuple[float, float]           # (L1, L2), m
    buildings: tuple[Building, ...]
    params: CityParams | None = None      # None for hand-made cities
    seed: int | None = None
    outlines: tuple[Outline, ...] = ()    # true footprints of an imported city (buildings are their parts)
    source: CitySource | None = None      # provenance of an imported city

    @classmethod
    def from_outlines(cls, name: str, extent: tuple[float, float],
                      outlines: Sequence[tuple[Polygon, float, str, str | None]],
                      source: CitySource | None = None) -> "City":
        """A city of true footprints: (polygon, height m, height rule, source id) each.

        Each polygon is split into convex parts (`urbansim.convex.convex_parts`), which
        become `City.buildings` in outline order. Outlines that touch (shared walls) and
        the parts of one outline form a building complex, the only buildings that may touch.
        The city is validated.
        """
        polys = [p for p, _, _, _ in outlines]
        touching = _components(polys)
        parts_of = [convex_parts(p) for p in polys]
        sizes: dict[int, int] = {}
        for k, c in enumerate(touching):
            sizes[c] = sizes.get(c, 0) + len(parts_of[k])
        ids: dict[int, int] = {}
        buildings: list[Building] = []
        made: list[Outline] = []
        for k, ((poly, height, rule, source_id), parts) in enumerate(zip(outlines, parts_of)):
            c = touching[k]
            cid = ids.setdefault(c, len(ids)) if sizes[c] > 1 else None
            first = len(buildings)
            buildings += [Building(footprint=part, height=float(height), complex_id=cid) for part in parts]
            exterior = poly.exterior if poly.exterior.is_ccw else poly.exterior.reverse()
            holes = tuple(tuple((float(x), float(y)) for x, y in (r.reverse() if r.is_ccw else r).coords[:-1])
                          for r in poly.interiors)
            made.append(Outline(exterior=tuple((float(x), float(y)) for x, y in exterior.coords[:-1]),
                                height=float(height), parts=tuple(range(first, len(buildings))), holes=holes,
                                height_rule=rule, source_id=source_id))
        city = cls(name=name, extent=(float(extent[0]), float(extent[1])), buildings=tuple(buildings),
                   outlines=tuple(made), source=source)
        city.validate()
        return city

    # -- geometry ---------------------------------------------------------------------
    @cached_property
    def map_polygon(self) -> Polygon:
        return box(0.0, 0.0, self.extent[0], self.extent[1])

    @cached_property
    def footprints(self) -> BaseGeometry:
        """Union of all building footprints (of the true polygons, where the city has them)."""
        if self.outlines:
            return shapely.union_all([o.polygon for o in self.outlines])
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
        } | ({} if self.source is None else {"source": self.source.to_dict()}) | (
            {"outlines": [o.to_dict() for o in self.outlines]} if self.outlines else {})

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
        raw_outlines = data.get("outlines", [])
        if not isinstance(raw_outlines, list):
            raise ConfigError(f"{where}.outlines", "must be a list of {exterior, holes, height, parts}")
        if len(raw_outlines) > MAX_CITY_BUILDINGS:  # each outline has at least one building
            raise ConfigError(f"{where}.outlines", f"at most {MAX_CITY_BUILDINGS} outlines, got {len(raw_outlines)}")
        source = data.get("source")
        city = cls(
            name=str(data.get("name", "custom")),
            extent=extent,  # type: ignore[arg-type]
            buildings=buildings,
            params=None if params is None else CityParams.from_dict(params),
            seed=seed,
            outlines=tuple(Outline.from_dict(o, f"{where}.outlines[{i}]") for i, o in enumerate(raw_outlines)),
            source=None if source is None else CitySource.from_dict(source, f"{where}.source"),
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
        complex (same `complex_id`), which may touch but not overlap. Outlines, where
        present: valid polygons of positive area and height, each building the part of
        exactly one outline, at the outline's height, and each outline's parts covering
        its polygon exactly.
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
        if self.outlines:
            self._validate_outlines(where)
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


    def _validate_outlines(self, where: str) -> None:
        owner = [-1] * len(self.buildings)
        for i, o in enumerate(self.outlines):
            name = f"{where}.outlines[{i}]"
            rings = (o.exterior, *o.holes)
            if any(len(r) < 3 for r in rings) or not all(math.isfinite(c) for r in rings for v in r for c in v):
                raise ConfigError(f"{name}.exterior", "every ring needs at least 3 finite (x, y) vertices in metres")
            if not (math.isfinite(o.height) and o.height > 0):
                raise ConfigError(f"{name}.height", f"must be a finite height > 0 m, got {o.height!r}")
            poly = o.polygon
            if not poly.is_valid or poly.area <= 1e-9:
                raise ConfigError(name, "must be a valid polygon (holes inside, no self-intersections) "
                                        "with positive area")
            if not poly.exterior.is_ccw or any(r.is_ccw for r in poly.interiors):
                raise ConfigError(name, "the exterior must run counter-clockwise and the holes clockwise")
            if not o.parts:
                raise ConfigError(f"{name}.parts", "needs at least one convex part")
            for k in o.parts:
                if not 0 <= k < len(self.buildings):
                    raise ConfigError(f"{name}.parts", f"building index {k} out of range 0..{len(self.buildings) - 1}")
                if owner[k] >= 0:
                    raise ConfigError(f"{name}.parts", f"building {k} is already a part of outline {owner[k]}")
                owner[k] = i
                if self.buildings[k].height != o.height:
                    raise ConfigError(f"{where}.buildings[{k}].height",
                                      f"must equal its outline's height {o.height} m, got {self.buildings[k].height}")
            union = shapely.union_all([self.buildings[k].polygon for k in o.parts])
            if union.symmetric_difference(poly).area > 1e-6 * poly.area + 1e-9:
                raise ConfigError(f"{name}.parts", "the convex parts must cover the outline's polygon exactly")
        if -1 in owner:
            raise ConfigError(f"{where}.buildings[{owner.index(-1)}]",
                              "belongs to no outline; in a city with outlines every building is a part of one")


def _components(polys: Sequence[Polygon]) -> list[int]:
    """Connected components of the polygons that touch or overlap: a label per polygon."""
    label = list(range(len(polys)))

    def find(i: int) -> int:
        while label[i] != i:
            label[i] = label[label[i]]
            i = label[i]
        return i

    if polys:
        left, right = shapely.STRtree(polys).query(polys, predicate="intersects")
        for i, j in zip(left.tolist(), right.tolist()):
            a, b = find(i), find(j)
            if a != b:
                label[max(a, b)] = min(a, b)
    return [find(i) for i in range(len(polys))]


def _bad_building(where: str, index: int) -> Building:
    raise ConfigError(f"{where}.buildings[{index}]", "must be an object {footprint, height}")
