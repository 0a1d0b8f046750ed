"""The downward camera: which sampled ground points the swarm sees each tick.

A drone *observes* while it is active, inside the sensing band around the optimal altitude
(|z - h~| <= band, z the body position) and level enough (tilt, the angle between body z
and world z, at most `max_tilt_deg`). An observing drone's footprint is the disc of radius
h tan(fov / 2) on the ground, centred right under its camera, h the camera's height above
the ground; the camera sits at the body position plus R @ (0, 0, offset), offset -0.16 m
for the bundled quadrotor (read from the vehicle MJCF by the mission spec).

A ground point in the footprint is seen iff the straight segment from the camera to it is
clear of every building. Buildings are convex prisms (footprint extruded from 0 to H), the
same solids MuJoCo simulates as box and convex-mesh geoms, so the test is exact: the
segment is clipped (Cyrus-Beck) against the prism's half-spaces, its footprint edges plus
z <= H and z >= 0, and blocked iff a piece of it lies strictly inside.

A non-convex building of an imported city (`urbansim.realcity`) is the union of its convex
parts (`City.buildings`, split by `urbansim.convex`), so a segment is blocked by it iff it
is blocked by one of its parts; only a segment running within EPS of the vertical plane of
an inner edge between two parts, all the way through, can slip between their shrunk faces.

Epsilon: the prism is shrunk by `EPS` (1e-6 m) on every face before clipping, so a segment
that only touches a face, an edge or a corner is clear. In particular a ground point is an
endpoint of its segment on the plane z = 0, and a point on the ground right next to a wall
(or on the wall's base line) is seen unless the segment passes through the building.

The fast path (`DownwardCamera`) is a numba kernel: points are bucketed once in a uniform
grid (cell half the nominal footprint radius); each observing drone walks the cells under
its disc, keeps the buildings whose bounding boxes meet the box spanned by the camera and
the cell, and clips a point's segment only against those whose boxes meet the segment's
own box. Cells that no building can shadow (most of them) cost one distance test a point.
`reference_visibility` answers the same question with `mujoco.mj_multiRay` on the compiled
world; the tests hold the two against each other, and `benchmarks/bench_sensing.py` times
them side by side.
"""

from __future__ import annotations

import math

import mujoco
import numba
import numpy as np
import shapely

from urbansim.city import City
from urbansim.config import check_count
from urbansim.errors import ConfigError
from urbansim.spec import MissionSpec
from urbansim.world import BUILDING_GEOMGROUP

EPS = 1e-6  # m, faces are shrunk by this much: touching is not entering
MAX_GRID_CELLS = 1_000_000  # cells of the camera's point index, whatever the map and field of view
MAX_POINTS = 1_000_000  # ground points one camera keeps; each costs a few bytes per tick


def sample_ground_points(city: City, count: int = 10000,
                         rng: np.random.Generator | int | None = None) -> np.ndarray:
    """`count` points uniform over chi_free (the ground minus the footprints), (count, 2) m.

    Rejection sampling in the map rectangle, vectorised with `shapely.contains_xy`. All
    randomness comes from `rng` (a Generator, or a seed; None means seed 0).
    """
    count = check_count("points", count, 1, MAX_POINTS)
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(0 if rng is None else rng)
    free = city.free_space
    if free.is_empty or free.area <= 0:
        raise ConfigError("city", "has no free ground to sample points on")
    shapely.prepare(free)
    l1, l2 = city.extent
    share = free.area / (l1 * l2)
    out = np.empty((count, 2))
    filled = 0
    while filled < count:
        want = count - filled
        batch = rng.uniform((0.0, 0.0), (l1, l2), size=(int(want / share * 1.1) + 16, 2))
        keep = batch[shapely.contains_xy(free, batch[:, 0], batch[:, 1])][:want]
        out[filled:filled + len(keep)] = keep
        filled += len(keep)
    return out


# -- geometry tables ---------------------------------------------------------------------

def _building_tables(city: City) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per building: xy bounds (B, 4), height (B,), plane range (B + 1,), planes (P, 3).

    A plane row (nx, ny, c) is the half-space nx x + ny y <= c, outward unit normal, one
    per footprint edge (counter-clockwise vertices, so the outward normal is (ey, -ex)).
    """
    bounds = np.zeros((len(city.buildings), 4))
    heights = np.zeros(len(city.buildings))
    starts = [0]
    planes: list[tuple[float, float, float]] = []
    for k, b in enumerate(city.buildings):
        v = np.asarray(b.footprint, dtype=float)
        if shapely.Polygon(v).exterior.is_ccw is False:
            v = v[::-1]
        bounds[k] = (v[:, 0].min(), v[:, 1].min(), v[:, 0].max(), v[:, 1].max())
        heights[k] = b.height
        for j in range(len(v)):
            a, c = v[j], v[(j + 1) % len(v)]
            ex, ey = c - a
            length = math.hypot(ex, ey)
            if length <= 1e-12:
                continue
            nx, ny = ey / length, -ex / length
            planes.append((nx, ny, nx * a[0] + ny * a[1]))
        starts.append(len(planes))
    return bounds, heights, np.asarray(starts, dtype=np.int64), np.asarray(planes, dtype=float).reshape(-1, 3)


def _point_grid(points: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Bucket points in a uniform grid: (origin+shape (4,), cell starts, sorted xy, order)."""
    m = len(points)
    if m == 0:
        return np.array([0.0, 0.0, 1.0, 1.0]), np.zeros(2, dtype=np.int64), np.zeros((0, 2)), np.zeros(0, dtype=np.int64)
    lo = points.min(axis=0)
    hi = points.max(axis=0)
    nx = int(math.floor((hi[0] - lo[0]) / cell)) + 1
    ny = int(math.floor((hi[1] - lo[1]) / cell)) + 1
    ix = np.minimum(((points[:, 0] - lo[0]) / cell).astype(np.int64), nx - 1)
    iy = np.minimum(((points[:, 1] - lo[1]) / cell).astype(np.int64), ny - 1)
    key = iy * nx + ix
    order = np.argsort(key, kind="stable").astype(np.int64)
    counts = np.bincount(key, minlength=nx * ny)
    starts = np.zeros(nx * ny + 1, dtype=np.int64)
    np.cumsum(counts, out=starts[1:])
    grid = np.array([lo[0], lo[1], float(nx), float(ny)])
    return grid, starts, np.ascontiguousarray(points[order]), order


# -- kernels -----------------------------------------------------------------------------

# The helpers take their arrays one by one, not in tuples: numba reference-counts a tuple of
# arrays (and the arrays of some inlined helpers) on every call, which shows in a per-cell
# or per-point loop.

@numba.njit(cache=True, inline="always")
def _blocked(p0, p1, t0, t1, dx, dy, planes, num):  # pragma: no cover - jitted
    """True iff the segment camera + t (dx, dy, -cz) enters a shrunk prism (Cyrus-Beck).

    The prism's z faces are already folded into the starting interval [t0, t1]; the
    footprint edges are planes p0..p1 with per-camera numerators `num` (c - eps - n . cam).
    """
    for p in range(p0, p1):
        den = planes[p, 0] * dx + planes[p, 1] * dy
        if den == 0.0:
            if num[p] < 0.0:
                return False
        elif den < 0.0:
            t = num[p] / den
            if t > t0:
                t0 = t
        else:
            t = num[p] / den
            if t < t1:
                t1 = t
        if t0 >= t1:
            return False
    return True


@numba.njit(cache=True)
def _camera_candidates(cx, cy, cz, r, t1, eps, bounds, heights, plane_start, planes, cand, cand_t0, num):  # pragma: no cover - jitted
    """The per-camera pass: the buildings whose boxes meet the disc's square and that
    reach above the segments' lower end, into `cand` (their count is returned), with
    their z faces folded into a starting clip parameter `cand_t0` (a segment is below the
    shrunk roof H - eps for t > (cz - H + eps) / cz) and their edge numerators into `num`."""
    nc = 0
    for k in range(bounds.shape[0]):
        if bounds[k, 0] > cx + r or bounds[k, 2] < cx - r or bounds[k, 1] > cy + r or bounds[k, 3] < cy - r:
            continue
        t0 = (cz - heights[k] + eps) / cz
        if t0 < 0.0:
            t0 = 0.0
        if t0 >= t1:
            continue
        cand[nc] = k
        cand_t0[nc] = t0
        nc += 1
        for p in range(plane_start[k], plane_start[k + 1]):
            num[p] = planes[p, 2] - eps - (planes[p, 0] * cx + planes[p, 1] * cy)
    return nc


@numba.njit(cache=True)
def _cell_candidates(bx0, bx1, by0, by1, nc, bounds, cand, cell_cand):  # pragma: no cover - jitted
    """The per-cell filter: the camera's candidates (indices into `cand`) whose boxes meet
    the box [bx0, bx1] x [by0, by1] around the cell and the camera, the only buildings a
    segment from the camera into the cell can reach, into `cell_cand`; returns their count."""
    ncc = 0
    for c in range(nc):
        k = cand[c]
        if bounds[k, 0] > bx1 or bounds[k, 2] < bx0 or bounds[k, 1] > by1 or bounds[k, 3] < by0:
            continue
        cell_cand[ncc] = c
        ncc += 1
    return ncc


@numba.njit(cache=True, inline="always")
def _mark_all(out, order, s0, s1):  # pragma: no cover - jitted
    """Marks every point s0..s1 of a cell that lies wholly inside the disc and that no
    building can shadow."""
    for s in range(s0, s1):
        out[order[s]] = 1


@numba.njit(cache=True, inline="always")
def _mark_in_disc(out, order, pts, s0, s1, cx, cy, r2):  # pragma: no cover - jitted
    """Marks the points s0..s1 of a cell no building can shadow that lie within the disc
    (radius^2 `r2` around (cx, cy)), without branching on them."""
    for s in range(s0, s1):
        dx = pts[s, 0] - cx
        dy = pts[s, 1] - cy
        j = order[s]
        out[j] |= np.uint8(dx * dx + dy * dy <= r2)


@numba.njit(cache=True, inline="always")
def _sight_clear(px, py, cx, cy, t1, ncc, cell_cand, cand, cand_t0, bounds, plane_start, planes, num):  # pragma: no cover - jitted
    """The per-point occlusion test: True iff the segment from the camera to the ground
    point (px, py) enters none of the cell's candidates; a segment is clipped only against
    those whose boxes meet its own box."""
    sx0 = min(px, cx)
    sx1 = max(px, cx)
    sy0 = min(py, cy)
    sy1 = max(py, cy)
    dx = px - cx
    dy = py - cy
    for cc in range(ncc):
        c = cell_cand[cc]
        k = cand[c]
        if bounds[k, 0] > sx1 or bounds[k, 2] < sx0 or bounds[k, 1] > sy1 or bounds[k, 3] < sy0:
            continue
        if _blocked(plane_start[k], plane_start[k + 1], cand_t0[c], t1, dx, dy, planes, num):
            return False
    return True


@numba.njit(cache=True, inline="always")
def _gap(c, lo, hi):  # pragma: no cover - jitted
    """Distance from c to the interval [lo, hi] (0 inside it)."""
    if c < lo:
        return lo - c
    if c > hi:
        return c - hi
    return 0.0


@numba.njit(cache=True, inline="always")
def _cell_span(c, r, g0, cell, count):  # pragma: no cover - jitted
    """The first and last grid index along one axis whose cells meet [c - r, c + r]."""
    return max(int(math.floor((c - r - g0) / cell)), 0), min(int(math.floor((c + r - g0) / cell)), count - 1)


@numba.njit(cache=True, inline="always")
def _disc_overlap(cx, xlo, xhi, ddy, fy, r2):  # pragma: no cover - jitted
    """How a cell [xlo, xhi] x (its row) lies to the disc of radius^2 `r2` around the
    camera: (meets, wholly inside), from the row's distance `ddy` to the camera and its
    far extent `fy`; both tests with a margin for rounding (a cell on the rim is tested
    point by point)."""
    ddx = _gap(cx, xlo, xhi)
    if ddx * ddx + ddy * ddy > r2 * (1.0 + 1e-12) + 1e-12:
        return False, False
    fx = max(abs(xlo - cx), abs(xhi - cx)) + 1e-9
    return True, fx * fx + fy * fy <= r2 * (1.0 - 1e-12)


@numba.njit(cache=True)
def _visibility(cams, radii, use, grid, cell_start, pts, order, bounds, heights, plane_start, planes,
                cell, eps, seen, matrix, per_drone):  # pragma: no cover - jitted
    """Mark seen points (uint8 0/1): OR over drones into `seen` (m,), or per drone into `matrix` (n, m).

    Per camera: the buildings whose boxes meet the disc's square, their z faces folded into
    a starting clip interval and their edge numerators precomputed; then per grid cell
    under the disc, the buildings a segment into that cell can reach. A cell that reaches
    none (the common case) marks its in-disc points without branching on them.
    """
    n = cams.shape[0]
    nb = bounds.shape[0]
    gx0 = grid[0]
    gy0 = grid[1]
    gnx = int(grid[2])
    gny = int(grid[3])
    cand = np.empty(nb, dtype=np.int64)
    cand_t0 = np.empty(nb)
    cell_cand = np.empty(nb, dtype=np.int64)
    num = np.empty(planes.shape[0])
    for i in range(n):
        if not use[i]:
            continue
        r = radii[i]
        if not (r > 0.0):
            continue
        cx = cams[i, 0]
        cy = cams[i, 1]
        cz = cams[i, 2]
        if not (cz > eps):
            continue
        out = matrix[i] if per_drone else seen
        r2 = r * r
        t1 = 1.0 - eps / cz   # the segment is above the shrunk floor for t < t1
        nc = _camera_candidates(cx, cy, cz, r, t1, eps, bounds, heights, plane_start, planes, cand, cand_t0, num)
        ix0, ix1 = _cell_span(cx, r, gx0, cell, gnx)
        iy0, iy1 = _cell_span(cy, r, gy0, cell, gny)
        for iy in range(iy0, iy1 + 1):
            ylo = gy0 + iy * cell
            yhi = ylo + cell
            ddy = _gap(cy, ylo, yhi)
            if ddy * ddy > r2:
                continue
            fy = max(abs(ylo - cy), abs(yhi - cy)) + 1e-9
            row = iy * gnx
            for ix in range(ix0, ix1 + 1):
                s0 = cell_start[row + ix]
                s1 = cell_start[row + ix + 1]
                if s0 == s1:
                    continue
                xlo = gx0 + ix * cell
                xhi = xlo + cell
                meets, full = _disc_overlap(cx, xlo, xhi, ddy, fy, r2)
                if not meets:
                    continue
                ncc = _cell_candidates(min(xlo, cx) - 1e-9, max(xhi, cx) + 1e-9, min(ylo, cy) - 1e-9,
                                       max(yhi, cy) + 1e-9, nc, bounds, cand, cell_cand)
                if ncc == 0:   # nothing can shadow the cell: no occlusion test
                    if full:   # nor a distance test
                        _mark_all(out, order, s0, s1)
                    else:
                        _mark_in_disc(out, order, pts, s0, s1, cx, cy, r2)
                    continue
                for s in range(s0, s1):
                    j = order[s]
                    if out[j]:   # seen already (by another drone)
                        continue
                    px = pts[s, 0]
                    py = pts[s, 1]
                    dx = px - cx
                    dy = py - cy
                    if not full and dx * dx + dy * dy > r2:
                        continue
                    if _sight_clear(px, py, cx, cy, t1, ncc, cell_cand, cand, cand_t0, bounds, plane_start, planes, num):
                        out[j] = 1


@numba.njit(cache=True)
def _camera_state(positions, quaternions, active, offset, altitude, band, cos_max_tilt, tan_half,
                  cams, radii, observing):  # pragma: no cover - jitted
    """Camera positions, footprint radii and the observing mask, per drone."""
    n = positions.shape[0]
    for i in range(n):
        w = quaternions[i, 0]
        x = quaternions[i, 1]
        y = quaternions[i, 2]
        z = quaternions[i, 3]
        q2 = w * w + x * x + y * y + z * z
        px = positions[i, 0]
        py = positions[i, 1]
        pz = positions[i, 2]
        ok = q2 > 0.0 and math.isfinite(q2) and math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)
        if not ok:
            cams[i, 0] = px
            cams[i, 1] = py
            cams[i, 2] = pz
            radii[i] = 0.0
            observing[i] = False
            continue
        s = 2.0 / q2
        # third column of the rotation matrix: body z in the world frame
        zx = s * (x * z + w * y)
        zy = s * (y * z - w * x)
        zz = 1.0 - s * (x * x + y * y)
        cams[i, 0] = px + offset * zx
        cams[i, 1] = py + offset * zy
        cams[i, 2] = pz + offset * zz
        h = cams[i, 2]
        radii[i] = h * tan_half if h > 0.0 else 0.0
        observing[i] = bool(active[i]) and abs(pz - altitude) <= band and zz >= cos_max_tilt


# -- the sensor --------------------------------------------------------------------------

class DownwardCamera:
    """A `GroundSensor`: every drone's downward camera over a fixed set of ground points.

    Everything it needs but the points comes from the mission's `spec`: the city, the
    sensing altitude, band, tilt limit and field of view, and the camera's offset on the
    vehicle. `points` (m, 2) are the ground points, metres.
    """

    def __init__(self, spec: MissionSpec, points: np.ndarray) -> None:
        points = np.asarray(points, dtype=float)
        if points.ndim != 2 or points.shape[1] != 2 or not np.isfinite(points).all():
            raise ConfigError("points", f"must be a finite (m, 2) array of ground xy in metres, got shape {points.shape}")
        self.spec = spec
        self.city = spec.city
        self.points = points.copy()
        self.camera_offset = float(spec.camera_offset)
        self._tan_half = spec.tan_half_fov
        self._cos_max_tilt = math.cos(math.radians(spec.sensing.max_tilt_deg))
        l1, l2 = spec.city.extent
        # a narrow field of view over a large map would want billions of cells: the grid is
        # an index only (visibility is exact for any cell), so its size is bounded instead
        self.cell = max(spec.footprint_radius / 2, 0.1, math.sqrt(l1 * l2 / MAX_GRID_CELLS))
        self._grid, self._cell_start, self._pts, self._order = _point_grid(self.points, self.cell)
        self._bounds, self._heights, self._plane_start, self._planes = _building_tables(self.city)
        self._empty_matrix = np.zeros((1, 1), dtype=np.uint8)

    def footprint_radius(self, camera_height: float | np.ndarray) -> float | np.ndarray:
        """Ground disc radius, m, for a camera `camera_height` m above the ground."""
        return np.maximum(camera_height, 0.0) * self._tan_half

    @property
    def n_points(self) -> int:
        return len(self.points)

    def camera_state(self, positions: np.ndarray, quaternions: np.ndarray,
                     active: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(camera positions (n, 3), footprint radii (n,), observing (n,)) for body poses."""
        positions = np.ascontiguousarray(positions, dtype=float)
        quaternions = np.ascontiguousarray(quaternions, dtype=float)
        n = positions.shape[0]
        active = np.ones(n, dtype=bool) if active is None else np.ascontiguousarray(active, dtype=bool)
        cams = np.empty((n, 3))
        radii = np.empty(n)
        observing = np.empty(n, dtype=bool)
        _camera_state(positions, quaternions, active, self.camera_offset, self.spec.altitude, self.spec.band,
                      self._cos_max_tilt, self._tan_half, cams, radii, observing)
        return cams, radii, observing

    def observe(self, positions: np.ndarray, quaternions: np.ndarray,
                active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(observing (n,) bool, seen (m,) bool): the points some observing drone sees now."""
        cams, radii, observing = self.camera_state(positions, quaternions, active)
        seen = np.zeros(self.n_points, dtype=bool)
        self._run(cams, radii, observing, seen.view(np.uint8), self._empty_matrix, False)
        return observing, seen

    def visibility(self, camera_positions: np.ndarray, radii: np.ndarray | float | None = None) -> np.ndarray:
        """(n, m) bool: point j in camera i's disc and in its line of sight (no band/tilt test).

        `radii` defaults to the footprint radius at each camera's height.
        """
        cams = np.ascontiguousarray(camera_positions, dtype=float).reshape(-1, 3)
        n = len(cams)
        if radii is None:
            radii = self.footprint_radius(cams[:, 2])
        radii = np.ascontiguousarray(np.broadcast_to(np.asarray(radii, dtype=float), (n,)))
        matrix = np.zeros((n, self.n_points), dtype=bool)
        self._run(cams, radii, np.ones(n, dtype=bool), np.zeros(0, dtype=np.uint8), matrix.view(np.uint8), True)
        return matrix

    def _run(self, cams, radii, use, seen, matrix, per_drone) -> None:
        _visibility(cams, radii, use, self._grid, self._cell_start, self._pts, self._order, self._bounds,
                    self._heights, self._plane_start, self._planes, self.cell, EPS, seen, matrix, per_drone)


def reference_visibility(world, camera_positions: np.ndarray, points: np.ndarray,
                         radius: float | np.ndarray, eps: float = EPS) -> np.ndarray:
    """(n, m) bool by ray casting in MuJoCo: the reference the fast path is checked against.

    For each camera, one `mj_multiRay` from the camera to every point within `radius`
    (scalar or (n,), horizontal distance) of it, building geoms only (geom group 3).
    Seen iff no building is hit closer than the point's distance minus `eps`.
    """
    model, data = world.model, world.data
    cams = np.asarray(camera_positions, dtype=float).reshape(-1, 3)
    points = np.asarray(points, dtype=float)
    n, m = len(cams), len(points)
    radii = np.broadcast_to(np.asarray(radius, dtype=float), (n,))
    out = np.zeros((n, m), dtype=bool)
    ground = np.column_stack([points, np.zeros(m)])
    for i in range(n):
        if not cams[i, 2] > 0.0:
            continue  # a camera at or below the ground sees nothing
        d = points - cams[i, :2]
        inside = np.flatnonzero(np.einsum("ij,ij->i", d, d) <= radii[i] * radii[i])
        if len(inside) == 0:
            continue
        vec = ground[inside] - cams[i]
        length = np.linalg.norm(vec, axis=1)
        unit = np.ascontiguousarray(vec / length[:, None])
        geomid = np.full(len(inside), -1, dtype=np.int32)
        dist = np.full(len(inside), -1.0)
        mujoco.mj_multiRay(model, data, np.ascontiguousarray(cams[i]), unit.ravel(), BUILDING_GEOMGROUP,
                           1, -1, geomid, dist, None, len(inside), mujoco.mjMAXVAL)
        hit = (geomid >= 0) & (dist >= 0) & (dist < length - eps)
        out[i, inside[~hit]] = True
    return out
