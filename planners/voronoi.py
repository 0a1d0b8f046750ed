"""Multi-agent Voronoi cover (paper Algorithm 5): Lloyd iteration on the drones' positions.

The generators are the drones' projections onto the map. The Voronoi partition of the map
(not of the plane) comes from `scipy.spatial.Voronoi` on 5n points: the generators and
their mirror images across the map's four edges; the cells of the n originals are then
exactly the map's bounded Voronoi cells. Each drone flies toward the centroid of its cell
(uniform density over the map, as in the paper) and the cells are recomputed from where
the drones actually are, so the team performs continuous Lloyd descent.

Refresh: the partition (one Qhull call, ~0.7 ms for 25 drones) is recomputed every
`refresh_ticks` ticks (default 10, i.e. 1 s); in between the goals stand. Cell polygons
come from shapely's vectorised constructors (`shapely.linearrings` on the ragged vertex
lists); centroids and energies from the cells' vertex moments in numpy (`np.bincount` over
the ragged lists), with no per-drone Python loop.

Ill-posed goals: a centroid may fall inside a building. By default (the paper) the drone
goes there anyway: flyOverBuildings makes it hover over the roof at roof + clearance, not
observing. With `free_space_targets=True` the goal is the centroid of the cell's free
part (cell minus footprints); if that is not reachable at h~ (inside or within the
flyover keep-out of a footprint too tall to pass), the nearest reachable point of the
cell, or failing that of the map, is taken instead.

Module functions for analysis and tests: `bounded_voronoi`, `voronoi_cells`,
`cell_centroids`, `coverage_energy` (sum_i integral over V_i of |q - p_i|^2 dq) and
`lloyd_step`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from scipy.spatial import Voronoi

from planners.base import (PLANNERS, FlyoverConfig, HoldsGoals, LayeredPlanner, PlannerEntry,
                           param)
from planners.flyover import flying_over
from urbansim.city import City
from urbansim.protocols import Targets
from urbansim.spec import MissionSpec


@dataclass(frozen=True)
class VoronoiConfig(FlyoverConfig):
    """Voronoi: each drone steps toward the centroid of its Voronoi cell of the map."""

    refresh_ticks: int = param(10, "ticks", low=1, high=1000, doc="ticks between partition updates")
    free_space_targets: bool = param(False, doc="goal = centroid of the cell's free part, kept reachable "
                                                "(False: the paper's centroid of the whole cell)")


def _condition(points: np.ndarray, extent: tuple[float, float]) -> np.ndarray:
    """Generators strictly inside the map and pairwise distinct, so Qhull never degenerates."""
    l1, l2 = extent
    eps = 1e-6 * max(l1, l2)
    p = np.array(points, dtype=float).reshape(-1, 2)
    p[:, 0] = np.clip(p[:, 0], eps, l1 - eps)
    p[:, 1] = np.clip(p[:, 1], eps, l2 - eps)
    if len(p) > 1:
        order = np.lexsort((p[:, 1], p[:, 0]))
        q = p[order]
        dup = np.flatnonzero(np.all(np.abs(np.diff(q, axis=0)) < 1e-7 * max(l1, l2), axis=1)) + 1
        if dup.size:  # nudge repeats apart deterministically (e.g. drones stacked in z)
            k = np.arange(1, dup.size + 1)
            q[dup] += 1e-4 * max(l1, l2) * np.column_stack([np.cos(2.4 * k), np.sin(2.4 * k)])
            # a nudge out of the map is mirrored back in, not clipped: clipping could put a
            # repeat back onto its twin (a stack in a corner), and golden-angle steps never
            # mirror onto one another
            for axis, top in ((0, l1), (1, l2)):
                c = q[:, axis]
                c = np.where(c > top - eps, 2.0 * (top - eps) - c, c)
                q[:, axis] = np.where(c < eps, 2.0 * eps - c, c)
            p[order] = q
    return p


def bounded_voronoi(points: np.ndarray, extent: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The map's Voronoi cells of `points` (n, 2) by mirroring across the four edges.

    Returns (vertices (m, 2), offsets (n + 1,)): cell i's counter-clockwise vertices are
    vertices[offsets[i]:offsets[i + 1]].
    """
    l1, l2 = extent
    p = _condition(points, extent)
    n = len(p)
    if n == 1:
        verts = np.array([[0.0, 0.0], [l1, 0.0], [l1, l2], [0.0, l2]])
        return verts, np.array([0, 4])
    mirrored = np.vstack([p, p * [-1, 1], np.column_stack([2 * l1 - p[:, 0], p[:, 1]]),
                          p * [1, -1], np.column_stack([p[:, 0], 2 * l2 - p[:, 1]])])
    vor = Voronoi(mirrored)
    regions = [vor.regions[r] for r in vor.point_region[:n]]
    counts = np.array([len(r) for r in regions])
    idx = np.concatenate(regions)
    verts = vor.vertices[idx]
    offsets = np.concatenate([[0], np.cumsum(counts)])
    owner = np.repeat(np.arange(n), counts)
    # order each cell's vertices counter-clockwise about the cell's vertex mean
    mean = np.add.reduceat(verts, offsets[:-1], axis=0) / counts[:, None]
    ang = np.arctan2(verts[:, 1] - mean[owner, 1], verts[:, 0] - mean[owner, 0])
    order = np.lexsort((ang, owner))
    verts = verts[order]
    # the mirror construction makes the cells lie in the map up to round-off
    verts[:, 0] = np.clip(verts[:, 0], 0.0, l1)
    verts[:, 1] = np.clip(verts[:, 1], 0.0, l2)
    return verts, offsets


def _moments(verts: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area, first moment (n, 2) and polar second moment about the origin of each cell."""
    n = len(offsets) - 1
    counts = np.diff(offsets)
    owner = np.repeat(np.arange(n), counts)
    nxt = np.arange(len(verts)) + 1
    nxt[offsets[1:] - 1] = offsets[:-1]
    x0, y0 = verts[:, 0], verts[:, 1]
    x1, y1 = verts[nxt, 0], verts[nxt, 1]
    cr = x0 * y1 - x1 * y0
    area = np.bincount(owner, cr, n) / 2
    mx = np.bincount(owner, (x0 + x1) * cr, n) / 6
    my = np.bincount(owner, (y0 + y1) * cr, n) / 6
    ixx = np.bincount(owner, (x0 * x0 + x0 * x1 + x1 * x1) * cr, n) / 12
    iyy = np.bincount(owner, (y0 * y0 + y0 * y1 + y1 * y1) * cr, n) / 12
    return area, np.column_stack([mx, my]), ixx + iyy


def voronoi_cells(points: np.ndarray, extent: tuple[float, float]) -> np.ndarray:
    """The cells as an (n,) array of shapely Polygons."""
    verts, offsets = bounded_voronoi(points, extent)
    owner = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    return shapely.polygons(shapely.linearrings(verts, indices=owner))


def cell_centroids(points: np.ndarray, extent: tuple[float, float]) -> np.ndarray:
    """Centroid of each drone's cell under the uniform density over the map, (n, 2)."""
    verts, offsets = bounded_voronoi(points, extent)
    area, first, _ = _moments(verts, offsets)
    return first / area[:, None]


def coverage_energy(points: np.ndarray, extent: tuple[float, float]) -> float:
    """sum_i integral over V_i of |q - p_i|^2 dq, the cost Lloyd's iteration descends."""
    p = _condition(points, extent)
    verts, offsets = bounded_voronoi(p, extent)
    area, first, polar = _moments(verts, offsets)
    return float(np.sum(polar - 2 * np.einsum("ij,ij->i", p, first) + area * np.einsum("ij,ij->i", p, p)))


def lloyd_step(points: np.ndarray, extent: tuple[float, float]) -> np.ndarray:
    """One full Lloyd step: every generator moved to its cell's centroid."""
    return cell_centroids(points, extent)


def reachable_region(spec: MissionSpec, config: FlyoverConfig) -> shapely.Geometry:
    """Where a drone can stand at h~: the map box (less the edge margin) minus the flyover
    keep-out of every footprint too tall to pass over."""
    city = spec.city
    region = shapely.box(*spec.map_box)
    tall = [b.polygon for b in city.buildings if b.height > spec.altitude - spec.clearance]
    if tall:
        region = region.difference(shapely.union_all(tall).buffer(config.flyover_margin + 0.3))
    return region


def free_space_goals(cells: np.ndarray, city: City, region: shapely.Geometry) -> np.ndarray:
    """Centroid of each cell's free part, moved to the nearest reachable point when needed."""
    parts = shapely.intersection(cells, city.free_space)
    empty = shapely.is_empty(parts) | (shapely.area(parts) <= 1e-12)
    goals = shapely.get_coordinates(shapely.centroid(np.where(empty, cells, parts)))
    ok = shapely.contains_xy(region, goals[:, 0], goals[:, 1])
    if not ok.all() and not region.is_empty:
        bad = np.flatnonzero(~ok)
        local = shapely.intersection(cells[bad], region)
        local = np.where(shapely.is_empty(local), region, local)
        pts = shapely.points(goals[bad])
        goals[bad] = shapely.get_coordinates(shapely.shortest_line(local, pts))[0::2]
    return goals


class VoronoiCore(HoldsGoals):
    """Lloyd descent on the drones' positions (see the module docstring)."""

    def __init__(self, config: VoronoiConfig) -> None:
        self.config = config

    def reset(self, spec: MissionSpec, start_positions: np.ndarray, rng: np.random.Generator) -> None:
        self.spec = spec
        self.city = spec.city
        self.n = len(start_positions)
        self.extent = spec.city.extent
        self.goals = np.asarray(start_positions, dtype=float)[:, :2].copy()
        self.region = reachable_region(spec, self.config) if self.config.free_space_targets else None
        self.tick_index = 0

    def refresh(self, xy: np.ndarray) -> None:
        if self.config.free_space_targets:
            self.goals = free_space_goals(voronoi_cells(xy, self.extent), self.city, self.region)
        else:
            self.goals = cell_centroids(xy, self.extent)


    def plan(self, t: float, positions: np.ndarray, velocities: np.ndarray) -> Targets:
        if self.tick_index % self.config.refresh_ticks == 0:
            self.refresh(positions[:, :2])
        self.tick_index += 1
        return self.held.copy()


def build(config: VoronoiConfig) -> LayeredPlanner:
    return flying_over("voronoi", config, VoronoiCore(config))


PLANNERS.register("voronoi", PlannerEntry(VoronoiConfig, build,
                                          "Lloyd iteration: each drone toward its Voronoi cell's centroid"))
