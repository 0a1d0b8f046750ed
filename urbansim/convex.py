"""Convex decomposition of a building footprint: the one place a true polygon becomes parts.

MuJoCo collides convex geoms only, and the camera's occlusion kernel (`urbansim.sensing`)
clips sight lines against convex prisms, so a footprint that is not convex (an L, a U, a
block with a courtyard) is stood for by convex parts whose union is exactly the polygon.

`convex_parts(polygon)` does it in two steps:

1. a constrained Delaunay triangulation of the polygon, holes included
   (`shapely.constrained_delaunay_triangles`, GEOS): triangles over the polygon's own
   vertices, no new points, so the parts share the polygon's coordinates bit for bit;
2. Hertel-Mehlhorn merging: the triangulation's inner edges are visited longest first,
   and an edge is removed (its two pieces merged) whenever the merged piece is still
   convex. Only the two ends of the removed edge can become reflex, so each test looks at
   two corners. The result has at most four times the fewest convex parts possible.

A polygon that is already convex and has no holes comes back as its one part. Vertices of
every part are counter-clockwise, with collinear vertices dropped, and the parts'
interiors are disjoint: they meet along shared edges only.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from shapely.geometry import Polygon

Part = tuple[tuple[float, float], ...]

_COLLINEAR = 1e-9  # |cross| <= this x |u| |v|: a straight corner (coordinates are in metres)


def convex_parts(polygon: Polygon) -> tuple[Part, ...]:
    """Counter-clockwise convex parts whose union is `polygon` (a valid shapely Polygon)."""
    if polygon.is_empty or polygon.area <= 0.0:
        return ()
    # exactly collinear vertices (a neighbour's wall ending on ours) would only split pieces
    polygon = shapely.simplify(polygon, 0.0)
    if not polygon.interiors and math.isclose(polygon.area, polygon.convex_hull.area, rel_tol=1e-12, abs_tol=0.0):
        ring = _drop_straight(_ccw(list(polygon.exterior.coords)[:-1]))
        return (ring,)
    triangles = shapely.constrained_delaunay_triangles(polygon)
    index: dict[tuple[float, float], int] = {}
    coords: list[tuple[float, float]] = []
    pieces: dict[int, list[int]] = {}
    for tri in getattr(triangles, "geoms", []):
        ring = _ccw([(float(x), float(y)) for x, y in list(tri.exterior.coords)[:-1]])
        if abs(_area(ring)) <= 1e-12:
            continue  # a sliver of zero area covers nothing; its edges stay outer edges
        ids = []
        for v in ring:
            if v not in index:
                index[v] = len(coords)
                coords.append(v)
            ids.append(index[v])
        pieces[len(pieces)] = ids
    xy = np.asarray(coords, dtype=float)
    owner: dict[tuple[int, int], int] = {}
    for pid, ids in pieces.items():
        for k in range(len(ids)):
            owner[(ids[k], ids[(k + 1) % len(ids)])] = pid
    inner = sorted({(min(a, b), max(a, b)) for a, b in owner if (b, a) in owner},
                   key=lambda e: (-float(np.hypot(*(xy[e[0]] - xy[e[1]]))), e))
    for a, b in inner:
        p, q = owner.get((a, b)), owner.get((b, a))
        if p is None or q is None or p == q:
            continue  # the edge was already merged away
        merged = _merge(pieces[p], pieces[q], a, b)
        if merged is None or not (_convex_corner(xy, merged, a) and _convex_corner(xy, merged, b)):
            continue
        del pieces[q]
        pieces[p] = merged
        del owner[(a, b)], owner[(b, a)]
        for k in range(len(merged)):
            owner[(merged[k], merged[(k + 1) % len(merged)])] = p
    return tuple(_drop_straight([coords[i] for i in ids]) for ids in pieces.values())


def _merge(p: list[int], q: list[int], a: int, b: int) -> list[int] | None:
    """The piece p + q across their shared edge: p runs a -> b, q runs b -> a."""
    if a not in p or b not in q:
        return None
    i = p.index(b)
    from_b = p[i:] + p[:i]               # b, ..., a
    j = q.index(a)
    from_a = q[j:] + q[:j]               # a, ..., b
    if from_b[-1] != a or from_a[-1] != b:
        return None
    merged = from_b + from_a[1:-1]
    return merged if len(set(merged)) == len(merged) else None


def _convex_corner(xy: np.ndarray, ring: list[int], v: int) -> bool:
    """True iff the corner at vertex v of the counter-clockwise ring turns left or goes
    straight on (a reversal, a spike, is not convex)."""
    k = ring.index(v)
    u, w = xy[ring[k - 1]], xy[ring[(k + 1) % len(ring)]]
    d1 = xy[v] - u
    d2 = w - xy[v]
    cross = d1[0] * d2[1] - d1[1] * d2[0]
    scale = float(np.hypot(*d1) * np.hypot(*d2))
    if cross > _COLLINEAR * scale:
        return True
    return abs(cross) <= _COLLINEAR * scale and float(d1 @ d2) > 0.0


def _area(ring: list[tuple[float, float]]) -> float:
    return 0.5 * sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(ring, ring[1:] + ring[:1]))


def _ccw(ring: list[tuple[float, float]]) -> list[tuple[float, float]]:
    return ring if _area(ring) > 0 else ring[::-1]


def _drop_straight(ring: list[tuple[float, float]]) -> Part:
    """The ring without vertices where it goes straight on (a merge leaves them behind)."""
    out = list(ring)
    changed = True
    while changed and len(out) > 3:
        changed = False
        for k in range(len(out)):
            u, v, w = out[k - 1], out[k], out[(k + 1) % len(out)]
            d1 = (v[0] - u[0], v[1] - u[1])
            d2 = (w[0] - v[0], w[1] - v[1])
            cross = d1[0] * d2[1] - d1[1] * d2[0]
            if abs(cross) <= _COLLINEAR * math.hypot(*d1) * math.hypot(*d2) and d1[0] * d2[0] + d1[1] * d2[1] > 0:
                del out[k]
                changed = True
                break
    return tuple(out)
