"""Real cities: building footprints from OpenStreetMap XML or GeoJSON, made a `City`.

`import_city(path, ImportConfig(...))` is a pure function of the file and the options. It
reads

* GeoJSON (RFC 7946: WGS84 longitude/latitude, degrees): a FeatureCollection, a Feature or
  a bare geometry; Polygon and MultiPolygon geometries (holes kept), the polygons of a
  GeometryCollection. Where any feature has a `building` property (an OSM-derived file) only
  features with `building` other than "no" are buildings; otherwise (a city's or Overture's
  footprint file) every polygon is one. Properties nested under `tags` (osmtogeojson) count.
* OpenStreetMap XML (the map's Export button, the API, Overpass `out geom`-less XML): closed
  ways tagged `building=*` and `type=multipolygon` relations tagged `building=*`, whose
  outer and inner member ways are joined into rings. Parsed with `defusedxml`, which
  refuses entity expansion and external references.

Map frame. Longitude/latitude are projected (pyproj) to a transverse Mercator centred on the
bbox's centre, scale 1 on the WGS84 ellipsoid: metres, x east and y north, true north at
the centre, scale error below 0.01 % in a 2 km map (UTM's zone meridian can be 3 degrees
away, turning grid north by up to ~2.5 degrees). The map rectangle is the axis-aligned
box around the projected bbox; its south-west corner is the origin (0, 0). `CitySource`
keeps the PROJ string, the bbox, the origin and the data's attribution in the city JSON.

The bbox is `ImportConfig.bbox`, else the file's own (OSM `<bounds>`, GeoJSON `bbox`),
else the buildings' extent plus `PAD` metres.

Heights (m), per building, the first rule that applies (the city JSON records which):

1. "height": the `height` tag, a number of metres, "12 m", "40 ft", "40'" or "12'6\"";
   OSM's height runs to the top of the roof, so `roof:height` is not added;
2. "levels": `building:levels` (or Overture's `num_floors`) x `level_height`, plus
   `roof:height`, or `roof:levels` x `level_height`, on top;
3. "default": `default_height`.

A building raised on `min_height` or `building:min_level` (an overhang, a bridge) still
stands on the ground here, a solid prism: nothing flies under it and no ground under it
counts as search space. A length tag that none of the forms above reads is an error.

Cleaning, in this order, each change counted in `ImportResult.summary_line()`: invalid
rings repaired with `shapely.make_valid`; coordinates snapped to a 1 cm grid (which keeps
every non-degenerate triangle of a footprint above 5e-5 m^2, so MuJoCo meshes never come
out flat; the map's sides are whole centimetres too, so a clipped wall lands on its edge);
buildings outside the map dropped and those across its edge clipped; pieces
under `min_area` dropped; overlapping buildings merged into one (the tallest one's height
and rule); holes under `min_area` filled. Buildings that only touch (shared walls) stay
apart, one building complex (`urbansim.city`). Each building's polygon is then split into
convex parts (`urbansim.convex`).

Bad input raises `ConfigError` with one line: a file that is neither GeoJSON nor OSM XML,
coordinates that are not lon/lat, no buildings in the bbox, a height that does not read,
a bbox whose map side exceeds `max_bbox_km`.
"""

from __future__ import annotations

import json
import math
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import shapely
from shapely.geometry import LineString, MultiLineString, Polygon, shape
from shapely.geometry.base import BaseGeometry

from urbansim.city import MAX_CITY_EXTENT, City, CitySource
from urbansim.limits import MAX_NESTING, check_nesting
from urbansim.config import Config, param
from urbansim.errors import ConfigError

OSM_ATTRIBUTION = "(c) OpenStreetMap contributors, ODbL"
IMPORT_SUFFIXES = (".osm", ".geojson")   # files every command takes as a city
MAX_FILE_BYTES = 256 * 2 ** 20           # a 2 km x 2 km OSM export is tens of MB
GRID = 0.01                              # m, the grid coordinates are snapped to
PAD = 10.0                               # m around the buildings when no bbox is known
OVERLAP_AREA = 1e-9                      # m^2 of shared area that makes two buildings one
_WGS84_NAMES = {"urn:ogc:def:crs:OGC:1.3:CRS84", "urn:ogc:def:crs:OGC::CRS84", "EPSG:4326",
                "urn:ogc:def:crs:EPSG::4326", "urn:ogc:def:crs:EPSG:6.6:4326"}
CLEANING_KEYS = ("read", "outside", "clipped", "repaired", "too_small", "merged", "holes_filled",
                 "incomplete", "not_buildings", "not_polygons", "raised_base", "kept", "parts")


@dataclass(frozen=True)
class ImportConfig(Config):
    """How a footprint file becomes a city: the map's box and the rules for heights."""

    bbox: str | None = param(None, optional=True, kind="str",
                             doc="map box 'min_lon,min_lat,max_lon,max_lat' in degrees (WGS84); "
                                 "none: the file's bounds, else the buildings' extent")
    level_height: float = param(3.0, "m", low=1.0, high=10.0, doc="height of one building level (building:levels)")
    default_height: float = param(10.0, "m", low=1.0, high=1000.0,
                                  doc="height of a building with neither a height nor a levels tag")
    min_area: float = param(4.0, "m^2", low=0.0, high=10000.0,
                            doc="buildings smaller than this are dropped, holes smaller than this filled")
    max_bbox_km: float = param(MAX_CITY_EXTENT / 1000, "km", low=0.0, low_open=True, high=MAX_CITY_EXTENT / 1000,
                               doc="longest map side accepted")

    def check(self) -> None:
        self.bbox_degrees()

    def bbox_degrees(self) -> tuple[float, float, float, float] | None:
        """The bbox as (min lon, min lat, max lon, max lat), or None."""
        if self.bbox is None:
            return None
        try:
            values = tuple(float(v) for v in self.bbox.split(","))
        except ValueError:
            values = ()
        if len(values) != 4:
            raise ConfigError("bbox", f"must be four numbers 'min_lon,min_lat,max_lon,max_lat', got {self.bbox!r}")
        return _check_bbox(values, "bbox")  # type: ignore[arg-type]


@dataclass(frozen=True)
class ImportResult:
    """The imported city and what cleaning did to the file's buildings."""

    city: City
    counts: dict[str, int] = field(default_factory=dict)
    heights: dict[str, int] = field(default_factory=dict)   # buildings per height rule

    def summary_line(self) -> str:
        c = self.counts
        parts = [f"read {c['read']} buildings, kept {c['kept']} as {c['parts']} convex parts"]
        parts += [f"{c[k]} {k.replace('_', ' ')}" for k in CLEANING_KEYS if k not in ("read", "kept", "parts")]
        heights = ", ".join(f"{self.heights.get(rule, 0)} by {rule}" for rule in ("height", "levels", "default"))
        return f"cleaning: {'; '.join(parts)}; heights: {heights}"


@dataclass
class _Raw:
    """One building as read: lon/lat polygon(s), its tags and where it came from."""

    geometry: BaseGeometry
    tags: dict[str, Any]
    source_id: str


@dataclass
class _Source:
    format: str
    buildings: list[_Raw]
    bbox: tuple[float, float, float, float] | None
    attribution: str
    counts: Counter


# -- reading -----------------------------------------------------------------------------

def import_city(path: str | Path, config: ImportConfig = ImportConfig(), name: str | None = None) -> ImportResult:
    """Read `path` (GeoJSON or OSM XML) and make it a validated `City` (see the module doc)."""
    config.validate()
    path = Path(path)
    source = _read(path)
    counts = Counter({k: 0 for k in CLEANING_KEYS}) + source.counts
    counts["read"] = len(source.buildings)
    where = str(path)
    if not source.buildings:
        raise ConfigError(where, "has no building footprints (GeoJSON polygons, or OSM ways and multipolygons "
                                 "tagged building=*)")
    geoms = np.array([b.geometry for b in source.buildings], dtype=object)
    _check_lonlat(geoms, source.buildings, where)
    bbox = config.bbox_degrees() or source.bbox or _padded_envelope(geoms)
    frame = _Frame(bbox)
    l1, l2 = frame.extent
    limit = config.max_bbox_km * 1000.0
    if max(l1, l2) > limit:
        raise ConfigError("bbox", f"makes a map of {l1:.0f} x {l2:.0f} m; at most {limit:.0f} m a side "
                                  f"(max_bbox_km {config.max_bbox_km:g}): give a smaller --bbox")
    # repaired where the file has them (a smooth projection keeps a ring valid or invalid)
    invalid = ~shapely.is_valid(geoms)
    geoms[invalid] = _polygonal(shapely.make_valid(geoms[invalid]))
    # cheap in degrees, before any projection: what lies wholly outside the box is dropped
    near = shapely.intersects(geoms, shapely.box(*bbox).buffer(1e-6))
    counts["outside"] += int((~near).sum())
    counts["repaired"] += int((invalid & near).sum())
    raws = [b for b, keep in zip(source.buildings, near) if keep]
    geoms = shapely.set_precision(frame.project(geoms[near]), GRID)
    clipped = _polygonal(shapely.intersection(geoms, shapely.box(0.0, 0.0, l1, l2)))
    before = shapely.area(geoms)
    after = shapely.area(clipped)
    counts["outside"] += int(((after <= 0) & (before > 0)).sum())
    counts["clipped"] += int(((after > 0) & (after < before - 1e-6)).sum())
    pieces, owner = shapely.get_parts(clipped, return_index=True)
    small = shapely.area(pieces) < max(config.min_area, 1e-6)
    # pieces snapping shrank to nothing count here too: they were under a square centimetre
    counts["too_small"] += int(small.sum()) + int((before <= 0).sum())
    pieces, owner = pieces[~small], owner[~small]
    if len(pieces) == 0:
        raise ConfigError(where, f"has no buildings inside the bbox {_bbox_text(bbox)} "
                                 f"(at least {config.min_area:g} m^2 each)")
    heights: dict[int, tuple[float, str]] = {}
    for k in np.unique(owner).tolist():
        h, rule, raised = _height(raws[k].tags, config, f"{where}: {raws[k].source_id}")
        heights[k] = (h, rule)
        counts["raised_base"] += raised
    polys, hs, rules, ids = _merge_overlaps(list(pieces), [heights[k] for k in owner.tolist()],
                                            [raws[k].source_id for k in owner.tolist()], counts)
    polys = [_fill_small_holes(p, config.min_area, counts) for p in polys]
    counts["kept"] = len(polys)
    meta = CitySource(format=source.format, file=path.name, crs=frame.crs, bbox=bbox, origin=frame.origin,
                      attribution=source.attribution,
                      options=(("level_height", config.level_height), ("default_height", config.default_height),
                               ("min_area", config.min_area)),
                      cleaning=tuple((k, int(counts[k])) for k in CLEANING_KEYS if k != "parts"))
    city = City.from_outlines(name or path.stem, frame.extent, list(zip(polys, hs, rules, ids)), meta)
    counts["parts"] = len(city.buildings)
    return ImportResult(city=city, counts={k: int(counts[k]) for k in CLEANING_KEYS}, heights=dict(Counter(rules)))


def is_geojson(path: str | Path) -> bool:
    """True iff `path` holds a GeoJSON object (not a city JSON file): a cheap sniff."""
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError:
        return False
    return head.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(b"{") and re.search(
        rb'"type"\s*:\s*"(FeatureCollection|Feature|Polygon|MultiPolygon)"', head) is not None


def _read(path: Path) -> _Source:
    where = str(path)
    try:
        size = path.stat().st_size
        if size <= MAX_FILE_BYTES:
            with open(path, "rb") as f:  # never past the bound: a device or a growing file has no honest size
                data = f.read(MAX_FILE_BYTES + 1)
            size = len(data)
        if size > MAX_FILE_BYTES:
            raise ConfigError(where, f"is larger than {MAX_FILE_BYTES // 2 ** 20} MiB, the most a footprint file "
                                     "may hold (cut a smaller area)")
    except OSError as exc:
        raise ConfigError(where, f"cannot read footprint file: {exc.strerror}") from None
    head = data[:4096].lstrip(b"\xef\xbb\xbf \t\r\n")
    if head.startswith((b"{", b"[")):
        return _read_geojson(data, where)
    if head.startswith(b"<"):
        return _read_osm(data, where)
    raise ConfigError(where, "is neither GeoJSON nor OpenStreetMap XML")


def _read_geojson(data: bytes, where: str) -> _Source:
    try:
        doc = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(where, f"is not valid JSON: {exc}") from None
    except RecursionError:
        raise ConfigError(where, f"is nested deeper than the parser can follow; at most {MAX_NESTING} levels of "
                                 "arrays and objects are allowed") from None
    check_nesting(doc, where)
    kind = doc.get("type") if isinstance(doc, dict) else None
    if kind == "FeatureCollection" and isinstance(doc.get("features"), list):
        features = doc["features"]
    elif kind == "Feature":
        features = [doc]
    elif kind in ("Polygon", "MultiPolygon", "GeometryCollection"):
        features = [{"type": "Feature", "geometry": doc, "properties": {}}]
    else:
        raise ConfigError(where, "is JSON but not GeoJSON (needs a FeatureCollection, Feature or Polygon)")
    crs = doc.get("crs")
    if crs is not None:  # the 2008 GeoJSON crs member; RFC 7946 dropped it
        name = crs.get("properties", {}).get("name") if isinstance(crs, dict) else None
        if name not in _WGS84_NAMES:
            raise ConfigError(where, f"declares crs {name!r}: coordinates must be WGS84 longitude/latitude "
                                     "(RFC 7946); reproject the file to EPSG:4326")
    counts: Counter = Counter()
    rows: list[tuple[BaseGeometry, dict[str, Any], str]] = []
    for i, feature in enumerate(features):
        if not isinstance(feature, dict) or feature.get("type") != "Feature":
            raise ConfigError(f"{where}: features[{i}]", "must be a GeoJSON Feature")
        geometry = feature.get("geometry")
        if geometry is None:
            counts["not_polygons"] += 1
            continue
        try:
            geom = shapely.force_2d(shape(geometry))
        except Exception as exc:  # shapely raises several kinds for malformed coordinates
            raise ConfigError(f"{where}: features[{i}]", f"malformed geometry: {exc}") from None
        polygonal = _polygonal(np.array([geom], dtype=object))[0]
        if polygonal.is_empty:
            counts["not_polygons"] += 1
            continue
        props = feature.get("properties") or {}
        if not isinstance(props, dict):
            props = {}
        tags = {**props, **props["tags"]} if isinstance(props.get("tags"), dict) else dict(props)
        fid = feature.get("id", tags.get("@id", tags.get("id")))
        rows.append((polygonal, tags, str(fid) if fid is not None else f"feature/{i}"))
    tagged = any("building" in tags for _, tags, _ in rows)
    buildings = []
    for geom, tags, fid in rows:
        if tagged and str(tags.get("building", "no")).lower() == "no":
            counts["not_buildings"] += 1
            continue
        buildings.append(_Raw(geom, tags, fid))
    bbox = None
    if isinstance(doc.get("bbox"), list) and len(doc["bbox"]) in (4, 6):
        b = doc["bbox"]
        half = len(b) // 2
        bbox = _check_bbox((b[0], b[1], b[half], b[half + 1]), f"{where}: bbox")
    attribution = next((doc[k] for k in ("attribution", "copyright", "license") if isinstance(doc.get(k), str)), None)
    if attribution is None:
        osm_like = any(re.fullmatch(r"(way|relation)/\d+", b.source_id) for b in buildings)
        attribution = OSM_ATTRIBUTION if osm_like else f"unknown: see the source of {Path(where).name}"
    return _Source("geojson", buildings, bbox, attribution, counts)


def _read_osm(data: bytes, where: str) -> _Source:
    import xml.etree.ElementTree as ET

    import defusedxml
    from defusedxml import ElementTree as SafeET

    try:
        root = SafeET.fromstring(data)
    except defusedxml.DefusedXmlException as exc:
        raise ConfigError(where, f"refused: the XML uses {type(exc).__name__.replace('Forbidden', '')} "
                                 "declarations, which OSM files never need") from None
    except ET.ParseError as exc:
        raise ConfigError(where, f"is not well-formed XML: {exc}") from None
    if root.tag != "osm":
        raise ConfigError(where, f"is XML but not OpenStreetMap XML (root <{root.tag}>, expected <osm>)")
    nodes: dict[str, tuple[float, float]] = {}
    for node in root.iter("node"):
        try:
            nodes[node.attrib["id"]] = (float(node.attrib["lon"]), float(node.attrib["lat"]))
        except (KeyError, ValueError):
            continue  # a deleted node (action="delete") has no position
    ways: dict[str, tuple[list[str], dict[str, str]]] = {}
    for way in root.iter("way"):
        ways[way.attrib.get("id", "")] = ([nd.attrib.get("ref", "") for nd in way.iter("nd")], _tags(way))
    counts: Counter = Counter()
    buildings: list[_Raw] = []
    used: set[str] = set()
    for rel in root.iter("relation"):
        tags = _tags(rel)
        if tags.get("type") != "multipolygon" or tags.get("building", "no") == "no":
            continue
        rid = f"relation/{rel.attrib.get('id', '?')}"
        rings: dict[str, list[LineString]] = {"outer": [], "inner": []}
        complete = True
        for member in rel.iter("member"):
            if member.attrib.get("type") != "way":
                continue
            ref = member.attrib.get("ref", "")
            line = _way_line(ways.get(ref), nodes)
            if line is None:
                complete = False
                break
            role = "inner" if member.attrib.get("role") == "inner" else "outer"
            rings[role].append(line)
            if role == "outer":
                used.add(ref)
        outers = _rings(rings["outer"]) if complete else None
        inners = _rings(rings["inner"]) if complete else None
        if not outers or inners is None:
            counts["incomplete"] += 1
            continue
        geom = shapely.union_all(outers)
        if inners:
            geom = geom.difference(shapely.union_all(inners))
        buildings.append(_Raw(geom, tags, rid))
    for wid, (refs, tags) in ways.items():
        if tags.get("building", "no") == "no" or wid in used:
            continue
        line = _way_line((refs, tags), nodes)
        if line is None or not line.is_closed or len(refs) < 4:
            counts["incomplete"] += 1
            continue
        buildings.append(_Raw(Polygon(line.coords), tags, f"way/{wid}"))
    bounds = root.find("bounds")
    bbox = None
    if bounds is not None:
        try:
            bbox = _check_bbox(tuple(float(bounds.attrib[k]) for k in ("minlon", "minlat", "maxlon", "maxlat")),
                               f"{where}: <bounds>")
        except (KeyError, ValueError):
            raise ConfigError(f"{where}: <bounds>", "needs numeric minlon, minlat, maxlon, maxlat") from None
    return _Source("osm", buildings, bbox, OSM_ATTRIBUTION, counts)


def _tags(element: Any) -> dict[str, str]:
    return {t.attrib["k"]: t.attrib.get("v", "") for t in element.iter("tag") if "k" in t.attrib}


def _way_line(way: tuple[list[str], dict[str, str]] | None, nodes: dict[str, tuple[float, float]]) -> LineString | None:
    """The way's node positions, or None where the way or one of its nodes is missing."""
    if way is None or len(way[0]) < 2 or any(ref not in nodes for ref in way[0]):
        return None
    return LineString([nodes[ref] for ref in way[0]])


def _rings(lines: list[LineString]) -> list[Polygon] | None:
    """Member ways joined end to end into closed rings; None if one stays open."""
    if not lines:
        return []
    merged = shapely.line_merge(MultiLineString(lines))
    out = []
    for line in getattr(merged, "geoms", [merged]):
        if not line.is_closed or len(line.coords) < 4:
            return None
        out.append(Polygon(line.coords))
    return out


# -- geometry ----------------------------------------------------------------------------

class _Frame:
    """The local metric frame of a lon/lat bbox (see the module doc)."""

    def __init__(self, bbox: tuple[float, float, float, float]) -> None:
        import pyproj

        lon0 = (bbox[0] + bbox[2]) / 2
        lat0 = (bbox[1] + bbox[3]) / 2
        self.crs = (f"+proj=tmerc +lat_0={lat0:.9f} +lon_0={lon0:.9f} +k=1 +x_0=0 +y_0=0 "
                    "+ellps=WGS84 +units=m +no_defs")
        self._to = pyproj.Transformer.from_crs("EPSG:4326", self.crs, always_xy=True)
        # the bbox's edges bend a little in the projection: its box comes from dense edges
        t = np.linspace(0.0, 1.0, 65)
        lon = np.concatenate([bbox[0] + t * (bbox[2] - bbox[0]), np.full(65, bbox[2]),
                              bbox[2] - t * (bbox[2] - bbox[0]), np.full(65, bbox[0])])
        lat = np.concatenate([np.full(65, bbox[1]), bbox[1] + t * (bbox[3] - bbox[1]),
                              np.full(65, bbox[3]), bbox[3] - t * (bbox[3] - bbox[1])])
        x, y = self._to.transform(lon, lat)
        self.origin = (float(np.min(x)), float(np.min(y)))
        # sides on the grid, rounded up: a clipped wall snapped to the grid (GEOS rounds
        # x * scale, as here) lands exactly on the map's edge, never past it
        scale = 1.0 / GRID
        self.extent = (math.ceil((float(np.max(x)) - self.origin[0]) * scale) / scale,
                       math.ceil((float(np.max(y)) - self.origin[1]) * scale) / scale)

    def project(self, geoms: np.ndarray) -> np.ndarray:
        ox, oy = self.origin

        def forward(coords: np.ndarray) -> np.ndarray:
            x, y = self._to.transform(coords[:, 0], coords[:, 1])
            return np.column_stack([np.asarray(x) - ox, np.asarray(y) - oy])

        return shapely.transform(geoms, forward)


def lonlat_to_map(source: CitySource, lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
    """(n, 2) map xy, m, of WGS84 lon/lat (deg) in an imported city's frame."""
    import pyproj

    to = pyproj.Transformer.from_crs(source.source_crs, source.crs, always_xy=True)
    x, y = to.transform(np.asarray(lon, dtype=float), np.asarray(lat, dtype=float))
    return np.column_stack([np.asarray(x) - source.origin[0], np.asarray(y) - source.origin[1]])


def map_to_lonlat(source: CitySource, xy: np.ndarray) -> np.ndarray:
    """(n, 2) WGS84 lon/lat, deg, of map points (n, 2) m of an imported city."""
    import pyproj

    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    to = pyproj.Transformer.from_crs(source.crs, source.source_crs, always_xy=True)
    lon, lat = to.transform(xy[:, 0] + source.origin[0], xy[:, 1] + source.origin[1])
    return np.column_stack([lon, lat])


def _polygonal(geoms: np.ndarray) -> np.ndarray:
    """Each geometry's polygons (a MultiPolygon, or an empty Polygon): lines and points
    that repair or clipping leave behind cover no ground."""
    out = np.empty(len(geoms), dtype=object)
    for k, g in enumerate(geoms):
        if isinstance(g, Polygon) or g.geom_type == "MultiPolygon":
            out[k] = g
            continue
        polys = [p for p in shapely.get_parts(g) if p.geom_type in ("Polygon", "MultiPolygon")]
        out[k] = shapely.union_all(polys) if polys else Polygon()
    return out


def _check_lonlat(geoms: np.ndarray, raws: list[_Raw], where: str) -> None:
    coords, index = shapely.get_coordinates(geoms, return_index=True) if len(geoms) else (np.zeros((0, 2)), None)
    bad = ~(np.isfinite(coords).all(axis=1) & (np.abs(coords[:, 0]) <= 180.0) & (np.abs(coords[:, 1]) <= 90.0))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        x, y = coords[k]
        raise ConfigError(where, f"coordinates must be WGS84 longitude/latitude in degrees, found ({x:.6g}, {y:.6g}) "
                                 f"in {raws[int(index[k])].source_id}; reproject the file to EPSG:4326")


def _check_bbox(values: tuple[float, ...], label: str) -> tuple[float, float, float, float]:
    lon0, lat0, lon1, lat1 = (float(v) for v in values)
    if not all(math.isfinite(v) for v in (lon0, lat0, lon1, lat1)) or not (
            -180 <= lon0 < lon1 <= 180 and -90 <= lat0 < lat1 <= 90):
        raise ConfigError(label, f"must be min_lon,min_lat,max_lon,max_lat in degrees with min < max, "
                                 f"got {_bbox_text((lon0, lat0, lon1, lat1))}")
    return lon0, lat0, lon1, lat1


def _bbox_text(bbox: Iterable[float]) -> str:
    return ",".join(f"{v:.7g}" for v in bbox)


def _padded_envelope(geoms: np.ndarray) -> tuple[float, float, float, float]:
    lon0, lat0, lon1, lat1 = shapely.total_bounds(geoms)
    dlat = PAD / 111_320.0
    dlon = PAD / (111_320.0 * max(math.cos(math.radians((lat0 + lat1) / 2)), 1e-6))
    return (max(lon0 - dlon, -180.0), max(lat0 - dlat, -90.0), min(lon1 + dlon, 180.0), min(lat1 + dlat, 90.0))


def _merge_overlaps(polys: list[Polygon], heights: list[tuple[float, str]], ids: list[str],
                    counts: Counter) -> tuple[list[Polygon], list[float], list[str], list[str | None]]:
    """Buildings that share area become one: their union, at the tallest one's height."""
    n = len(polys)
    label = list(range(n))

    def find(i: int) -> int:
        while label[i] != i:
            label[i] = label[label[i]]
            i = label[i]
        return i

    arr = np.array(polys, dtype=object)
    left, right = shapely.STRtree(arr).query(arr, predicate="intersects")
    keep = left < right
    left, right = left[keep], right[keep]
    shared = shapely.area(shapely.intersection(arr[left], arr[right])) > OVERLAP_AREA
    for i, j in zip(left[shared].tolist(), right[shared].tolist()):
        a, b = find(i), find(j)
        if a != b:
            label[max(a, b)] = min(a, b)
    groups: dict[int, list[int]] = {}
    for i in range(n):
        groups.setdefault(find(i), []).append(i)
    out_p, out_h, out_r, out_id = [], [], [], []
    for members in groups.values():
        tallest = max(members, key=lambda i: (heights[i][0], -i))
        geom = polys[members[0]] if len(members) == 1 else shapely.union_all([polys[i] for i in members])
        counts["merged"] += len(members) - 1
        for piece in shapely.get_parts(_polygonal(np.array([geom], dtype=object))[0]):
            out_p.append(piece)
            out_h.append(heights[tallest][0])
            out_r.append(heights[tallest][1])
            out_id.append(ids[tallest])
    return out_p, out_h, out_r, out_id


def _fill_small_holes(poly: Polygon, min_area: float, counts: Counter) -> Polygon:
    keep = [r for r in poly.interiors if Polygon(r).area >= max(min_area, 1e-6)]
    counts["holes_filled"] += len(poly.interiors) - len(keep)
    return poly if len(keep) == len(poly.interiors) else Polygon(poly.exterior, keep)


# -- heights -----------------------------------------------------------------------------

_FEET = 0.3048
_LENGTH = re.compile(r"^\s*(\d+(?:\.\d+)?|\.\d+)\s*(m|metres?|meters?|ft|feet|foot|')?\s*$", re.IGNORECASE)
_FEET_INCHES = re.compile(r"^\s*(\d+)\s*'\s*(\d+(?:\.\d+)?)\s*(?:\"|'')\s*$")


def parse_length(value: Any, label: str) -> float:
    """Metres from a length tag: a number (m), "12 m", "12.5 metres", "40 ft", "40'", "12'6\"".

    Raises `ConfigError(label)` for anything else, or a negative or non-finite length.
    """
    if isinstance(value, bool):
        raise ConfigError(label, f"{value!r} is not a length")
    if isinstance(value, (int, float)):
        metres = float(value)
    else:
        text = str(value)
        match = _LENGTH.match(text)
        inches = _FEET_INCHES.match(text)
        if match:
            unit = (match.group(2) or "m").lower()
            metres = float(match.group(1)) * (_FEET if unit in ("ft", "feet", "foot", "'") else 1.0)
        elif inches:
            metres = (float(inches.group(1)) + float(inches.group(2)) / 12.0) * _FEET
        else:
            raise ConfigError(label, f"{text!r} is not a length: use metres ('12', '12 m') or feet ('40 ft', \"12'6\\\"\")")
    if not math.isfinite(metres) or metres < 0:
        raise ConfigError(label, f"{value!r} is not a length >= 0")
    return metres


def _levels(value: Any, label: str) -> float:
    try:
        levels = float(value) if not isinstance(value, bool) else math.nan
    except (TypeError, ValueError):
        levels = math.nan
    if not (math.isfinite(levels) and 0 <= levels <= 1000):
        raise ConfigError(label, f"{value!r} is not a number of levels (0..1000)")
    return levels


def _height(tags: dict[str, Any], config: ImportConfig, where: str) -> tuple[float, str, int]:
    """(height m, rule, 1 if the building is raised on a base) from a building's tags."""
    raised = 0
    for key in ("min_height", "building:min_level"):
        if key in tags:
            lift = parse_length(tags[key], f"{where} {key}") if key == "min_height" else _levels(tags[key], f"{where} {key}")
            raised = max(raised, int(lift > 0))
    if tags.get("height") not in (None, ""):
        h = parse_length(tags["height"], f"{where} height")
        if h > 0:
            return h, "height", raised
    key = next((k for k in ("building:levels", "num_floors") if tags.get(k) not in (None, "")), None)
    if key is not None:
        h = _levels(tags[key], f"{where} {key}") * config.level_height
        if tags.get("roof:height") not in (None, ""):
            h += parse_length(tags["roof:height"], f"{where} roof:height")
        elif tags.get("roof:levels") not in (None, ""):
            h += _levels(tags["roof:levels"], f"{where} roof:levels") * config.level_height
        if h > 0:
            return h, "levels", raised
    return config.default_height, "default", raised
