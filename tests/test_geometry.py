"""The planners' footprint geometry (`planners.geometry`) against shapely: packing, the signed
distance and its nearest boundary point, the required-altitude raster and its lookups."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from shapely.geometry import MultiPoint, Point, Polygon, box
from shapely.geometry.polygon import orient
from shapely.ops import nearest_points

from planners.geometry import AltitudeRaster, convex_sdist, pack_buildings, raster_lookup, signed_distance
from tests.helpers import run_under_boundscheck
from urbansim.city import Building, City


def _convex(rng, centre, radius, corners):
    """A random convex CCW footprint around `centre`."""
    angles = np.sort(rng.uniform(0, 2 * math.pi, corners))
    pts = np.column_stack([centre[0] + radius * np.cos(angles), centre[1] + radius * np.sin(angles)])
    hull = orient(MultiPoint([tuple(p) for p in pts]).convex_hull, 1.0)
    ring = list(hull.exterior.coords)[:-1]
    return tuple((float(x), float(y)) for x, y in ring)


def _city(rng, n=6, extent=(60.0, 40.0)):
    buildings = []
    for k in range(n):
        centre = (rng.uniform(0, extent[0]), rng.uniform(0, extent[1]))
        buildings.append(Building(_convex(rng, centre, rng.uniform(2.0, 7.0), int(rng.integers(3, 8))),
                                  float(rng.uniform(2.0, 30.0))))
    return City("random", extent, tuple(buildings))


def test_packing_keeps_the_taller_buildings_in_order_padded_with_their_last_vertex():
    city = City("three", (50.0, 50.0), (
        Building(((0.0, 0.0), (4.0, 0.0), (4.0, 3.0)), 10.0),
        Building(((10.0, 10.0), (14.0, 10.0), (14.0, 15.0), (10.0, 15.0), (9.0, 12.0)), 3.0),
        Building(((20.0, 20.0), (25.0, 21.0), (24.0, 26.0), (20.0, 25.0)), 7.5)))
    every = pack_buildings(city)
    assert every.size == 3 and every.vertices.shape == (3, 5, 2)
    assert every.counts.tolist() == [3, 5, 4] and every.index.tolist() == [0, 1, 2]
    assert every.heights.tolist() == [10.0, 3.0, 7.5]
    np.testing.assert_array_equal(every.vertices[0, 3:], [[4.0, 3.0]] * 2)
    np.testing.assert_array_equal(every.vertices[2, 4], [20.0, 25.0])
    for k, b in enumerate(city.buildings):
        np.testing.assert_array_equal(every.vertices[k, :len(b.footprint)], b.footprint)
        assert tuple(every.bounds[k]) == b.bounds
    tall = pack_buildings(city, min_height=7.5)  # strictly taller
    assert tall.size == 1 and tall.index.tolist() == [0] and tall.heights.tolist() == [10.0]
    with pytest.raises(dataclasses.FrozenInstanceError):
        every.counts = every.counts[:1]
    none = pack_buildings(city, min_height=50.0)
    assert none.size == 0 and none.vertices.shape == (0, 3, 2)
    d, k = signed_distance(np.array([[1.0, 1.0], [30.0, 30.0]]), none)
    assert d.tolist() == [math.inf, math.inf] and k.tolist() == [-1, -1]


def test_the_signed_distance_and_nearest_point_are_shapelys():
    rng = np.random.default_rng(3)
    for _ in range(25):
        fp = _convex(rng, (0.0, 0.0), rng.uniform(1.0, 5.0), int(rng.integers(3, 9)))
        poly = Polygon(fp)
        verts = np.array(fp)
        for p in rng.uniform(-8.0, 8.0, (20, 2)):
            d, qx, qy = convex_sdist(p[0], p[1], verts, len(fp))
            want = poly.exterior.distance(Point(p))
            assert abs(d) == pytest.approx(want, abs=1e-9)
            assert (d < 0) == poly.contains(Point(p))
            near = nearest_points(poly.exterior, Point(p))[0]
            assert math.hypot(qx - near.x, qy - near.y) < 1e-7


def test_the_signed_distance_reads_only_the_vertices_it_is_told_of_and_takes_repeated_ones():
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [0.0, 2.0], [0.0, 2.0]])
    d, qx, qy = convex_sdist(1.0, 0.5, square, 6)        # a repeated vertex: an edge of no length
    assert (d, qx, qy) == (-0.5, 1.0, 0.0)
    d, qx, qy = convex_sdist(1.0, 3.0, square, 4)
    assert (d, qx, qy) == (1.0, 1.0, 2.0)
    d, qx, qy = convex_sdist(3.0, 3.0, square, 4)        # nearest to a corner
    assert d == pytest.approx(math.sqrt(2.0)) and (qx, qy) == (2.0, 2.0)
    triangle = square.copy()                             # the first three only: (0,0) (2,0) (2,2)
    d, _, _ = convex_sdist(0.5, 1.5, triangle, 3)
    assert d == pytest.approx(math.sqrt(0.5))
    d, qx, qy = convex_sdist(2.0, 1.0, square, 4)        # on the boundary
    assert d == 0.0 and (qx, qy) == (2.0, 1.0)


def test_signed_distance_is_to_the_nearest_footprint_and_names_it():
    rng = np.random.default_rng(8)
    city = _city(rng, n=7)
    polys = pack_buildings(city, min_height=10.0)
    points = rng.uniform(-5, 65, (300, 2))
    d, k = signed_distance(points, polys)
    shapes = [city.buildings[i].polygon for i in polys.index]
    for p, di, ki in zip(points, d, k):
        signed = [(-1 if s.contains(Point(p)) else 1) * s.exterior.distance(Point(p)) for s in shapes]
        assert di == pytest.approx(min(signed), abs=1e-9)
        assert signed[ki] == pytest.approx(min(signed), abs=1e-9)
    one, _ = signed_distance(points[0], polys)          # one point, as a flat pair
    assert one.shape == (1,) and one[0] == d[0]


def _cell_reach(raster, city, floor, clearance):
    """Per cell: the value of the tallest building within margin + half a cell's diagonal of its
    centre (floor where none), and whether any building lies near that threshold."""
    nx, ny = raster.z.shape
    res, margin = raster.res, raster.margin
    want = np.full((nx, ny), floor)
    near_tie = np.zeros((nx, ny), bool)
    reach = margin + res * math.sqrt(0.5)
    for b in city.buildings:
        if b.height <= floor - clearance:
            continue
        for i in range(nx):
            for j in range(ny):
                d = b.polygon.distance(Point((i + 0.5) * res, (j + 0.5) * res))
                if abs(d - reach) < 1e-3 * res:
                    near_tie[i, j] = True
                if d <= reach:
                    want[i, j] = max(want[i, j], b.height + clearance)
    return want, near_tie


@pytest.mark.parametrize("res, margin", [(1.0, 0.0), (0.5, 1.5), (2.0, 3.0)])
def test_the_raster_raises_each_cell_within_reach_of_a_tall_footprint_to_its_roof(res, margin):
    rng = np.random.default_rng(int(res * 10 + margin))
    city = _city(rng, n=6, extent=(30.0, 20.0))
    floor, clearance = 8.0, 2.0
    raster = AltitudeRaster(city, floor, clearance, margin, res=res)
    assert raster.z.shape == (math.ceil(30.0 / res), math.ceil(20.0 / res))
    want, near_tie = _cell_reach(raster, city, floor, clearance)
    ok = ~near_tie
    np.testing.assert_array_equal(raster.z[ok], want[ok])
    # conservative: every cell any point of which is within the margin of a tall footprint is raised
    for b in city.buildings:
        if b.height > floor - clearance:
            for i, j in np.argwhere(raster.z < b.height + clearance):
                cell = box(i * res, j * res, (i + 1) * res, (j + 1) * res)
                assert cell.distance(b.polygon) > margin - 1e-9
    assert (raster.z > floor).any() and (raster.z == floor).any()


def test_a_footprint_over_the_map_edge_raises_the_edge_cells_only():
    # a building hanging over every side of a small map: the raster stays inside its array
    city = City("edge", (10.0, 6.0), (Building(((-3.0, -3.0), (13.0, -3.0), (13.0, 1.0), (-3.0, 1.0)), 20.0),
                                      Building(((8.0, 4.0), (14.0, 4.0), (14.0, 9.0), (8.0, 9.0)), 12.0)))
    raster = AltitudeRaster(city, 5.0, 1.0, 0.5, res=1.0)
    want, near_tie = _cell_reach(raster, city, 5.0, 1.0)
    assert not near_tie.any()
    np.testing.assert_array_equal(raster.z, want)
    assert raster.z[0, 0] == 21.0 and raster.z[-1, -1] == 13.0 and raster.z[4, 4] == 5.0


def test_lookups_read_the_cell_under_the_point_and_the_nearest_edge_cell_outside():
    city = City("one", (10.0, 8.0), (Building(((4.0, 3.0), (6.0, 3.0), (6.0, 5.0), (4.0, 5.0)), 9.0),))
    raster = AltitudeRaster(city, 3.0, 1.0, 0.0, res=0.5)
    raster.z[:] = np.arange(raster.z.size, dtype=float).reshape(raster.z.shape)  # every cell its own value
    nx, ny = raster.z.shape
    points = np.array([[0.0, 0.0], [0.49, 0.51], [0.7, 0.7], [4.99, 3.2], [9.99, 7.99], [10.0, 8.0], [25.0, 3.3],
                       [-4.0, 3.3], [3.3, -0.1], [-0.7, 2.0], [2.0, -0.7], [-1.0, -1.0], [0.25, 100.0]])
    i = np.clip(np.floor(points[:, 0] / 0.5), 0, nx - 1).astype(int)
    j = np.clip(np.floor(points[:, 1] / 0.5), 0, ny - 1).astype(int)
    want = raster.z[i, j]
    np.testing.assert_array_equal(raster.lookup(points), want)
    compiled = [raster_lookup(raster.z, raster.res, x, y) for x, y in points]
    np.testing.assert_array_equal(compiled, want)


def test_the_raster_is_a_fifth_of_a_metre_unless_told_and_one_cell_where_the_cell_is_coarser_than_the_map():
    city = City("one", (10.0, 6.0), (Building(((4.0, 3.0), (6.0, 3.0), (6.0, 5.0), (4.0, 5.0)), 9.0),))
    fine = AltitudeRaster(city, 3.0, 1.0, 0.5)
    assert fine.res == 0.2 and fine.z.shape == (50, 30)
    coarse = AltitudeRaster(city, 3.0, 1.0, 0.5, res=20.0)
    assert coarse.z.shape == (1, 1) and coarse.z[0, 0] == 10.0


def geometry_kernels_under_boundscheck():
    """Every kernel of the module on a small city: distances, indices, raster and lookups, as lists."""
    rng = np.random.default_rng(12)
    city = _city(rng, n=4, extent=(20.0, 16.0))
    polys = pack_buildings(city)
    points = rng.uniform(-3, 23, (40, 2))
    d, k = signed_distance(points, polys)
    raster = AltitudeRaster(city, 8.0, 2.0, 1.0, res=0.5)
    looked = [raster_lookup(raster.z, raster.res, x, y) for x, y in points]
    return [d.tolist(), k.tolist(), raster.z.ravel().tolist(), looked]


def test_the_geometry_kernels_stay_inside_their_arrays():
    checked = run_under_boundscheck("test_geometry", "geometry_kernels_under_boundscheck")
    assert checked == geometry_kernels_under_boundscheck()
