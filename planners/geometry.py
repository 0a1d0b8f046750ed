"""Footprint geometry the planners' kernels share: packed convex polygons, signed
distance, and the required-altitude raster."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from urbansim.city import City


@dataclass(frozen=True)
class PackedPolygons:
    """Convex CCW footprints packed for the kernels: vertices (B, V, 2), counts, boxes, heights."""

    vertices: np.ndarray   # (B, V, 2) m, padded with the last vertex
    counts: np.ndarray     # (B,) vertices used
    bounds: np.ndarray     # (B, 4) x0, y0, x1, y1
    heights: np.ndarray    # (B,) m
    index: np.ndarray      # (B,) index of each building in city.buildings

    @property
    def size(self) -> int:
        return int(self.counts.shape[0])


def pack_buildings(city: City, min_height: float = -math.inf) -> PackedPolygons:
    """Footprints of the buildings taller than `min_height` (m), packed for the kernels."""
    chosen = [(i, b) for i, b in enumerate(city.buildings) if b.height > min_height]
    vmax = max((len(b.footprint) for _, b in chosen), default=3)
    vertices = np.zeros((len(chosen), vmax, 2))
    counts = np.zeros(len(chosen), dtype=np.int64)
    bounds = np.zeros((len(chosen), 4))
    heights = np.zeros(len(chosen))
    for k, (_, b) in enumerate(chosen):
        fp = np.asarray(b.footprint, dtype=float)
        vertices[k, :len(fp)] = fp
        vertices[k, len(fp):] = fp[-1]
        counts[k] = len(fp)
        bounds[k] = b.bounds
        heights[k] = b.height
    return PackedPolygons(vertices, counts, bounds, heights, np.array([i for i, _ in chosen], dtype=np.int64))


@numba.njit(cache=True)
def convex_sdist(px, py, verts, nv):  # pragma: no cover - jitted
    """Signed distance (m, negative inside) from (px, py) to a convex CCW polygon and its
    nearest boundary point."""
    inside = True
    best = np.inf
    qx = verts[0, 0]
    qy = verts[0, 1]
    for e in range(nv):
        ax = verts[e, 0]
        ay = verts[e, 1]
        f = e + 1 if e + 1 < nv else 0
        ex = verts[f, 0] - ax
        ey = verts[f, 1] - ay
        if ex * (py - ay) - ey * (px - ax) < 0.0:
            inside = False
        l2 = ex * ex + ey * ey
        s = 0.0
        if l2 > 0.0:
            s = ((px - ax) * ex + (py - ay) * ey) / l2
            s = min(max(s, 0.0), 1.0)
        cx = ax + s * ex
        cy = ay + s * ey
        d2 = (px - cx) * (px - cx) + (py - cy) * (py - cy)
        if d2 < best:
            best = d2
            qx = cx
            qy = cy
    d = math.sqrt(best)
    return (-d if inside else d), qx, qy


@numba.njit(cache=True)
def _sdist_many(points, verts, counts, out_d, out_k):  # pragma: no cover - jitted
    for i in range(points.shape[0]):
        best = np.inf
        kb = -1
        for b in range(counts.shape[0]):
            d, _, _ = convex_sdist(points[i, 0], points[i, 1], verts[b], counts[b])
            if d < best:
                best = d
                kb = b
        out_d[i] = best
        out_k[i] = kb


def signed_distance(points: np.ndarray, polys: PackedPolygons) -> tuple[np.ndarray, np.ndarray]:
    """(m,) signed distance from each (x, y) point to the nearest packed footprint, and its
    index into `polys` (-1, +inf where there are none)."""
    pts = np.ascontiguousarray(np.asarray(points, dtype=float).reshape(-1, 2))
    d = np.full(len(pts), np.inf)
    k = np.full(len(pts), -1, dtype=np.int64)
    if polys.size:
        _sdist_many(pts, polys.vertices, polys.counts, d, k)
    return d, k


@numba.njit(cache=True)
def _raise_raster(z, res, verts, counts, bounds, values, margin):  # pragma: no cover - jitted
    nx, ny = z.shape
    reach = margin + 0.7072 * res  # any point of a cell within `margin` of the footprint
    for b in range(counts.shape[0]):
        i0 = max(int(math.floor((bounds[b, 0] - reach) / res)), 0)
        i1 = min(int(math.ceil((bounds[b, 2] + reach) / res)), nx - 1)
        j0 = max(int(math.floor((bounds[b, 1] - reach) / res)), 0)
        j1 = min(int(math.ceil((bounds[b, 3] + reach) / res)), ny - 1)
        for i in range(i0, i1 + 1):
            cx = (i + 0.5) * res
            for j in range(j0, j1 + 1):
                if z[i, j] >= values[b]:
                    continue
                d, _, _ = convex_sdist(cx, (j + 0.5) * res, verts[b], counts[b])
                if d <= reach:
                    z[i, j] = values[b]


class AltitudeRaster:
    """Required altitude over the map, on a grid: `floor` in the open, roof + clearance
    within `margin` of a footprint of a building taller than `floor - clearance`.

    Conservative: a cell takes a building's value if any point of it is within `margin`.
    Lookups outside the map read the nearest edge cell.
    """

    def __init__(self, city: City, floor: float, clearance: float, margin: float, res: float = 0.2) -> None:
        self.res = float(res)
        self.margin = float(margin)
        l1, l2 = city.extent
        nx = max(int(math.ceil(l1 / res)), 1)
        ny = max(int(math.ceil(l2 / res)), 1)
        self.z = np.full((nx, ny), float(floor))
        polys = pack_buildings(city, min_height=floor - clearance)
        self.polys = polys
        if polys.size:
            _raise_raster(self.z, self.res, polys.vertices, polys.counts, polys.bounds,
                          polys.heights + clearance, self.margin)

    def lookup(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        nx, ny = self.z.shape
        i = np.clip((xy[:, 0] / self.res).astype(np.int64), 0, nx - 1)
        j = np.clip((xy[:, 1] / self.res).astype(np.int64), 0, ny - 1)
        return self.z[i, j]


@numba.njit(cache=True)
def raster_lookup(z, res, x, y):  # pragma: no cover - jitted
    nx, ny = z.shape
    i = int(x / res) if x > 0.0 else 0
    j = int(y / res) if y > 0.0 else 0
    if i >= nx:
        i = nx - 1
    if j >= ny:
        j = ny - 1
    return z[i, j]
