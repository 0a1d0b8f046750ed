"""Writes blocks.geojson and blocks.osm: the same hand-made block of real-shaped buildings.

Run from the repository root: `python tests/data/make_blocks.py`. The shapes are drawn in
metres (x east, y north) on a 200 m x 150 m map and placed near 52.52 N, 13.40 E with a
plain equirectangular step (1 deg of latitude = 111 320 m), so the imported footprints are
these shapes up to ~0.3 % of scale. Buildings (tests/test_realcity.py relies on them):

  L        an L, height "15 m"
  U        a U, 4 levels + roof:height 2
  yard     a square with a courtyard (a hole), height "40 ft"
  row1-3   a terrace of three sharing walls (and nodes): 9 m, 12 m, no height
  multi    a multipolygon: a block with an inner ring + a separate annex, 3 levels
  shed     1 m x 1 m, under the 4 m^2 minimum
  over1/2  two overlapping blocks, 8 m and 11 m
  bowtie   a self-intersecting ring
  edge     across the map's east edge
  away     wholly outside the map
plus, in the GeoJSON only, a grass polygon (not a building) and a point of interest.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

LON0, LAT0 = 13.40, 52.52
M = 111_320.0
HERE = Path(__file__).resolve().parent
WIDTH, HEIGHT = 200.0, 150.0


def lonlat(x: float, y: float) -> tuple[float, float]:
    return (round(LON0 + x / (M * math.cos(math.radians(LAT0))), 9), round(LAT0 + y / M, 9))


def rect(x0, y0, x1, y1):
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


# name: (rings of the polygons: [[exterior, hole, ...], ...], tags)
BUILDINGS = {
    "L": ([[[(10, 10), (40, 10), (40, 20), (20, 20), (20, 40), (10, 40)]]], {"building": "yes", "height": "15 m"}),
    "U": ([[[(60, 10), (90, 10), (90, 40), (80, 40), (80, 20), (70, 20), (70, 40), (60, 40)]]],
          {"building": "apartments", "building:levels": "4", "roof:height": "2"}),
    "yard": ([[rect(110, 10, 150, 50), rect(120, 20, 140, 40)[::-1]]], {"building": "yes", "height": "40 ft"}),
    "row1": ([[rect(10, 60, 20, 75)]], {"building": "house", "height": "9"}),
    "row2": ([[rect(20, 60, 30, 75)]], {"building": "house", "height": "12"}),
    "row3": ([[rect(30, 60, 40, 75)]], {"building": "house"}),
    "multi": ([[rect(60, 60, 100, 95), rect(70, 70, 90, 85)[::-1]], [rect(105, 60, 115, 70)]],
              {"building": "yes", "building:levels": "3"}),
    "shed": ([[rect(130, 70, 131, 71)]], {"building": "shed"}),
    "over1": ([[rect(130, 80, 145, 95)]], {"building": "yes", "height": "8"}),
    "over2": ([[rect(140, 85, 155, 100)]], {"building": "yes", "height": "11"}),
    "bowtie": ([[[(160, 10), (180, 30), (180, 10), (160, 30)]]], {"building": "yes"}),
    "edge": ([[rect(190, 110, 210, 130)]], {"building": "yes", "height": "6"}),
    "away": ([[rect(220, 10, 230, 20)]], {"building": "yes", "height": "6"}),
}


def geojson() -> dict:
    features = []
    for i, (name, (polys, tags)) in enumerate(BUILDINGS.items()):
        coords = [[[list(lonlat(*p)) + [] for p in ring + ring[:1]] for ring in poly] for poly in polys]
        geometry = ({"type": "Polygon", "coordinates": coords[0]} if len(coords) == 1
                    else {"type": "MultiPolygon", "coordinates": coords})
        features.append({"type": "Feature", "id": f"b{i}", "properties": {"name": name, **tags}, "geometry": geometry})
    grass = [list(lonlat(*p)) for p in rect(0, 100, 50, 150) + [(0, 100)]]
    features.append({"type": "Feature", "properties": {"landuse": "grass"},
                     "geometry": {"type": "Polygon", "coordinates": [grass]}})
    features.append({"type": "Feature", "properties": {"amenity": "cafe"},
                     "geometry": {"type": "Point", "coordinates": list(lonlat(45, 45))}})
    (lon0, lat0), (lon1, lat1) = lonlat(0, 0), lonlat(WIDTH, HEIGHT)
    return {"type": "FeatureCollection", "bbox": [lon0, lat0, lon1, lat1],
            "attribution": "hand-made test block, public domain", "features": features}


def osm() -> str:
    nodes: dict[tuple[float, float], int] = {}
    ways: list[tuple[int, list[int], dict]] = []
    relations: list[tuple[int, list[tuple[int, str]], dict]] = []

    def node(p) -> int:
        return nodes.setdefault(tuple(p), len(nodes) + 1)   # shared corners share a node

    def way(ring, tags=None) -> int:
        ids = [node(p) for p in ring] + [node(ring[0])]
        ways.append((100 + len(ways), ids, tags or {}))
        return ways[-1][0]

    for name, (polys, tags) in BUILDINGS.items():
        tags = {"name": name, **tags}
        if len(polys) == 1 and len(polys[0]) == 1:
            way(polys[0][0], tags)
            continue
        members = []
        for poly in polys:
            outer = poly[0]
            if name == "multi" and outer == polys[0][0]:
                # the outer ring in two ways, as mappers often leave it
                a = [node(p) for p in outer[:3]]
                b = [node(p) for p in outer[2:]] + [node(outer[0])]
                ways.append((100 + len(ways), a, {}))
                members.append((ways[-1][0], "outer"))
                ways.append((100 + len(ways), b, {}))
                members.append((ways[-1][0], "outer"))
            else:
                members.append((way(outer), "outer"))
            members += [(way(hole), "inner") for hole in poly[1:]]
        relations.append((900 + len(relations), members, {"type": "multipolygon", **tags}))
    (lon0, lat0), (lon1, lat1) = lonlat(0, 0), lonlat(WIDTH, HEIGHT)
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           '<osm version="0.6" generator="urbansim tests/data/make_blocks.py" '
           'copyright="OpenStreetMap and contributors" license="http://opendatacommons.org/licenses/odbl/1-0/">',
           f' <bounds minlat="{lat0}" minlon="{lon0}" maxlat="{lat1}" maxlon="{lon1}"/>']
    for p, i in nodes.items():
        lon, lat = lonlat(*p)
        out.append(f' <node id="{i}" visible="true" version="1" lat="{lat}" lon="{lon}"/>')
    for wid, ids, tags in ways:
        out.append(f' <way id="{wid}" visible="true" version="1">')
        out += [f'  <nd ref="{i}"/>' for i in ids]
        out += [f'  <tag k="{k}" v="{v}"/>' for k, v in tags.items()]
        out.append(" </way>")
    for rid, members, tags in relations:
        out.append(f' <relation id="{rid}" visible="true" version="1">')
        out += [f'  <member type="way" ref="{w}" role="{role}"/>' for w, role in members]
        out += [f'  <tag k="{k}" v="{v}"/>' for k, v in tags.items()]
        out.append(" </relation>")
    out.append("</osm>")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    (HERE / "blocks.geojson").write_text(json.dumps(geojson(), indent=1) + "\n")
    (HERE / "blocks.osm").write_text(osm())
