"""The downward camera: footprint, band, tilt and occlusion, held against independent geometry.

The fast kernel is compared with MuJoCo's own ray caster (`mj_multiRay` through
`reference_visibility`) on random poses in every preset city and on a hand-made city of
rotated convex prisms (MuJoCo mesh geoms); the occlusion tests compute each building's
shadow analytically with shapely, not with the code under test.
"""

import math
import warnings

import mujoco
import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Polygon

from helpers import run_under_boundscheck
from urbansim.city import Building, City
from urbansim.citygen import preset_city, preset_names
from urbansim.errors import ConfigError
from urbansim.sensing import EPS, DownwardCamera, reference_visibility, sample_ground_points
from urbansim.world import WorldConfig, build_world
from urbansim.spec import MissionSpec, SensingSpec

CAMERA_OFFSET = -0.16
TAN45 = 1.0
AMBIGUOUS = 1e-3  # m: a segment this close to a building's surface may go either way


def _rotated_rect(cx, cy, w, h, angle):
    c, s = math.cos(angle), math.sin(angle)
    corners = [(-w / 2, -h / 2), (w / 2, -h / 2), (w / 2, h / 2), (-w / 2, h / 2)]
    return tuple((round(cx + c * x - s * y, 6), round(cy + s * x + c * y, 6)) for x, y in corners)


def mesh_city() -> City:
    """Convex, non-axis-aligned footprints: MuJoCo builds them as mesh geoms."""
    buildings = (
        Building(_rotated_rect(12.0, 12.0, 8.0, 5.0, 0.5), 9.0),
        Building(_rotated_rect(30.0, 10.0, 6.0, 6.0, 0.9), 3.0),
        Building(((20.0, 24.0), (28.0, 26.0), (26.0, 32.0), (19.0, 30.0)), 14.0),
        Building(((5.0, 28.0), (11.0, 26.0), (12.0, 33.0), (8.0, 36.0), (4.0, 33.0)), 2.2),
        Building(((34.0, 22.0), (40.0, 22.0), (40.0, 30.0), (34.0, 30.0)), 25.0),
    )
    return City("meshes", (45.0, 40.0), buildings)


def shadow_city() -> City:
    # slabs 2 m thick: a drone beside one has ground behind it inside its footprint disc
    tall = Building(((10.0, 10.0), (12.0, 10.0), (12.0, 20.0), (10.0, 20.0)), 20.0)
    short = Building(((26.0, 10.0), (28.0, 10.0), (28.0, 20.0), (26.0, 20.0)), 2.0)
    return City("shadows", (42.0, 30.0), (tall, short))


# -- independent geometry ------------------------------------------------------------------

def prism_halfspaces(b: Building):
    """(normals (K, 3), offsets (K,)): n . p <= c inside the prism, outward unit normals."""
    v = np.asarray(b.footprint, dtype=float)
    if not Polygon(v).exterior.is_ccw:
        v = v[::-1]
    normals, offsets = [], []
    for a, c in zip(v, np.roll(v, -1, axis=0)):
        e = c - a
        if np.hypot(*e) == 0.0:
            continue  # a repeated vertex bounds nothing
        n = np.array([e[1], -e[0], 0.0]) / np.hypot(*e)
        normals.append(n)
        offsets.append(n[:2] @ a)
    normals += [np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0])]
    offsets += [b.height, 0.0]
    return np.array(normals), np.array(offsets)


def segment_depth(p0, p1, b: Building) -> float:
    """max over the segment of the smallest half-space slack of the prism.

    > 0: the segment goes that deep into the prism; < 0: every point of the segment
    violates some face by at least that much, so its distance to the prism is at least
    |value|. Solved exactly: the slack min_k (a_k + b_k t) is concave and piecewise
    linear in t, so its maximum on [0, 1] is at an end or where two faces cross.
    """
    normals, offsets = prism_halfspaces(b)
    d = p1 - p0
    a = offsets - normals @ p0
    s = -(normals @ d)
    ts = [0.0, 1.0]
    for i in range(len(a)):
        for j in range(i + 1, len(a)):
            if s[i] != s[j]:
                t = (a[j] - a[i]) / (s[i] - s[j])
                if 0.0 < t < 1.0:
                    ts.append(t)
    ts = np.array(ts)
    return float(np.max(np.min(a[None, :] + s[None, :] * ts[:, None], axis=1)))


def margin(cam, point_xy, city: City) -> float:
    """How far the camera -> point segment is from changing its blocked/clear answer."""
    p0 = np.asarray(cam, dtype=float)
    p1 = np.array([point_xy[0], point_xy[1], 0.0])
    return min(abs(segment_depth(p0, p1, b)) for b in city.buildings)


def shadow_blocked(cam, point_xy, b: Building) -> bool | None:
    """Analytic shadow of a prism; None where the answer is within 1 mm of flipping.

    The 2D segment from the camera's xy to the point crosses the footprint on [t_in, t_out];
    height falls along the ray, so the ray is inside the prism iff its height where it
    leaves the footprint column is below the roof.
    """
    poly = b.polygon
    seg = LineString([tuple(cam[:2]), tuple(point_xy)])
    inter = seg.intersection(poly)
    if inter.is_empty or inter.length < AMBIGUOUS:
        return None if seg.distance(poly.exterior) < AMBIGUOUS else False
    length = seg.length
    t_out = max(seg.project(shapely.Point(c)) for c in np.asarray(inter.coords)) / length
    z_out = cam[2] * (1.0 - t_out)
    if abs(z_out - b.height) < AMBIGUOUS:
        return None
    return bool(z_out < b.height)


def quat_about(axis, angle_deg):
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    h = math.radians(angle_deg) / 2
    return np.array([math.cos(h), *(math.sin(h) * axis)])


# -- shared fixtures -------------------------------------------------------------------

@pytest.fixture(scope="module", params=[*preset_names(), "meshes"])
def scene(request):
    city = mesh_city() if request.param == "meshes" else preset_city(request.param, 0)
    world = build_world(MissionSpec(city=city), WorldConfig(n_agents=1, seed=0))
    points = sample_ground_points(city, 10000, np.random.default_rng(7))
    return city, world, points, DownwardCamera(world.spec, points)


def random_camera_positions(city: City, rng: np.random.Generator, count: int) -> np.ndarray:
    """Cameras near the sensing altitude: half anywhere, half within 1.5 m of a wall."""
    l1, l2 = city.extent
    xy = rng.uniform((0, 0), (l1, l2), size=(count, 2))
    near = rng.random(count) < 0.5
    polys = [b.polygon for b in city.buildings]
    for i in np.flatnonzero(near):
        ring = polys[rng.integers(len(polys))].exterior
        p = ring.interpolate(rng.random() * ring.length)
        q = shapely.Point(p.x + rng.normal(), p.y + rng.normal())
        toward = np.array([q.x - p.x, q.y - p.y])
        toward /= max(np.linalg.norm(toward), 1e-9)
        xy[i] = np.array([p.x, p.y]) + toward * rng.uniform(0.02, 1.5)
    z = rng.uniform(3.5, 4.5, size=count) + CAMERA_OFFSET
    cams = np.column_stack([xy, z])
    # a camera inside a building is no pose a drone can have: drop those
    inside = np.zeros(count, dtype=bool)
    for b, poly in zip(city.buildings, polys):
        inside |= shapely.contains_xy(poly.buffer(0.05), xy[:, 0], xy[:, 1]) & (z < b.height + 0.05)
    return cams[~inside]


# -- the reference comparison ----------------------------------------------------------

def boundary_points(city: City, rng: np.random.Generator, per_building: int = 30) -> np.ndarray:
    """Ground points exactly on the buildings' wall bases and corners: the hardest cases."""
    out = []
    for b in city.buildings:
        ring = b.polygon.exterior
        out += [(p.x, p.y) for p in (ring.interpolate(u * ring.length) for u in rng.random(per_building))]
        out += list(b.footprint)
    return np.asarray(out, dtype=float)


def test_fast_visibility_matches_mujoco_rays(scene):
    city, world, points, camera = scene
    rng = np.random.default_rng(11)
    cams = random_camera_positions(city, rng, 400)
    radii = cams[:, 2] * TAN45
    edge = boundary_points(city, rng)
    all_points = np.vstack([points, edge])
    fast = DownwardCamera(world.spec, all_points).visibility(cams, radii)
    assert np.array_equal(fast[:, :len(points)], camera.visibility(cams, radii))
    ref = reference_visibility(world, cams, all_points, radii)
    d2 = ((all_points[None, :, :] - cams[:, None, :2]) ** 2).sum(axis=2)
    in_disc = d2 <= radii[:, None] ** 2
    assert not (fast & ~in_disc).any() and not (ref & ~in_disc).any()
    sampled = in_disc[:, :len(points)]
    pairs = int(sampled.sum())
    blocked = int((sampled & ~ref[:, :len(points)]).sum())
    assert pairs > 10000
    if city.tallest > 3.0:
        assert blocked > 0.02 * pairs  # the poses do exercise occlusion
    differ = fast != ref
    agreement = 1.0 - differ[:, :len(points)].sum() / pairs
    assert agreement >= 0.999, f"{city.name}: {agreement:.5%} of {pairs} pairs agree"
    # wherever they differ, the segment grazes a building (wall bases included): no other
    for i, j in np.argwhere(differ):
        m = margin(cams[i], all_points[j], city)
        assert m < AMBIGUOUS, f"{city.name}: camera {cams[i]} point {all_points[j]} disagree {m:.2e} m from any face"


def test_observe_is_the_union_of_observing_cameras(scene):
    city, world, points, camera = scene
    rng = np.random.default_rng(5)
    cams = random_camera_positions(city, rng, 16)[:12]
    n = len(cams)
    positions = cams - np.array([0.0, 0.0, CAMERA_OFFSET])
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    active = np.ones(n, dtype=bool)
    active[3] = False
    observing, seen = camera.observe(positions, quats, active)
    assert observing.tolist() == active.tolist()
    ref = reference_visibility(world, cams, points, cams[:, 2] * TAN45)
    expected = ref[observing].any(axis=0)
    differ = np.flatnonzero(seen != expected)
    assert len(differ) <= 1e-3 * max(expected.sum(), 1)
    for j in differ:
        assert min(margin(cams[i], points[j], city) for i in np.flatnonzero(observing)) < AMBIGUOUS


# -- occlusion against an analytic shadow ----------------------------------------------

def disc_grid(centre, radius, spacing=0.05):
    g = np.arange(-radius, radius + spacing, spacing)
    xx, yy = np.meshgrid(g + centre[0], g + centre[1])
    pts = np.column_stack([xx.ravel(), yy.ravel()])
    return pts[((pts - centre) ** 2).sum(axis=1) <= (radius + 0.5) ** 2]


@pytest.mark.parametrize("drone_xy, which", [((13.0, 15.0), 0), ((12.8, 20.9), 0), ((9.2, 11.0), 0),
                                             ((29.0, 15.0), 1), ((27.0, 15.0), 1), ((25.5, 19.5), 1)])
def test_building_hides_its_shadow_and_nothing_else(drone_xy, which):
    city = shadow_city()
    b = city.buildings[which]
    free = city.free_space
    cam = np.array([drone_xy[0], drone_xy[1], 4.0 + CAMERA_OFFSET])
    radius = cam[2] * TAN45
    pts = disc_grid(cam[:2], radius)
    pts = pts[shapely.contains_xy(free, pts[:, 0], pts[:, 1])]
    camera = DownwardCamera(MissionSpec(city=city), pts)
    observing, seen = camera.observe(np.array([[drone_xy[0], drone_xy[1], 4.0]]),
                                     np.array([[1.0, 0.0, 0.0, 0.0]]), np.array([True]))
    assert observing.tolist() == [True]
    hidden = visible = 0
    for j, p in enumerate(pts):
        if (p[0] - cam[0]) ** 2 + (p[1] - cam[1]) ** 2 > radius ** 2:
            assert not seen[j], "a point outside the footprint disc is seen"
            continue
        answer = shadow_blocked(cam, p, b)
        if answer is None:
            continue
        assert seen[j] == (not answer), f"point {p}: seen {seen[j]}, analytic shadow says blocked={answer}"
        hidden += answer
        visible += not answer
    assert hidden > 50 and visible > 50


def test_short_building_casts_a_partial_shadow():
    # over the roof of the 2 m building, 1 m east of its west wall (x = 26), camera 3.84 m up:
    # ground just west of the wall is hidden, ground farther west is seen over the roof edge
    city = shadow_city()
    cam = np.array([27.0, 15.0, 3.84])
    near = np.array([25.8, 15.0])  # leaves the column at x = 26: z = 3.84 (1 - 1 / 1.2) = 0.64 < 2
    far = np.array([23.5, 15.0])   # leaves at x = 26: z = 3.84 (1 - 1 / 3.5) = 2.74 > 2
    assert shadow_blocked(cam, near, city.buildings[1]) is True
    assert shadow_blocked(cam, far, city.buildings[1]) is False
    camera = DownwardCamera(MissionSpec(city=city), np.vstack([near, far]))
    _, seen = camera.observe(np.array([[27.0, 15.0, 4.0]]), np.array([[1.0, 0, 0, 0]]), np.array([True]))
    assert seen.tolist() == [False, True]


def test_ground_next_to_a_wall_is_seen():
    city = shadow_city()
    # on the wall's base line and 1 um outside it, camera on the same side
    pts = np.array([[12.0, 15.0], [12.000001, 15.0], [12.0, 12.0], [12.0, 17.5]])
    camera = DownwardCamera(MissionSpec(city=city), pts)
    _, seen = camera.observe(np.array([[14.0, 15.0, 4.0]]), np.array([[1.0, 0, 0, 0]]), np.array([True]))
    assert seen.tolist() == [True, True, True, True]


def test_a_point_within_eps_inside_a_wall_base_is_seen_and_one_deeper_is_not():
    # touching is not entering: 0.9 um inside the wall's base line is on the shrunk face's
    # outer side; 5 um inside, the sight line crosses the shrunk wall 7.7 um up
    city = shadow_city()
    pts = np.array([[12.0 - 0.9e-6, 15.0], [12.0 - 5e-6, 15.0]])
    camera = DownwardCamera(MissionSpec(city=city), pts)
    _, seen = camera.observe(np.array([[14.0, 15.0, 4.0]]), np.array([[1.0, 0, 0, 0]]), np.array([True]))
    assert seen.tolist() == [True, False]


# -- when the camera works -------------------------------------------------------------

def open_camera():
    city = City("open", (30.0, 30.0), (Building(((1.0, 1.0), (2.0, 1.0), (2.0, 2.0), (1.0, 2.0)), 1.0),))
    pts = sample_ground_points(city, 4000, np.random.default_rng(0))
    return pts, DownwardCamera(MissionSpec(city=city), pts)


def test_above_the_band_sees_nothing():
    pts, camera = open_camera()
    q = np.array([[1.0, 0.0, 0.0, 0.0]] * 3)
    pos = np.array([[15.0, 15.0, 4.5], [15.0, 15.0, 4.5 + 1e-6], [15.0, 15.0, 3.5 - 1e-6]])
    observing, _ = camera.observe(pos, q, np.ones(3, dtype=bool))
    assert observing.tolist() == [True, False, False]
    for k in (1, 2):
        observing, seen = camera.observe(pos[k:k + 1], q[:1], np.ones(1, dtype=bool))
        assert not observing.any() and not seen.any()
    observing, seen = camera.observe(pos[:1], q[:1], np.ones(1, dtype=bool))
    r = 4.5 + CAMERA_OFFSET
    in_disc = ((pts - 15.0) ** 2).sum(axis=1) <= r * r
    assert np.array_equal(seen, in_disc)


def test_tilted_drone_sees_nothing():
    pts, camera = open_camera()
    pos = np.array([[15.0, 15.0, 4.0]])
    for axis in ((1, 0, 0), (0, 1, 0), (1, 1, 0)):
        for angle, expect in ((24.0, True), (26.0, False), (30.0, False), (180.0, False)):
            q = quat_about(axis, angle)[None, :]
            observing, seen = camera.observe(pos, q, np.ones(1, dtype=bool))
            assert observing.tolist() == [expect], (axis, angle)
            assert seen.any() == expect
    # yaw alone does not tilt
    observing, _ = camera.observe(pos, quat_about((0, 0, 1), 170.0)[None, :], np.ones(1, dtype=bool))
    assert observing.tolist() == [True]


def test_inactive_drone_sees_nothing():
    _, camera = open_camera()
    observing, seen = camera.observe(np.array([[15.0, 15.0, 4.0]]), np.array([[1.0, 0, 0, 0]]),
                                     np.zeros(1, dtype=bool))
    assert not observing.any() and not seen.any()


def test_camera_state_matches_mujoco_sites():
    city = mesh_city()
    world = build_world(MissionSpec(city=city), WorldConfig(n_agents=6, seed=2))
    rng = np.random.default_rng(3)
    q = rng.normal(size=(6, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    world.qpos[:, 3:7] = q
    world.qpos[:, 2] = rng.uniform(3.4, 4.6, size=6)
    mujoco.mj_kinematics(world.model, world.data)
    camera = DownwardCamera(world.spec, np.zeros((1, 2)))
    cams, radii, observing = camera.camera_state(world.positions, world.quaternions, np.ones(6, dtype=bool))
    site = world.data.site_xpos[world.camera_site_ids]
    assert np.allclose(cams, site, atol=1e-12)
    assert np.allclose(radii, site[:, 2] * math.tan(math.radians(45.0)))
    body_z = world.data.xmat[world.drone_body_ids].reshape(-1, 3, 3)[:, :, 2]
    tilt = np.degrees(np.arccos(np.clip(body_z[:, 2], -1, 1)))
    expect = (np.abs(world.positions[:, 2] - 4.0) <= 0.5) & (tilt <= 25.0)
    assert observing.tolist() == expect.tolist()


# -- sampling and parameters -----------------------------------------------------------

def test_ground_points_are_uniform_over_free_space():
    city = shadow_city()
    a = sample_ground_points(city, 20000, np.random.default_rng(4))
    b = sample_ground_points(city, 20000, np.random.default_rng(4))
    assert a.shape == (20000, 2) and np.array_equal(a, b)
    free = city.free_space
    assert shapely.contains_xy(free, a[:, 0], a[:, 1]).all()
    # the share falling in a region equals its share of the free area
    region = shapely.box(0, 0, 21.0, 30.0).intersection(free)
    share = region.area / free.area
    got = shapely.contains_xy(region, a[:, 0], a[:, 1]).mean()
    assert abs(got - share) < 4 * math.sqrt(share * (1 - share) / len(a))
    with pytest.raises(ConfigError) as err:
        sample_ground_points(city, 0, np.random.default_rng(0))
    assert err.value.field == "points"


@pytest.mark.parametrize("field, value", [("fov_deg", 0.0), ("fov_deg", 180.0), ("band", -0.1),
                                          ("max_tilt_deg", 91.0), ("altitude", 0.0),
                                          ("altitude", float("nan")), ("band", 3.9)])
def test_sensing_rules_are_validated(field, value):
    with pytest.raises(ConfigError) as err:
        SensingSpec(**{field: value}).validate()
    assert err.value.field == field
    with pytest.raises(ConfigError):
        MissionSpec(city=shadow_city(), sensing=SensingSpec(**{field: value}))


def test_wider_fov_widens_the_footprint():
    pts, _ = open_camera()
    city = City("open", (30.0, 30.0), (Building(((1.0, 1.0), (2.0, 1.0), (2.0, 2.0), (1.0, 2.0)), 1.0),))
    camera = DownwardCamera(MissionSpec(city=city, sensing=SensingSpec(fov_deg=120.0)), pts)
    _, seen = camera.observe(np.array([[15.0, 15.0, 4.0]]), np.array([[1.0, 0, 0, 0]]), np.ones(1, dtype=bool))
    r = 3.84 * math.tan(math.radians(60.0))
    assert np.array_equal(seen, ((pts - 15.0) ** 2).sum(axis=1) <= r * r)


# -- the rule at its edges: exact geometry, EPS scale ----------------------------------
#
# `exact_visibility` applies the documented rule with no ray caster and no tolerance wider
# than rounding: a point is seen iff it lies in the closed disc and its segment enters no
# prism shrunk by EPS, i.e. its depth into every prism (`segment_depths`) is at most EPS.

EXACT_SLACK = 1e-9  # m: pairs this close to the rim or to depth EPS are left out as rounding


def segment_depths(cam, pts, b: Building) -> np.ndarray:
    """`segment_depth` for the segments from `cam` to each ground point of `pts` (m, 2)."""
    normals, offsets = prism_halfspaces(b)
    p0 = np.asarray(cam, dtype=float)
    d = np.column_stack([pts, np.zeros(len(pts))]) - p0          # (m, 3)
    a = offsets - normals @ p0                                   # (K,)
    s = -(d @ normals.T)                                         # (m, K)
    i, j = np.triu_indices(len(a), 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = (a[j] - a[i])[None, :] / (s[:, i] - s[:, j])     # (m, pairs)
    ts = np.concatenate([np.zeros((len(pts), 1)), np.ones((len(pts), 1)),
                         np.where((cross > 0.0) & (cross < 1.0), cross, 0.0)], axis=1)
    slack = a[None, None, :] + s[:, None, :] * ts[:, :, None]    # (m, T, K)
    return slack.min(axis=2).max(axis=1)


def exact_visibility(city: City, cams, radii, pts) -> tuple[np.ndarray, np.ndarray]:
    """(seen (n, m), settled (n, m)): the rule's answer, and where it is not within rounding."""
    cams = np.asarray(cams, dtype=float).reshape(-1, 3)
    radii = np.broadcast_to(np.asarray(radii, dtype=float), (len(cams),))
    seen = np.zeros((len(cams), len(pts)), dtype=bool)
    settled = np.ones_like(seen)
    for i, (cam, r) in enumerate(zip(cams, radii)):
        d = np.hypot(pts[:, 0] - cam[0], pts[:, 1] - cam[1])
        clear = np.ones(len(pts), dtype=bool)
        for b in city.buildings:
            depth = segment_depths(cam, pts, b)
            clear &= depth <= EPS
            settled[i] &= np.abs(depth - EPS) > EXACT_SLACK
        seen[i] = (d <= r) & clear & (cam[2] > EPS) & (r > 0)
        settled[i] &= np.abs(d - r) > EXACT_SLACK
    return seen, settled


def assert_exact(camera: DownwardCamera, city: City, cams, radii, pts, min_settled: int = 1) -> np.ndarray:
    got = camera.visibility(cams, radii)
    want, settled = exact_visibility(city, cams, radii, pts)
    wrong = np.argwhere(settled & (got != want))
    assert len(wrong) == 0, f"{len(wrong)} pairs differ from the rule, first: camera {cams[wrong[0][0]]} point {pts[wrong[0][1]]}"
    assert settled.sum() >= min_settled
    return got


def test_segment_depths_agree_with_the_per_segment_reference():
    city = mesh_city()
    rng = np.random.default_rng(1)
    pts = rng.uniform((0, 0), city.extent, size=(60, 2))
    cam = np.array([20.0, 18.0, 6.0])
    for b in city.buildings:
        fast = segment_depths(cam, pts, b)
        slow = [segment_depth(cam, np.array([p[0], p[1], 0.0]), b) for p in pts]
        assert np.allclose(fast, slow, atol=1e-12)


def test_a_sight_line_grazing_a_roof_edge_is_clear_and_one_passing_under_it_is_blocked():
    # camera over the 2 m roof, 1 m in from its west wall (x = 26); the ground point whose
    # sight line crosses the shrunk wall x = 26 + EPS exactly at the shrunk roof 2 - EPS
    city = shadow_city()
    cx, cz, height = 27.0, 3.84, 2.0
    wall, roof = 26.0 + EPS, height - EPS
    graze = (roof * cx - cz * wall) / (roof - cz)
    step = 2e-7  # m along the ground: moves the crossing 5e-7 m, well inside 2 EPS
    pts = np.array([[graze - step, 15.0], [graze + step, 15.0], [graze - 20 * step, 15.0]])
    camera = DownwardCamera(MissionSpec(city=city), pts)
    seen = assert_exact(camera, city, [[cx, 15.0, cz]], 3.0, pts, min_settled=3)
    assert seen.tolist() == [[True, False, True]]


def test_a_sight_line_entering_a_corner_in_its_last_micrometres_is_blocked():
    # ground point just south of the tall slab's south-east corner; the line to a camera
    # north-east of it cuts the shrunk corner between about 2.6 and 5.1 um above the ground
    city = shadow_city()
    p = np.array([[12.0 - 5e-6, 10.0 - 1e-6]])
    cam = np.array([[p[0, 0] + 3.0, p[0, 1] + 3.0, 3.84]])
    depth = segment_depths(cam[0], p, city.buildings[0])[0]
    assert EPS + 1e-7 < depth < 1e-5
    camera = DownwardCamera(MissionSpec(city=city), p)
    assert assert_exact(camera, city, cam, 5.0, p).tolist() == [[False]]


def test_a_camera_beside_a_tall_building_looks_away_from_it_unhindered():
    # a diamond 6 m tall; the camera stands in its bounding box but outside it, lower than
    # its roof: the segments away from the building, extended back past the camera, would
    # run into it (half a segment back, 5.76 m up), and must not count
    diamond = Building(((13.0, 10.0), (10.0, 13.0), (7.0, 10.0), (10.0, 7.0)), 6.0)
    city = City("diamond", (30.0, 30.0), (diamond,))
    cam = np.array([[12.0, 12.0, 3.84]])
    pts = disc_grid(cam[0, :2], 3.84, spacing=0.1)
    pts = pts[~shapely.contains_xy(diamond.polygon, pts[:, 0], pts[:, 1])]
    camera = DownwardCamera(MissionSpec(city=city), pts)
    seen = assert_exact(camera, city, cam, 3.84, pts, min_settled=1000)
    away = (pts[:, 0] >= 12.0) & (pts[:, 1] >= 12.0) & (((pts - cam[0, :2]) ** 2).sum(axis=1) <= 3.84 ** 2)
    assert away.sum() > 200 and seen[0, away].all()
    assert not seen[0].all()  # the diamond does shade some of the disc


def test_sight_lines_along_a_wall_and_straight_down_are_judged_by_the_wall_planes():
    # along x, half a metre inside and outside the tall slab's north wall (y = 20): the
    # walls parallel to the line decide alone whether it runs within the slab
    city = shadow_city()
    pts = np.array([[9.5, 19.5], [9.5, 20.5]])
    cams = np.array([[13.0, 19.5, 3.84], [13.0, 20.5, 3.84]])
    camera = DownwardCamera(MissionSpec(city=city), pts)
    assert np.diag(assert_exact(camera, city, cams, 3.84, pts, min_settled=4)).tolist() == [False, True]
    # straight down from inside a diamond's bounding box, outside the diamond itself
    diamond = City("diamond", (30.0, 30.0), (Building(((13.0, 10.0), (10.0, 13.0), (7.0, 10.0), (10.0, 7.0)), 6.0),))
    below = np.array([[12.0, 12.0], [7.5, 7.5]])
    camera = DownwardCamera(MissionSpec(city=diamond), below)
    got = assert_exact(camera, diamond, [[12.0, 12.0, 3.84], [7.5, 7.5, 3.84]], 0.5, below, min_settled=4)
    assert got.tolist() == [[True, False], [False, True]]


def test_a_clockwise_footprint_shades_as_its_counter_clockwise_twin():
    ccw = shadow_city()
    flipped = Building(tuple(reversed(ccw.buildings[0].footprint)), ccw.buildings[0].height)
    cw = City("shadows-cw", ccw.extent, (flipped, ccw.buildings[1]))
    assert not flipped.polygon.exterior.is_ccw
    cams = np.array([[13.0, 15.0, 3.84], [9.2, 11.0, 3.84]])
    pts = np.vstack([disc_grid(c[:2], 3.84, spacing=0.1) for c in cams])
    pts = pts[shapely.contains_xy(ccw.free_space, pts[:, 0], pts[:, 1])]
    want = assert_exact(DownwardCamera(MissionSpec(city=ccw), pts), ccw, cams, 3.84, pts, min_settled=2000)
    assert np.array_equal(DownwardCamera(MissionSpec(city=cw), pts).visibility(cams, 3.84), want)
    assert not want.all()


def test_pillars_with_short_edges_and_repeated_vertices_cast_exact_shadows():
    pillar = Building(((10.0, 10.0), (10.4, 10.0), (10.4, 10.4), (10.0, 10.4)), 20.0)
    repeated = Building(((13.0, 10.0), (13.3, 10.0), (13.3, 10.0), (13.3, 10.3), (13.0, 10.3)), 20.0)
    city = City("pillars", (30.0, 30.0), (pillar, repeated))
    cams = np.array([[11.5, 11.5, 3.84]])
    pts = disc_grid(cams[0, :2], 3.84, spacing=0.05)
    pts = pts[shapely.contains_xy(city.free_space, pts[:, 0], pts[:, 1])]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        camera = DownwardCamera(MissionSpec(city=city), pts)
    seen = assert_exact(camera, city, cams, 3.84, pts, min_settled=10000)
    in_disc = ((pts - cams[0, :2]) ** 2).sum(axis=1) <= 3.84 ** 2
    assert (in_disc & ~seen[0]).sum() > 100  # both pillars do cast shadows


def test_many_buildings_under_one_footprint_each_cast_their_shadow():
    # 16 posts around the camera: more candidates than any small fixed buffer would hold
    posts = tuple(Building(((x, y), (x + 0.3, y), (x + 0.3, y + 0.3), (x, y + 0.3)), 6.0 + k % 3)
                  for k, (x, y) in enumerate((12.0 + 2.5 * math.cos(a), 12.0 + 2.5 * math.sin(a))
                                             for a in np.linspace(0, 2 * math.pi, 16, endpoint=False)))
    city = City("posts", (24.0, 24.0), posts)
    cams = np.array([[12.2, 11.9, 3.84]])
    pts = disc_grid(cams[0, :2], 3.84, spacing=0.05)
    pts = pts[shapely.contains_xy(city.free_space, pts[:, 0], pts[:, 1])]
    seen = assert_exact(DownwardCamera(MissionSpec(city=city), pts), city, cams, 3.84, pts, min_settled=15000)
    shaded = np.flatnonzero((((pts - cams[0, :2]) ** 2).sum(axis=1) <= 3.84 ** 2) & ~seen[0])
    # every post shades something: the nearest post of each shaded point, over all of them
    nearest = np.argmin([[b.polygon.distance(shapely.Point(p)) for b in posts] for p in pts[shaded]], axis=1)
    assert set(nearest.tolist()) == set(range(16))


def test_a_building_no_taller_than_two_eps_shades_nothing_and_hides_no_other_shadow():
    base = shadow_city()
    slab = Building(((14.0, 14.0), (16.0, 14.0), (16.0, 16.0), (14.0, 16.0)), 2 * EPS)
    city = City("with-slab", base.extent, (slab, *base.buildings))
    cams = np.array([[13.0, 15.0, 3.84], [15.0, 15.0, 3.84]])
    pts = np.vstack([disc_grid(c[:2], 3.84, spacing=0.1) for c in cams])
    pts = pts[shapely.contains_xy(base.free_space, pts[:, 0], pts[:, 1])]
    with_slab = DownwardCamera(MissionSpec(city=city), pts).visibility(cams, 3.84)
    without = assert_exact(DownwardCamera(MissionSpec(city=base), pts), base, cams, 3.84, pts, min_settled=2000)
    assert np.array_equal(with_slab, without) and not without.all()


@pytest.mark.parametrize("fov_deg", [20.0, 90.0, 150.0])
def test_the_point_index_is_exact_for_any_footprint_and_points_off_the_map(fov_deg):
    # points on a jittered lattice from 7 m beyond the lower-left corner of the map into
    # it; a narrow field of view makes index cells far below 1 m, a wide one far above
    city = shadow_city()
    rng = np.random.default_rng(int(fov_deg))
    g = np.arange(-7.0, 14.0, 0.21)
    pts = np.column_stack([a.ravel() for a in np.meshgrid(g, g)]) + rng.uniform(-0.05, 0.05, size=(len(g) ** 2, 2))
    pts = pts[~shapely.contains_xy(city.buildings[0].polygon, pts[:, 0], pts[:, 1])]
    spec = MissionSpec(city=city, sensing=SensingSpec(fov_deg=fov_deg))
    camera = DownwardCamera(spec, pts)
    cams = np.array([[-3.1, -2.7, 3.84], [0.4, 6.6, 3.84], [9.0, 9.3, 3.84], [13.1, 12.0, 3.84], [-6.0, 12.9, 3.84]])
    radii = camera.footprint_radius(cams[:, 2])
    seen = assert_exact(camera, city, cams, radii, pts, min_settled=len(cams) * 20)
    assert seen.sum() >= 0.5 * sum((((pts - c[:2]) ** 2).sum(axis=1) <= r * r).sum() for c, r in zip(cams, radii))


@pytest.mark.parametrize("radius", [2.0, 0.5])
@pytest.mark.parametrize("beside", [False, True])
@pytest.mark.parametrize("side", ["west", "south"])
def test_a_point_on_the_rim_is_seen_and_one_just_past_it_is_not(radius, beside, side):
    # the rim point is the lower-left corner of the point index, the camera due west (or
    # south) of it, so the disc meets that cell, and its row (or column), in exactly one
    # point; `beside`: a post near the segment (in the cell's reach, shading none of the
    # points) puts the cell on the occlusion path
    posts = (Building(((9.0, 11.0), (9.5, 11.0), (9.5, 11.5), (9.0, 11.5)), 10.0),) if beside else ()
    far = (Building(((25.0, 25.0), (26.0, 25.0), (26.0, 26.0), (25.0, 26.0)), 1.0),)
    city = City("rim", (30.0, 30.0), posts + far)
    pts = np.array([[10.0, 10.0], [10.0 + 1e-6, 10.0], [10.0, 10.0 + 1e-6], [10.5, 10.5]])
    cam = np.array([[10.0 - radius, 10.0, 3.84]] if side == "west" else [[10.0, 10.0 - radius, 3.84]])
    camera = DownwardCamera(MissionSpec(city=city), pts)
    assert camera.visibility(cam, radius).tolist() == [[True, False, False, False]]
    assert reference_visibility(build_world(MissionSpec(city=city), WorldConfig(n_agents=1, seed=0)),
                                cam, pts, radius).tolist() == [[True, False, False, False]]


@pytest.mark.parametrize("radius, along, outside", [(1e5, None, 2.5e-8), (100.0, 0, 5e-10), (100.0, 1, 5e-10)])
def test_a_point_a_hair_outside_the_disc_is_not_seen(radius, along, outside):
    # the rim passes `outside` metres inside a point at the far corner of its index cell:
    # the cell lies within rounding of the disc, and the point is still tested on its own.
    # The camera sits diagonally off (a 100 km disc), or 2 m off the axis `along`
    city = open_camera()[1].city
    p = np.array([[20.0, 20.0]])
    if along is None:
        offset = np.full(2, (radius + outside) / math.sqrt(2.0))
    else:
        offset = np.full(2, 2.0)
        offset[along] = math.sqrt((radius + outside) ** 2 - 4.0)
    cam = np.array([[*(p[0] + offset), 50.0]])
    assert ((cam[0, :2] - p[0]) ** 2).sum() > radius ** 2
    camera = DownwardCamera(MissionSpec(city=city), p)
    assert camera.visibility(cam, radius).tolist() == [[False]]
    assert camera.visibility(cam, radius + 2 * outside).tolist() == [[True]]


def test_cameras_that_cannot_see_leave_the_others_seeing():
    pts, camera = open_camera()
    good = np.array([15.0, 15.0, 3.84])
    r = 3.84
    in_disc = ((pts - good[:2]) ** 2).sum(axis=1) <= r * r
    blind = {"on the ground": [20.0, 20.0, 0.0], "at EPS": [20.0, 20.0, EPS], "below": [20.0, 20.0, -0.5]}
    for name, cam in blind.items():
        got = camera.visibility(np.array([cam, good]), r)
        assert not got[0].any(), name
        assert np.array_equal(got[1], in_disc), name
    # a zero radius sees nothing, not even the point right beneath the camera
    beneath = DownwardCamera(camera.spec, np.array([[15.0, 15.0], [15.0, 15.5]]))
    assert beneath.visibility(np.array([[15.0, 15.0, 3.84], [15.0, 15.0, 3.84]]), np.array([0.0, 1.0])).tolist() == [
        [False, False], [True, True]]
    # and just above EPS a camera sees the ground under it
    assert beneath.visibility(np.array([[15.0, 15.0, 2 * EPS]]), 1.0).tolist() == [[True, True]]


def test_the_reference_ray_caster_skips_blind_cameras_and_keeps_the_rim():
    city = open_camera()[1].city
    world = build_world(MissionSpec(city=city), WorldConfig(n_agents=1, seed=0))
    pts = np.array([[10.0, 10.0], [12.0, 10.0], [12.0 + 1e-6, 10.0], [20.0, 20.0]])
    cams = np.array([[10.0, 10.0, 0.0], [25.0, 25.0, 3.0], [10.0, 10.0, 0.5], [10.0, 10.0, -0.5],
                     [20.0, 20.0, 3.0]])
    got = reference_visibility(world, cams, pts, 2.0)
    assert got.tolist() == [[False] * 4, [False] * 4, [True, True, False, False], [False] * 4,
                            [False, False, False, True]]
    # a camera whose disc holds no point comes before one that sees
    assert reference_visibility(world, cams[[1, 2]], pts, 2.0).tolist() == [[False] * 4, [True, True, False, False]]


def test_sampling_takes_a_seed_or_none_as_well_as_a_generator():
    city = shadow_city()
    assert np.array_equal(sample_ground_points(city, 50, 5), sample_ground_points(city, 50, np.random.default_rng(5)))
    assert np.array_equal(sample_ground_points(city, 50, None), sample_ground_points(city, 50, 0))
    assert not np.array_equal(sample_ground_points(city, 50, 5), sample_ground_points(city, 50, 0))
    assert sample_ground_points(city, rng=1).shape == (10000, 2)
    one = sample_ground_points(city, 1, 3)
    assert one.shape == (1, 2) and shapely.contains_xy(city.free_space, one[:, 0], one[:, 1]).all()


def test_sampling_reaches_every_edge_of_the_map():
    # strips 1 m wide along each side of the map, all free ground: each holds its share
    city = shadow_city()
    l1, l2 = city.extent
    a = sample_ground_points(city, 40000, np.random.default_rng(8))
    free = city.free_space.area
    for mask, area in ((a[:, 0] < 1.0, l2), (a[:, 0] > l1 - 1.0, l2), (a[:, 1] < 1.0, l1), (a[:, 1] > l2 - 1.0, l1)):
        share = area / free
        assert abs(mask.mean() - share) < 4 * math.sqrt(share * (1 - share) / len(a))


def test_sampling_takes_up_to_a_million_points_and_a_sliver_of_free_ground():
    with pytest.raises(ConfigError, match=r"\[1, 1000000\], got 1000001") as err:
        sample_ground_points(shadow_city(), 1_000_001, 0)
    assert err.value.field == "points"
    # 0.5 m² of free ground, a 1 x 0.5 m gap beside a block filling the rest of the map
    block = Building(((0.0, 0.0), (10.0, 0.0), (10.0, 9.5), (0.0, 9.5)), 5.0)
    rest = Building(((1.0, 9.5), (10.0, 9.5), (10.0, 10.0), (1.0, 10.0)), 5.0)
    city = City("sliver", (10.0, 10.0), (block, rest))
    assert city.free_space.area == pytest.approx(0.5)
    pts = sample_ground_points(city, 200, 0)
    assert (pts[:, 0] <= 1.0).all() and (pts[:, 1] >= 9.5).all()


def test_a_city_with_no_free_ground_is_refused():
    cover = Building(((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)), 5.0)
    with pytest.raises(ConfigError) as err:
        sample_ground_points(City("roof", (10.0, 10.0), (cover,)), 10, 0)
    assert err.value.field == "city"


def test_camera_state_of_a_broken_pose_is_blind_and_keeps_the_position():
    _, camera = open_camera()
    nan = float("nan")
    positions = np.array([[15.0, 15.0, 4.0], [nan, 15.0, 4.0], [15.0, nan, 4.0], [15.0, 15.0, nan],
                          [15.0, 15.0, 4.0], [15.0, 15.0, 4.0], [float("inf"), 15.0, 4.0]])
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (len(positions), 1))
    quats[4] = 0.0
    quats[5] = [nan, 0.0, 0.0, 0.0]
    cams, radii, observing = camera.camera_state(positions, quats, np.ones(len(positions), dtype=bool))
    assert observing.tolist() == [True] + [False] * 6
    assert radii[1:].tolist() == [0.0] * 6 and radii[0] == pytest.approx(3.84)
    assert np.array_equal(cams[1:], positions[1:], equal_nan=True)
    assert cams[0].tolist() == pytest.approx([15.0, 15.0, 3.84])


def test_camera_state_reads_quaternions_of_any_length():
    _, camera = open_camera()
    q = quat_about((1.0, 2.0, 0.5), 17.0)
    positions = np.array([[15.0, 15.0, 4.0]] * 3)
    quats = np.array([q, 2.5 * q, 0.2 * q])
    cams, radii, observing = camera.camera_state(positions, quats)
    assert np.allclose(cams, cams[0], atol=1e-12) and np.allclose(radii, radii[0], atol=1e-12)
    assert observing.tolist() == [True] * 3


def test_footprint_radius_follows_the_field_of_view_and_is_zero_below_the_ground():
    pts, camera = open_camera()
    wide = DownwardCamera(MissionSpec(city=camera.city, sensing=SensingSpec(fov_deg=120.0)), pts)
    assert wide.footprint_radius(2.0) == pytest.approx(2.0 * math.tan(math.radians(60.0)), rel=1e-12)
    assert wide.footprint_radius(np.array([-0.5, 0.0])).tolist() == [0.0, 0.0]
    cams, radii, _ = wide.camera_state(np.array([[15.0, 15.0, 0.1], [15.0, 15.0, 4.0], [15.0, 15.0, 1.0]]),
                                       np.array([[1.0, 0, 0, 0]] * 3))
    assert radii[0] == 0.0 and cams[0, 2] == pytest.approx(0.1 + CAMERA_OFFSET)
    assert radii[1:].tolist() == pytest.approx(wide.footprint_radius(np.array([4.0, 1.0]) + CAMERA_OFFSET), rel=1e-12)
    # visibility's radii default to the footprint at each camera's height
    cams = np.array([[15.0, 15.0, 1.0], [15.0, 15.0, 3.0]])
    assert np.array_equal(wide.visibility(cams), wide.visibility(cams, wide.footprint_radius(cams[:, 2])))
    assert not np.array_equal(wide.visibility(cams), wide.visibility(cams, 1.0))


def test_a_zero_tilt_limit_still_lets_a_level_drone_observe():
    pts, camera = open_camera()
    strict = DownwardCamera(MissionSpec(city=camera.city, sensing=SensingSpec(max_tilt_deg=0.0)), pts)
    observing, seen = strict.observe(np.array([[15.0, 15.0, 4.0]] * 2),
                                     np.array([[1.0, 0, 0, 0], quat_about((1, 0, 0), 0.5)]), np.ones(2, dtype=bool))
    assert observing.tolist() == [True, False] and seen.any()


@pytest.mark.parametrize("points", [np.zeros(4), np.zeros((3, 3)), np.array([[1.0, float("nan")]]),
                                    np.array([[1.0, float("inf")]])])
def test_bad_ground_points_are_refused(points):
    with pytest.raises(ConfigError) as err:
        DownwardCamera(MissionSpec(city=shadow_city()), points)
    assert err.value.field == "points"


def test_a_camera_over_no_points_sees_nothing_in_any_call():
    camera = DownwardCamera(MissionSpec(city=shadow_city()), np.zeros((0, 2)))
    observing, seen = camera.observe(np.array([[5.0, 5.0, 4.0]]), np.array([[1.0, 0, 0, 0]]), np.ones(1, dtype=bool))
    assert observing.tolist() == [True] and seen.shape == (0,)
    assert camera.visibility(np.array([[5.0, 5.0, 3.84], [0.0, 0.0, 3.84]]), 4.0).shape == (2, 0)



def bounds_scenarios() -> dict:
    """Visibility on the index's edge cases: no points, 16 posts, points off the map, cells
    from 0.3 to 7 m, a camera on the ground; returns what was seen, for comparison."""
    out: dict = {}
    empty = DownwardCamera(MissionSpec(city=shadow_city()), np.zeros((0, 2)))
    out["empty"] = list(empty.visibility(np.array([[5.0, 5.0, 3.84], [0.0, 0.0, 3.84]]), 4.0).shape)
    posts = tuple(Building(((x, y), (x + 0.3, y), (x + 0.3, y + 0.3), (x, y + 0.3)), 6.0)
                  for x, y in ((12 + 2.5 * math.cos(a), 12 + 2.5 * math.sin(a)) for a in np.linspace(0, 6.2, 16)))
    pts = np.random.default_rng(0).uniform(-3.0, 27.0, size=(4000, 2))
    cams = np.array([[12.2, 11.9, 3.84], [-2.0, -2.5, 3.84], [26.0, 1.0, 3.84], [12.0, 12.0, 0.0]])
    for fov in (20.0, 90.0, 150.0):
        spec = MissionSpec(city=City("posts", (24.0, 24.0), posts), sensing=SensingSpec(fov_deg=fov))
        out[str(fov)] = np.flatnonzero(DownwardCamera(spec, pts).visibility(cams)).tolist()
    return out


def test_the_kernels_stay_inside_their_arrays():
    checked = run_under_boundscheck("test_sensing", "bounds_scenarios")
    assert checked == bounds_scenarios()
    assert checked["empty"] == [2, 0] and all(len(checked[k]) > 0 for k in ("20.0", "90.0", "150.0"))
