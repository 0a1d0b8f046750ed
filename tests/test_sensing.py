"""The downward camera: footprint, band, tilt and occlusion, held against independent geometry.

The fast kernel is compared with MuJoCo's own ray caster (`mj_multiRay` through
`reference_visibility`) on random poses in every preset city and on a hand-made city of
rotated convex prisms (MuJoCo mesh geoms); the occlusion tests compute each building's
shadow analytically with shapely, not with the code under test.
"""

import math

import mujoco
import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Polygon

from urbansim.city import Building, City
from urbansim.citygen import preset_city, preset_names
from urbansim.errors import ConfigError
from urbansim.sensing import DownwardCamera, reference_visibility, sample_ground_points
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
