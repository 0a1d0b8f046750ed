"""Real cities: footprints from OpenStreetMap XML and GeoJSON made cities.

The fixtures (tests/data/blocks.osm and blocks.geojson, written by tests/data/make_blocks.py)
hold the same hand-made block: an L, a U, a courtyard building, a terrace sharing walls, a
multipolygon with an inner ring, a shed, two overlapping blocks, a self-intersecting ring,
one building across the map edge and one outside it. Shapes are checked against shapely and
distances against pyproj's geodesics, not against the importer's own arithmetic.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from eval.cli import main
from eval.mission import load_city
from urbansim.city import City
from urbansim.citygen import preset_city
from urbansim.errors import ConfigError
from urbansim.realcity import (OSM_ATTRIBUTION, ImportConfig, import_city, lonlat_to_map, map_to_lonlat,
                               parse_length)
from urbansim.sensing import DownwardCamera, reference_visibility, sample_ground_points
from urbansim.spec import MissionSpec
from urbansim.world import WorldConfig, build_world

DATA = Path(__file__).resolve().parent / "data"
OSM = DATA / "blocks.osm"
GEOJSON = DATA / "blocks.geojson"
SCALE = 0.004  # the fixture places its metre shapes with a plain equirectangular step: this close


def design(name: str) -> list:
    """The fixture's shape `name` in metres, as drawn by make_blocks.py."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_blocks", DATA / "make_blocks.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.BUILDINGS[name]


@pytest.fixture(scope="module")
def osm():
    return import_city(OSM)


@pytest.fixture(scope="module")
def geo():
    return import_city(GEOJSON)


def outline_named(result, name: str):
    """The outline whose polygon holds the centroid of the fixture shape `name`."""
    polys, _ = design(name)
    centre = Polygon(polys[0][0], polys[0][1:]).representative_point()
    # the fixture's metres are the map's up to SCALE: test a point well inside
    hits = [o for o in result.city.outlines if o.polygon.contains(centre)]
    assert len(hits) == 1, name
    return hits[0]


# -- shapes ---------------------------------------------------------------------------------

@pytest.mark.parametrize("which", ["osm", "geo"])
def test_l_u_and_courtyard_keep_their_true_shape(which, request):
    result = request.getfixturevalue(which)
    for name, holes, parts in (("L", 0, 2), ("U", 0, 3), ("yard", 1, 4)):
        o = outline_named(result, name)
        polys, _ = design(name)
        drawn = Polygon(polys[0][0], polys[0][1:])
        assert len(o.holes) == holes
        assert len(o.exterior) == len(polys[0][0])
        assert o.polygon.area == pytest.approx(drawn.area, rel=2 * SCALE)
        assert len(o.parts) == parts
        union = shapely.union_all([result.city.buildings[k].polygon for k in o.parts])
        assert union.symmetric_difference(o.polygon).area < 1e-9
        # not convex: the parts are needed
        assert o.polygon.convex_hull.area > o.polygon.area * 1.05


@pytest.mark.parametrize("which", ["osm", "geo"])
def test_courtyards_are_search_space_reached_from_above(which, request):
    city = request.getfixturevalue(which).city
    yards = sorted(city.courtyards, key=lambda p: p.area)
    # the multipolygon's inner ring (20 x 15 m) and the courtyard (20 x 20 m)
    assert [round(y.area, -1) for y in yards] == [300.0, 400.0]
    points = sample_ground_points(city, 20000, np.random.default_rng(1))
    inside_any = np.zeros(len(points), dtype=bool)
    for o in city.outlines:
        inside_any |= shapely.contains_xy(o.polygon, points[:, 0], points[:, 1])
    assert not inside_any.any()
    in_yards = shapely.contains_xy(shapely.union_all(yards), points[:, 0], points[:, 1])
    share = sum(y.area for y in yards) / city.free_area
    assert abs(in_yards.mean() - share) < 4 * math.sqrt(share * (1 - share) / len(points))


def test_shared_walls_stay_three_buildings_of_one_complex(osm):
    rows = [outline_named(osm, f"row{i}") for i in (1, 2, 3)]
    assert [o.height for o in rows] == [9.0, 12.0, 10.0]
    assert [o.height_rule for o in rows] == ["height", "height", "default"]
    cids = {osm.city.buildings[k].complex_id for o in rows for k in o.parts}
    assert len(cids) == 1 and None not in cids
    assert rows[0].polygon.touches(rows[1].polygon) and rows[1].polygon.touches(rows[2].polygon)
    assert rows[0].polygon.intersection(rows[1].polygon).length == pytest.approx(15.0, rel=2 * SCALE)


def test_multipolygon_with_inner_ring_and_annex(osm, geo):
    for result in (osm, geo):
        block = outline_named(result, "multi")
        annex = [o for o in result.city.outlines if o.source_id == block.source_id and o is not block]
        assert len(block.holes) == 1 and len(annex) == 1
        assert block.polygon.area == pytest.approx(40 * 35 - 20 * 15, rel=2 * SCALE)
        assert block.height == annex[0].height == 9.0 and block.height_rule == "levels"
    assert outline_named(osm, "multi").source_id.startswith("relation/")


def test_osm_and_geojson_of_the_same_block_give_the_same_city(osm, geo):
    def key(city: City):
        return sorted((round(o.polygon.area, 6), o.height, o.height_rule, len(o.holes)) for o in city.outlines)

    assert key(osm.city) == key(geo.city)
    assert osm.city.extent == geo.city.extent
    assert osm.city.source.attribution == OSM_ATTRIBUTION
    assert geo.city.source.attribution == "hand-made test block, public domain"


def test_cleaning_counts_every_change(osm, geo):
    for result in (osm, geo):
        c = result.counts
        assert (c["read"], c["outside"], c["clipped"], c["repaired"], c["too_small"], c["merged"]) == (13, 1, 1, 1, 1, 1)
        assert c["kept"] == len(result.city.outlines) and c["parts"] == len(result.city.buildings)
        line = result.summary_line()
        assert "\n" not in line and "1 merged" in line and "1 clipped" in line
        assert dict(result.city.source.cleaning)["merged"] == 1
    assert (geo.counts["not_buildings"], geo.counts["not_polygons"]) == (1, 1)
    # merged: the union of both, at the taller one's height
    merged = outline_named(osm, "over2")
    assert merged.height == 11.0
    assert merged.polygon.area == pytest.approx(15 * 15 * 2 - 5 * 10, rel=2 * SCALE)
    # clipped at the east edge: half of the 20 m building is left
    edge = outline_named(osm, "edge")
    assert max(x for x, _ in edge.exterior) == pytest.approx(osm.city.extent[0])
    assert edge.polygon.area == pytest.approx(10 * 20, rel=0.05)
    # repaired: the bow tie is two triangles that meet at a point
    bow = [o for o in osm.city.outlines if o.polygon.within(shapely.box(155, 5, 185, 35))]
    assert len(bow) == 2 and bow[0].source_id == bow[1].source_id and sum(o.polygon.area for o in bow) == pytest.approx(200.0, rel=2 * SCALE)


def test_heights_follow_the_rules(osm):
    assert outline_named(osm, "L").height == 15.0
    u = outline_named(osm, "U")
    assert (u.height, u.height_rule) == (4 * 3.0 + 2.0, "levels")
    yard = outline_named(osm, "yard")
    assert (yard.height, yard.height_rule) == (pytest.approx(40 * 0.3048), "height")
    taller = import_city(OSM, ImportConfig(level_height=4.0, default_height=7.0))
    assert outline_named(taller, "U").height == 4 * 4.0 + 2.0
    assert outline_named(taller, "row3").height == 7.0
    assert osm.heights == {"height": 6, "levels": 3, "default": 3}


@pytest.mark.parametrize("text, metres", [("12", 12.0), ("12 m", 12.0), ("12.5m", 12.5), ("7.5 metres", 7.5),
                                          ("40 ft", 12.192), ("40'", 12.192), ("12'6\"", 3.81), (7, 7.0),
                                          (" 3 meters ", 3.0)])
def test_length_strings(text, metres):
    assert parse_length(text, "h") == pytest.approx(metres)


@pytest.mark.parametrize("text", ["tall", "12 km", "-3", "1,5", "", "12 m 3", True])
def test_unknown_length_strings_are_refused(text):
    with pytest.raises(ConfigError) as err:
        parse_length(text, "way/1 height")
    assert err.value.field == "way/1 height"


def test_roof_and_raised_bases(tmp_path):
    def building(tags):
        ring = [[13.4, 52.52], [13.4003, 52.52], [13.4003, 52.5202], [13.4, 52.5202], [13.4, 52.52]]
        return {"type": "Feature", "properties": {"building": "yes", **tags},
                "geometry": {"type": "Polygon", "coordinates": [ring]}}

    cases = [({"height": "20", "roof:height": "5"}, 20.0, "height"),          # height includes the roof
             ({"building:levels": "2", "roof:levels": "1"}, 9.0, "levels"),
             ({"building:levels": "0", "roof:height": "0"}, 10.0, "default"),
             ({"min_height": "4", "height": "12"}, 12.0, "height")]          # stands on the ground
    for tags, height, rule in cases:
        path = tmp_path / "one.geojson"
        path.write_text(json.dumps({"type": "FeatureCollection", "features": [building(tags)]}))
        result = import_city(path)
        (o,) = result.city.outlines
        assert (o.height, o.height_rule) == (height, rule), tags
    assert result.counts["raised_base"] == 1


# -- frame and provenance --------------------------------------------------------------------

def test_projection_is_metric_east_north_from_the_south_west(osm):
    from pyproj import Geod

    src = osm.city.source
    lon0, lat0, lon1, lat1 = src.bbox
    assert np.allclose(lonlat_to_map(src, [lon0], [lat0]), [[0.0, 0.0]], atol=0.01)
    # geodesic distances over the map (WGS84 ellipsoid, no projection) match map distances
    rng = np.random.default_rng(0)
    lon = rng.uniform(lon0, lon1, 200)
    lat = rng.uniform(lat0, lat1, 200)
    xy = lonlat_to_map(src, lon, lat)
    geod = Geod(ellps="WGS84")
    _, _, dist = geod.inv(lon[:-1], lat[:-1], lon[1:], lat[1:])
    assert np.allclose(np.linalg.norm(np.diff(xy, axis=0), axis=1), dist, rtol=1e-6, atol=1e-6)
    # x grows to the east, y to the north
    east = lonlat_to_map(src, [lon0, lon1], [lat0, lat0])
    north = lonlat_to_map(src, [lon0, lon0], [lat0, lat1])
    assert east[1, 0] > east[0, 0] + 190 and abs(east[1, 1] - east[0, 1]) < 0.01
    assert north[1, 1] > north[0, 1] + 140 and abs(north[1, 0] - north[0, 0]) < 0.01
    assert np.allclose(map_to_lonlat(src, xy), np.column_stack([lon, lat]), atol=1e-10)
    assert osm.city.extent == pytest.approx((200.0, 150.0), rel=2 * SCALE)


def test_json_round_trip_is_exact(osm, tmp_path):
    city = osm.city
    text = city.to_json()
    back = City.from_json(text)
    assert back == city
    assert back.to_json() == text
    data = json.loads(text)
    assert data["source"]["attribution"] == OSM_ATTRIBUTION and data["source"]["crs"].startswith("+proj=tmerc")
    assert {o["height_rule"] for o in data["outlines"]} == {"height", "levels", "default"}
    # importing is a pure function of the file and options
    assert import_city(OSM).city.to_json() == text
    # a preset's file keeps its old form
    assert "outlines" not in json.loads(preset_city("tall-dense", 0).to_json())


def test_edited_json_whose_parts_do_not_cover_the_outline_is_refused(osm):
    data = json.loads(osm.city.to_json())
    data["outlines"][0]["parts"] = data["outlines"][0]["parts"][:-1]
    with pytest.raises(ConfigError, match="no outline|cover"):
        City.from_dict(data)


def test_run_takes_footprint_files_directly(tmp_path):
    assert load_city(str(OSM), 0) == import_city(OSM).city
    renamed = tmp_path / "footprints.json"  # Overpass turbo saves GeoJSON as .json
    renamed.write_text(GEOJSON.read_text())
    assert load_city(str(renamed), 0).outlines == import_city(GEOJSON).city.outlines


# -- the simulated city ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def scene(osm):
    city = osm.city
    world = build_world(MissionSpec(city=city), WorldConfig(n_agents=1, seed=0))
    points = sample_ground_points(city, 30000, np.random.default_rng(3))
    rng = np.random.default_rng(4)
    # cameras at the sensing altitude and above the roofs (looking into the courtyards)
    xy = rng.uniform((0, 0), city.extent, size=(400, 2))
    z = np.where(rng.random(400) < 0.6, rng.uniform(3.3, 4.4, 400), rng.uniform(4.4, 25.0, 400))
    cams = np.column_stack([xy, z])
    inside = np.zeros(len(cams), dtype=bool)
    for o in city.outlines:
        inside |= shapely.contains_xy(o.polygon.buffer(0.05), xy[:, 0], xy[:, 1]) & (z < o.height + 0.05)
    cams = cams[~inside][:150]
    radius = 20.0
    fast = DownwardCamera(world.spec, points).visibility(cams, radius)
    return city, world, points, cams, radius, fast


def shapely_sight(city: City, cams: np.ndarray, points: np.ndarray, radius: float, delta: float = 1e-3):
    """(clear, blocked) (n, m) bool, each sure by `delta` m, by shapely on the true polygons.

    The camera -> point segment falls below a building's roof H at t_H = (cz - H) / cz; it
    is blocked iff its ground track from there on meets the polygon's interior. `clear`
    holds with the roof raised and the polygon grown by delta, `blocked` with both shrunk.
    """
    n, m = len(cams), len(points)
    d2 = ((points[None, :, :] - cams[:, None, :2]) ** 2).sum(axis=2)
    ci, pj = np.nonzero(d2 <= radius ** 2)
    a, b = cams[ci], points[pj]
    hit_sure = np.zeros(len(ci), dtype=bool)
    hit_maybe = np.zeros(len(ci), dtype=bool)
    for o in city.outlines:
        for h, grow, out in ((o.height - delta, -delta, hit_sure), (o.height + delta, delta, hit_maybe)):
            poly = o.polygon.buffer(grow, join_style="mitre")
            if poly.is_empty:
                continue
            x0, y0, x1, y1 = poly.bounds
            t = np.clip((a[:, 2] - h) / a[:, 2], 0.0, 1.0)
            start = a[:, :2] + t[:, None] * (b - a[:, :2])
            box = ((np.maximum(start[:, 0], b[:, 0]) >= x0) & (np.minimum(start[:, 0], b[:, 0]) <= x1)
                   & (np.maximum(start[:, 1], b[:, 1]) >= y0) & (np.minimum(start[:, 1], b[:, 1]) <= y1))
            k = np.flatnonzero(box & (t < 1.0))
            lines = shapely.linestrings(np.stack([start[k], b[k]], axis=1))
            shapely.prepare(poly)
            out[k] |= shapely.intersects(poly, lines)
    clear = np.zeros((n, m), dtype=bool)
    blocked = np.zeros((n, m), dtype=bool)
    clear[ci, pj] = ~hit_maybe
    blocked[ci, pj] = hit_sure
    return clear, blocked, len(ci)


def test_camera_occlusion_matches_shapely_on_the_true_polygons(scene):
    city, world, points, cams, radius, fast = scene
    clear, blocked, pairs = shapely_sight(city, cams, points, radius)
    assert pairs >= 100_000
    sure = clear | blocked
    assert sure.sum() >= 0.995 * pairs
    assert blocked.sum() > 0.05 * pairs and clear.sum() > 0.3 * pairs   # occlusion is exercised
    assert not (fast & blocked).any(), "a point behind a wall is seen"
    assert (fast | ~clear).all(), "a point in clear sight is not seen"


def test_camera_occlusion_matches_mujoco_rays(scene):
    city, world, points, cams, radius, fast = scene
    ref = reference_visibility(world, cams, points, radius)
    clear, blocked, pairs = shapely_sight(city, cams, points, radius)
    differ = fast != ref
    assert differ.sum() <= 1e-3 * pairs
    # where they differ, shapely cannot tell either: the segment grazes a surface
    assert not (differ & (clear | blocked)).any()
    # and MuJoCo's solids are the true polygons, not their convex hulls
    assert not (ref & blocked).any() and (ref | ~clear).all()


def test_world_builds_the_parts_and_saves_loadable_xml(osm, tmp_path):
    city = osm.city
    world = build_world(MissionSpec(city=city), WorldConfig(n_agents=3, seed=1))
    m = world.model
    assert len(world.building_geom_ids) == len(city.buildings)
    types = m.geom_type[world.building_geom_ids]
    assert set(types.tolist()) <= {mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_MESH}
    assert (types == mujoco.mjtGeom.mjGEOM_MESH).sum() >= 9   # L, U and courtyard parts at least
    world.save_xml(tmp_path / "city.xml")
    loaded = mujoco.MjModel.from_xml_path(str(tmp_path / "city.xml"))
    assert loaded.ngeom == m.ngeom and loaded.nmesh == m.nmesh
    # no start pose in a courtyard or a building
    xy = world.start_positions[:, :2]
    assert not shapely.contains_xy(city.footprints.buffer(0.5), xy[:, 0], xy[:, 1]).any()


class _Loop:
    """Flies one drone around a closed polyline: its target is a point 2 m ahead along it."""

    def __init__(self, path: np.ndarray, altitude: float, ahead: float = 2.0) -> None:
        self.path = shapely.LineString(np.vstack([path, path[:1]]))
        self.altitude = altitude
        self.ahead = ahead

    def reset(self, spec, start_positions, rng) -> None:
        self.done = 0.0

    def plan(self, t, positions, velocities):
        from urbansim.protocols import Targets

        s = self.path.project(shapely.Point(positions[0, :2]))
        if s >= self.done - 5.0:     # never jump back to the start once round
            self.done = max(self.done, s)
        p = self.path.interpolate(min(self.done + self.ahead, self.path.length))
        return Targets(position=np.array([[p.x, p.y, self.altitude]]))


def test_drone_flies_around_an_l_shaped_building_without_touching_it(osm):
    from controllers import CascadeController, load_gains
    from urbansim.sim import Simulation

    city = osm.city
    ell = outline_named(osm, "L")
    x0, y0, x1, y1 = ell.polygon.bounds
    # 3 m off every wall, through the L's inner corner: inside its convex hull, outside the L
    notch = (x0 + 13.0, y0 + 13.0)
    loop = np.array([(x0 - 3, y0 - 3), (x1 + 3, y0 - 3), (x1 + 3, notch[1]), notch, (notch[0], y1 + 3),
                     (x0 - 3, y1 + 3)])
    gains = load_gains()
    spec = MissionSpec(city=city, limits=gains.flight_limits())
    world = build_world(spec, WorldConfig(n_agents=1, seed=0))
    world.start_positions[:] = (x0 - 3, y0 - 3, spec.altitude)
    planner = _Loop(loop, spec.altitude)
    sim = Simulation(world, planner, CascadeController(gains), rng=np.random.default_rng(0))
    sim.reset()
    hull_only = ell.polygon.convex_hull.difference(ell.polygon)
    closest, in_notch, contacts = np.inf, 0, []
    for _ in range(1500):
        state = sim.step()
        contacts += state.new_contacts
        p = shapely.Point(state.positions[0, :2])
        closest = min(closest, p.distance(ell.polygon))
        in_notch += hull_only.contains(p)
        if planner.done >= planner.path.length - 1.0:
            break
    assert planner.done >= planner.path.length - 1.0, "the loop was not closed"
    assert in_notch > 10                      # it did fly where a convex stand-in would stand
    assert not contacts, contacts[:3]
    assert closest > world.vehicle.half_size[0] + 1.0


# -- bad input ---------------------------------------------------------------------------------

XXE = """<?xml version="1.0"?>
<!DOCTYPE osm [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;">]>
<osm version="0.6"><node id="1" lat="52.5" lon="13.4"><tag k="x" v="&b;"/></node></osm>
"""


def feature_collection(coords, **props) -> str:
    return json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"building": "yes", **props},
         "geometry": {"type": "Polygon", "coordinates": [coords]}}]})


SQUARE = [[13.4, 52.52], [13.4003, 52.52], [13.4003, 52.5202], [13.4, 52.5202], [13.4, 52.52]]
BAD = {
    "text": ("notes.osm", "a shopping list\n", [], "neither GeoJSON nor OpenStreetMap XML"),
    "json": ("x.geojson", '{"name": "not geojson"}', [], "not GeoJSON"),
    "xml": ("x.osm", "<svg/>", [], "not OpenStreetMap XML"),
    "entities": ("x.osm", XXE, [], "refused"),
    "projected": ("x.geojson", feature_collection([[500000, 5800000], [500100, 5800000], [500100, 5800100],
                                                   [500000, 5800000]]), [], "longitude/latitude"),
    "legacy-crs": ("x.geojson", json.dumps({**json.loads(feature_collection(SQUARE)),
                                            "crs": {"type": "name", "properties": {"name": "EPSG:25833"}}}),
                   [], "EPSG:25833"),
    "no-buildings": ("x.geojson", feature_collection(SQUARE), ["--bbox", "13.5,52.6,13.501,52.601"], "no buildings"),
    "height": ("x.geojson", feature_collection(SQUARE, height="very tall"), [], "'very tall' is not a length"),
    "big-bbox": ("x.geojson", feature_collection(SQUARE), ["--bbox", "13.3,52.5,13.4,52.6"], "at most 2000 m"),
    "bad-bbox": ("x.geojson", feature_collection(SQUARE), ["--bbox", "13.3,52.5,13.4"], "four numbers"),
    "inverted-bbox": ("x.geojson", feature_collection(SQUARE), ["--bbox", "13.4,52.5,13.3,52.6"], "min < max"),
    "limit": ("x.osm", OSM.read_text(), ["--max-bbox-km", "0.1"], "at most 100 m"),
    "empty-osm": ("x.osm", '<osm version="0.6"></osm>', [], "no building footprints"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_footprint_files_end_in_one_line_and_exit_2(case, tmp_path, capsys):
    name, text, flags, expect = BAD[case]
    src = tmp_path / name
    src.write_text(text)
    out = tmp_path / "out"
    assert main(["city", "--from", str(src), "--out", str(out), *flags]) == 2
    err = capsys.readouterr().err
    assert err.startswith("urbansim: error: ") and err.count("\n") == 1, err
    assert expect in err, err
    assert not out.exists()


@pytest.mark.parametrize("flags, expect", [(["--preset", "mixed"], "--preset"),
                                           (["--extent", "50", "50"], "--extent")])
def test_from_excludes_generator_flags(flags, expect, tmp_path, capsys):
    assert main(["city", "--from", str(OSM), "--out", str(tmp_path / "o"), *flags]) == 2
    assert capsys.readouterr().err.startswith(f"urbansim: error: {expect}:")
    assert main(["city", "--level-height", "4", "--out", str(tmp_path / "o")]) == 2
    assert "--level-height: shapes an imported city" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_city_command_imports_and_writes_the_four_files(tmp_path, capsys):
    out = tmp_path / "blocks"
    assert main(["city", "--from", str(OSM), "--agents", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert text.splitlines()[0].startswith("cleaning: read 13 buildings, kept 12")
    assert "(c) OpenStreetMap contributors, ODbL" in text
    assert {p.name for p in out.iterdir()} == {"city.json", "city.xml", "city.glb", "city.png"}
    assert City.load(out / "city.json") == import_city(OSM).city
    mujoco.MjModel.from_xml_path(str(out / "city.xml"))
