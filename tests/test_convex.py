"""Convex decomposition of footprints: parts convex, disjoint, covering the polygon exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from urbansim.convex import convex_parts

L_SHAPE = Polygon([(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)])
U_SHAPE = Polygon([(0, 0), (3, 0), (3, 3), (2, 3), (2, 1), (1, 1), (1, 3), (0, 3)])
COURTYARD = Polygon([(0, 0), (10, 0), (10, 10), (0, 10)], [[(3, 3), (3, 7), (7, 7), (7, 3)]])


def check_parts(polygon: Polygon, parts) -> None:
    """The decomposition's contract, each clause checked with shapely, not with the code."""
    assert parts
    polys = [Polygon(p) for p in parts]
    vertices = {tuple(c) for ring in (polygon.exterior, *polygon.interiors) for c in ring.coords}
    for poly, part in zip(polys, parts):
        assert poly.is_valid and poly.area > 0
        assert poly.exterior.is_ccw
        assert math.isclose(poly.area, poly.convex_hull.area, rel_tol=1e-9), part
        assert set(part) <= vertices, "a part invented a vertex"
    # disjoint interiors and an exact cover: the areas add up and the union is the polygon
    assert math.isclose(sum(p.area for p in polys), polygon.area, rel_tol=1e-9)
    assert shapely.union_all(polys).symmetric_difference(polygon).area <= 1e-9 * polygon.area
    for i in range(len(polys)):
        for j in range(i + 1, len(polys)):
            assert polys[i].intersection(polys[j]).area <= 1e-9 * polygon.area


def reflex_count(polygon: Polygon) -> int:
    polygon = shapely.remove_repeated_points(polygon)
    ring = np.asarray(polygon.exterior.coords[:-1])
    if not polygon.exterior.is_ccw:
        ring = ring[::-1]
    a, b, c = np.roll(ring, 1, axis=0), ring, np.roll(ring, -1, axis=0)
    cross = (b - a)[:, 0] * (c - b)[:, 1] - (b - a)[:, 1] * (c - b)[:, 0]
    return int((cross < -1e-12).sum())


@pytest.mark.parametrize("polygon, fewest", [(L_SHAPE, 2), (U_SHAPE, 3), (COURTYARD, 4)])
def test_l_u_and_courtyard(polygon, fewest):
    parts = convex_parts(polygon)
    check_parts(polygon, parts)
    assert len(parts) == fewest


def test_convex_polygon_is_its_own_part_without_straight_vertices():
    poly = Polygon([(0, 0), (1, 0), (2, 0), (2, 1), (0, 1)])  # (1, 0) goes straight on
    assert convex_parts(poly) == (((0.0, 0.0), (2.0, 0.0), (2.0, 1.0), (0.0, 1.0)),)
    clockwise = Polygon([(0, 0), (0, 1), (2, 1), (2, 0)])
    assert Polygon(convex_parts(clockwise)[0]).exterior.is_ccw


@st.composite
def rectilinear(draw):
    """A union of grid cells: L, U, T, H shapes, courtyards, with walls 1 m apart."""
    n = draw(st.integers(3, 6))
    cells = draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)), min_size=1, max_size=n * n,
                          unique=True))
    union = shapely.union_all([shapely.box(i, j, i + 1, j + 1) for i, j in cells])
    parts = sorted(getattr(union, "geoms", [union]), key=lambda p: -p.area)
    return parts[0]


@st.composite
def star(draw):
    """A star-shaped polygon around the origin: up to 14 rays of random length and angle,
    vertices on the 1 cm grid imported footprints are snapped to."""
    k = draw(st.integers(3, 14))
    angles = sorted(draw(st.lists(st.floats(0, 2 * math.pi, exclude_max=True), min_size=k, max_size=k, unique=True)))
    radii = draw(st.lists(st.floats(0.5, 20.0), min_size=k, max_size=k))
    poly = Polygon([(round(r * math.cos(a), 2), round(r * math.sin(a), 2)) for r, a in zip(radii, angles)])
    return poly if poly.is_valid and poly.area > 1e-3 else Polygon([(0, 0), (1, 0), (0, 1)])


@settings(max_examples=120, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(rectilinear())
def test_rectilinear_footprints(polygon):
    parts = convex_parts(polygon)
    check_parts(polygon, parts)
    if not polygon.interiors:
        # Hertel-Mehlhorn keeps at most two diagonals per reflex vertex
        assert len(parts) <= 2 * reflex_count(polygon) + 1


@settings(max_examples=120, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(star())
def test_star_footprints(polygon):
    parts = convex_parts(polygon)
    check_parts(polygon, parts)
    assert len(parts) <= 2 * reflex_count(polygon) + 1
