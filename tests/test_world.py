"""The assembled world: model contents, saved XML, start poses, ids and views."""

import math

import mujoco
import numpy as np
import pytest
import shapely

from urbansim.city import Building, City
from urbansim.citygen import preset_city, preset_names
from urbansim.errors import ConfigError
from urbansim.world import GROUP_BUILDING, WorldConfig, build_world
from urbansim.spec import MissionSpec


def box_city() -> City:
    b = Building(((10.0, 10.0), (20.0, 10.0), (20.0, 18.0), (10.0, 18.0)), 12.0)
    return City("box", (40.0, 30.0), (b,))


def test_model_has_ground_buildings_drones_cameras():
    city = preset_city("tall-dense", 0)
    world = build_world(MissionSpec(city=city), WorldConfig(n_agents=7, seed=1))
    m = world.model
    assert m.nbody == 1 + len({body for body in m.geom_bodyid[world.building_geom_ids]}) + 7
    assert len(world.building_geom_ids) == len(city.buildings)
    assert (m.geom_group[world.building_geom_ids] == GROUP_BUILDING).all()
    # each box geom is the building it was built from
    for gid, b in zip(world.building_geom_ids, city.buildings):
        x0, y0, x1, y1 = b.bounds
        assert np.allclose(m.geom_size[gid], [(x1 - x0) / 2, (y1 - y0) / 2, b.height / 2])
        assert np.allclose(m.geom_pos[gid], [(x0 + x1) / 2, (y0 + y1) / 2, b.height / 2])
    cams = [m.camera(i).name for i in range(m.ncam)]
    assert "top" in cams and all(f"drone{i}/chase" in cams for i in range(7))
    assert m.nlight >= 1
    assert np.isclose(m.opt.timestep, 0.004)
    assert math.isclose(float(np.sum(m.body_mass)), 7 * world.vehicle.mass)


def test_top_camera_frames_the_whole_map():
    city = preset_city("mixed", 0)
    world = build_world(MissionSpec(city=city), WorldConfig(n_agents=2))
    cam = world.model.camera("top")
    half_v = math.radians(cam.fovy[0]) / 2
    height = cam.pos[2]
    assert height * math.tan(half_v) >= city.extent[1] / 2
    assert height * math.tan(half_v) * 16 / 9 >= city.extent[0] / 2


def test_views_alias_mjdata():
    world = build_world(MissionSpec(city=box_city()), WorldConfig(n_agents=3))
    world.positions[1] = (5.0, 6.0, 7.0)
    assert np.allclose(world.data.qpos[7:10], (5.0, 6.0, 7.0))
    mujoco.mj_forward(world.model, world.data)
    assert np.allclose(world.data.xpos[world.drone_body_ids[1]], (5.0, 6.0, 7.0))
    world.xfrc[2, 2] = 3.0
    assert world.data.xfrc_applied[world.drone_body_ids[2], 2] == 3.0


def test_saved_xml_loads_alone_and_equals_built_model(tmp_path):
    city = preset_city("short-dense", 3)
    world = build_world(MissionSpec(city=city), WorldConfig(n_agents=5, seed=2))
    path = tmp_path / "world.xml"
    world.save_xml(path)
    loaded = mujoco.MjModel.from_xml_path(str(path))
    m = world.model
    assert (loaded.nbody, loaded.ngeom, loaded.njnt, loaded.ncam) == (m.nbody, m.ngeom, m.njnt, m.ncam)
    assert np.allclose(loaded.body_mass, m.body_mass)
    assert np.allclose(loaded.body_inertia, m.body_inertia)
    assert np.allclose(loaded.geom_size, m.geom_size)
    data = mujoco.MjData(loaded)
    mujoco.mj_forward(loaded, data)
    assert np.allclose(data.qpos, world.data.qpos)


@pytest.mark.parametrize("preset", preset_names())
def test_start_poses_clear_of_buildings_and_each_other(preset):
    for seed in range(12):
        city = preset_city(preset, seed)
        world = build_world(MissionSpec(city=city), WorldConfig(n_agents=25, seed=seed))
        p = world.start_positions
        half_diag = math.hypot(*world.vehicle.half_size[:2])
        bodies = shapely.points(p[:, 0], p[:, 1])
        assert (shapely.distance(bodies, city.footprints) > half_diag).all()
        d = np.linalg.norm(p[:, None, :2] - p[None, :, :2], axis=-1) + np.eye(len(p)) * 1e9
        assert d.min() > 2 * half_diag
        # MuJoCo agrees: nothing touches at the start
        assert world.data.ncon == 0
        mujoco.mj_step(world.model, world.data)
        assert world.data.ncon == 0


def test_start_poses_depend_on_seed_only():
    city = preset_city("tall-dense", 0)
    a = build_world(MissionSpec(city=city), WorldConfig(n_agents=10, seed=5)).start_positions
    b = build_world(MissionSpec(city=city), WorldConfig(n_agents=10, seed=5)).start_positions
    c = build_world(MissionSpec(city=city), WorldConfig(n_agents=10, seed=6)).start_positions
    assert np.array_equal(a, b) and not np.allclose(a, c)


@pytest.mark.parametrize("n", [0, -3])
def test_bad_drone_count(n):
    with pytest.raises(ConfigError) as err:
        build_world(MissionSpec(city=box_city()), WorldConfig(n_agents=n))
    assert err.value.field == "n_agents"


def test_more_drones_than_free_space_places():
    with pytest.raises(ConfigError) as err:
        build_world(MissionSpec(city=box_city()), WorldConfig(n_agents=400))
    assert err.value.field == "agents" and "fit" in str(err.value)


def _courtyard_city() -> City:
    # four touching 4 m thick walls around a 24 x 24 m yard, in a 70 x 70 m map: the yard is
    # a fifth of the free ground, so starts drawn uniformly would land in it at once
    def b(x0, y0, x1, y1):
        return Building(((x0, y0), (x1, y0), (x1, y1), (x0, y1)), 15.0)
    walls = (b(20, 20, 52, 24), b(20, 48, 52, 52), b(20, 24, 24, 48), b(48, 24, 52, 48))
    return City("yard", (70.0, 70.0), walls)


def test_no_start_pose_in_a_courtyard_or_a_keep_out():
    from urbansim.world import sample_start_positions

    city = _courtyard_city()
    assert len(city.courtyards) == 1
    yard = city.courtyards[0]
    spec = MissionSpec(city=city)
    config = WorldConfig(n_agents=40, seed=0)
    keep_out = spec.half_diagonal + config.start_clearance
    for seed in range(20):
        p = sample_start_positions(spec, config, np.random.default_rng(seed))
        pts = shapely.points(p[:, 0], p[:, 1])
        assert not shapely.contains(yard.buffer(keep_out), pts).any(), seed
        assert (shapely.distance(pts, city.footprints) >= keep_out - 1e-9).all(), seed
        # and the map edge is a keep-out too
        assert (p[:, :2] >= keep_out - 1e-9).all() and (p[:, :2] <= 70.0 - keep_out + 1e-9).all()


def test_a_city_of_thousands_of_buildings_builds_and_steps():
    # MuJoCo's broadphase keeps every body pair in the arena: 3600 building tiles (12 m
    # tiles, a building each) overflow its default size unless the world asks for more
    buildings = tuple(Building(((x, y), (x + 2.0, y), (x + 2.0, y + 2.0), (x, y + 2.0)), 5.0)
                      for x in np.arange(10.0, 1500.0, 25.0) for y in np.arange(10.0, 1500.0, 25.0))
    city = City("grid", (1500.0, 1500.0), buildings)
    world = build_world(MissionSpec(city=city), WorldConfig(n_agents=2, building_tile=12.0))
    assert world.model.nbody > 3600
    mujoco.mj_step(world.model, world.data)
    assert world.data.ncon == 0
    # by default a static body holds a kilometre square of the map: 2 x 2 here
    default = build_world(MissionSpec(city=city), WorldConfig(n_agents=2))
    assert default.model.nbody == 1 + 4 + 2 and len(default.building_geom_ids) == 3600
    mujoco.mj_step(default.model, default.data)
    assert default.data.ncon == 0


# -- what the world's parts promise, one by one --------------------------------------------

def test_each_numeric_world_option_takes_its_documented_range_and_default():
    from helpers import assert_documented_ranges

    assert_documented_ranges(WorldConfig, {
        "n_agents": ("[", 1, 1000, "]", 10),
        "seed": ("[", 0, None, None, 0),
        "start_clearance": ("[", 0.0, 50.0, "]", 1.0),
        "start_separation": ("[", 1.5, 100.0, "]", 3.0),
        "ceiling_margin": ("[", 1.0, 1000.0, "]", 50.0),
        "building_tile": ("[", 1.0, 1000.0, "]", 1000.0),
    })


def test_the_controller_reads_the_estimate_only_when_estimation_is_on():
    from urbansim.disturbance import DisturbanceSpec

    still = build_world(MissionSpec(city=box_city()), WorldConfig(n_agents=2))
    assert still.control_qpos is still.qpos and still.control_qvel is still.qvel
    assert np.array_equal(still.wind, np.zeros((2, 3)))
    windy = build_world(MissionSpec(city=box_city(), disturbance=DisturbanceSpec(wind_speed=3.0)), WorldConfig(n_agents=2))
    assert windy.rotors.air is not None and not windy.rotors.air.estimating
    assert windy.control_qpos is windy.qpos and windy.control_qvel is windy.qvel
    noisy = build_world(MissionSpec(city=box_city(), disturbance=DisturbanceSpec(estimation_noise=True)),
                        WorldConfig(n_agents=2))
    air = noisy.rotors.air
    assert noisy.control_qpos is air.estimate_qpos and noisy.control_qvel is air.estimate_qvel
    assert noisy.wind is air.wind


def test_a_world_without_contacts_keeps_every_geom_out_of_collisions_across_resets():
    world = build_world(MissionSpec(city=box_city()), WorldConfig(n_agents=3, contacts=False))
    m = world.model
    for ids in (world.building_geom_ids, np.flatnonzero(np.isin(m.geom_bodyid, world.drone_body_ids))):
        assert (m.geom_contype[ids] == 0).all() and (m.geom_conaffinity[ids] == 0).all()
    # parking a diverged drone changes its hull and gravity compensation; reset undoes it
    m.geom_contype[world.drone_geom_ids[1]] = 1
    m.body_gravcomp[world.drone_body_ids[1]] = 1.0
    world.reset()
    assert (m.geom_contype[world.drone_geom_ids] == 0).all() and (m.geom_conaffinity[world.drone_geom_ids] == 0).all()
    assert (m.body_gravcomp[world.drone_body_ids] == 0.0).all()
    touching = build_world(MissionSpec(city=box_city()), WorldConfig(n_agents=3))
    m = touching.model
    m.geom_contype[touching.drone_geom_ids[0]] = 0
    touching.reset()
    for ids in (touching.building_geom_ids, touching.drone_geom_ids):
        assert (m.geom_contype[ids] == 1).all() and (m.geom_conaffinity[ids] == 1).all()


@pytest.mark.parametrize("extent", [(120.0, 30.0), (30.0, 120.0)])
def test_start_poses_spread_over_the_whole_of_a_long_map(extent):
    city = City("long", extent, ())
    spec = MissionSpec(city=city)
    config = WorldConfig(n_agents=40, seed=3)
    world = build_world(spec, config)
    keep_out = spec.half_diagonal + config.start_clearance
    p = world.start_positions
    assert (p[:, :2] >= keep_out - 1e-9).all() and (p[:, :2] <= np.array(extent) - keep_out + 1e-9).all()
    long_axis = int(np.argmax(extent))
    assert p[:, long_axis].max() > 0.8 * extent[long_axis] and p[:, long_axis].min() < 0.2 * extent[long_axis]
    assert np.allclose(p[:, 2], spec.altitude)


def test_start_poses_keep_their_separation_when_packed_tight():
    from scipy.spatial.distance import pdist

    from urbansim.world import sample_start_positions

    city = City("open", (40.0, 40.0), ())
    config = WorldConfig(n_agents=80, seed=1, start_separation=3.0)
    p = build_world(MissionSpec(city=city), config).start_positions
    gaps = pdist(p[:, :2])
    assert gaps.min() >= 3.0 and (gaps < 3.3).sum() > 10  # tight: many pairs close to the limit
    # 100 drones, near where random placement jams (about 103 here), still find their places
    dense = sample_start_positions(MissionSpec(city=city), WorldConfig(n_agents=100, seed=1), np.random.default_rng(1))
    assert pdist(dense[:, :2]).min() >= 3.0


def test_the_start_capacity_is_the_hexagonal_packing_of_the_keep_out_square():
    from urbansim.world import sample_start_positions

    city = City("open", (20.0, 20.0), ())
    spec = MissionSpec(city=city)
    config = WorldConfig(start_separation=3.0)
    side = 20.0 - 2 * (spec.half_diagonal + config.start_clearance)
    capacity = int(side * side / (math.sqrt(3) / 2 * 9.0))
    with pytest.raises(ConfigError, match=f"do not fit: .* at most about {capacity} at 3.0 m apart"):
        sample_start_positions(spec, WorldConfig(n_agents=capacity + 1, start_separation=3.0), np.random.default_rng(0))
    # at capacity the count passes; random placement then jams before the hexagonal packing
    with pytest.raises(ConfigError, match=f"could place only \\d+ of {capacity} drones"):
        sample_start_positions(spec, WorldConfig(n_agents=capacity, start_separation=3.0), np.random.default_rng(0))


def test_start_placement_gives_up_after_2000_batches_of_4n_draws():
    from urbansim.world import sample_start_positions

    class Outside:
        """A generator whose every draw lands outside the map."""
        calls = 0

        def uniform(self, low, high, size):
            Outside.calls += 1
            assert size == (4 * 5, 2)
            return np.full(size, -100.0)

    with pytest.raises(ConfigError, match="could place only 0 of 5"):
        sample_start_positions(MissionSpec(city=box_city()), WorldConfig(n_agents=5), Outside())
    assert Outside.calls == 2000


def test_parked_drones_wait_in_a_row_far_above_and_off_the_map():
    from urbansim.world import park_positions, world_box

    spec = MissionSpec(city=box_city())
    parked = park_positions(spec, 4)
    assert parked[:, 0].tolist() == [0.0, 3.0, 6.0, 9.0]
    assert (parked[:, 1] == -10.0).all()
    assert (parked[:, 2] == 12.0 + spec.clearance + 200.0).all()
    ceiling = world_box(spec, WorldConfig())[5]
    assert ceiling == max(12.0 + spec.clearance, spec.altitude) + 50.0 and (parked[:, 2] > ceiling).all()


@pytest.mark.parametrize("extent", [(60.0, 20.0), (20.0, 60.0), (40.0, 40.0)])
def test_the_top_camera_fits_the_map_to_a_16_by_9_frame_with_a_small_border(extent):
    city = City("frame", extent, (Building(((5.0, 5.0), (8.0, 5.0), (8.0, 8.0), (5.0, 8.0)), 6.0),))
    m = build_world(MissionSpec(city=city), WorldConfig(n_agents=1)).model
    cam = m.camera("top")
    assert cam.fovy[0] == 45.0 and np.allclose(cam.pos[:2], np.array(extent) / 2)
    assert np.allclose(cam.quat, (1.0, 0.0, 0.0, 0.0))   # straight down, the map's x across the frame
    half_v = math.tan(math.radians(45.0) / 2) * (cam.pos[2] - city.tallest)   # at roof height
    half_h = half_v * 16 / 9
    # the map fits, and its limiting side fills the frame but for an 8 % border
    fill = max(extent[0] / 2 / half_h, extent[1] / 2 / half_v)
    assert fill == pytest.approx(1 / 1.08, rel=1e-9)


def test_the_scene_is_lit_from_above_in_neutral_light_over_a_grey_ground():
    world = build_world(MissionSpec(city=box_city()), WorldConfig(n_agents=1))
    m = world.model
    assert m.nlight == 2
    for i in range(m.nlight):
        assert m.light_dir[i][2] < 0 and np.allclose(m.light_pos[i][:2], (20.0, 15.0))
        d = m.light_diffuse[i]
        assert np.allclose(d, d[0]) and 0.0 < d[0] <= 1.0
    assert m.light_castshadow.tolist() == [1, 0] and m.light_diffuse[0][0] > m.light_diffuse[1][0]
    # the fill light is the sun mirrored through the vertical: from the opposite side at the
    # same elevation, so no wall facing away is black
    sun, fill = m.light_dir[0], m.light_dir[1]
    assert np.allclose(fill / np.linalg.norm(fill), sun * (-1, -1, 1) / np.linalg.norm(sun))
    assert np.allclose(m.light_pos[:, 2], 100.0)   # above any roof of a bundled preset
    g = world.ground_geom_id
    assert np.allclose(m.geom_pos[g], (20.0, 15.0, 0.0)) and np.allclose(m.geom_size[g], (20.0, 15.0, 1.0))
    # one checker square every 4 m: a scale cue in every frame
    assert np.allclose(m.mat_texrepeat[m.material("ground").id], (40.0 / 4, 30.0 / 4))
    rgba = m.mat_rgba[m.material("building").id]
    assert rgba[3] == 1.0 and (0.0 <= rgba[:3]).all() and (rgba[:3] <= 1.0).all()
    # offscreen frames are 1080p, whatever the map
    assert (m.vis.global_.offwidth, m.vis.global_.offheight) == (1920, 1080)
    tex = m.texture("ground")
    assert tex.width[0] == tex.height[0] == 512
    assert np.allclose(m.stat.center, (20.0, 15.0, 0.0)) and m.stat.extent == 40.0
    # the checker's two colours are greys close to each other
    adr, n = int(m.tex_adr[tex.id]), 512 * 512 * int(m.tex_nchannel[tex.id])
    rgb = m.tex_data[adr:adr + n].reshape(-1, int(m.tex_nchannel[tex.id]))[:, :3].astype(int)
    assert (rgb.max(axis=1) - rgb.min(axis=1)).max() <= 0.1 * 255 and 0.3 * 255 < rgb.mean() < 0.5 * 255


@pytest.mark.parametrize("extent", [(40.0, 30.0), (40.0, 40.0)])
def test_the_overview_camera_looks_north_over_the_map_from_south_of_it(extent):
    # (it cuts the far edge of a square map by 6 %: the camera serves the viewer only)
    m = build_world(MissionSpec(city=City("o", extent, ())), WorldConfig(n_agents=1)).model
    cam = m.camera("overview")
    assert cam.pos[0] == extent[0] / 2 and cam.pos[1] < 0 < cam.pos[2]
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, cam.quat)
    axes = rot.reshape(3, 3).T   # rows: the camera's x, y, z in the world
    assert axes[2][1] < 0 and axes[2][2] > 0   # it looks north and down
    assert np.allclose(axes[0], (1.0, 0.0, 0.0))   # with the map's x across the frame
    tan_v = math.tan(math.radians(cam.fovy[0]) / 2)
    near = np.array([[0.0, 0.0, 0.0], [extent[0], 0.0, 0.0], [extent[0] / 2, extent[1] / 2, 0.0]])
    v = near - cam.pos
    depth = -(v @ axes[2])
    u, w = (v @ axes[0]) / depth, (v @ axes[1]) / depth
    assert (depth > 0).all() and (np.abs(w) <= tan_v).all() and (np.abs(u) <= tan_v * 16 / 9).all()
    # the near edge spans more than half the frame's width
    assert (u[1] - u[0]) > 0.5 * 2 * tan_v * 16 / 9


def test_world_options_are_frozen_and_rays_see_buildings_only():
    import dataclasses

    from urbansim.world import BUILDING_GEOMGROUP, GROUP_GROUND
    with pytest.raises(dataclasses.FrozenInstanceError):
        WorldConfig().n_agents = 3
    assert np.flatnonzero(BUILDING_GEOMGROUP).tolist() == [GROUP_BUILDING] and GROUP_GROUND != GROUP_BUILDING
    world = build_world(MissionSpec(city=box_city()), WorldConfig(n_agents=2))
    world.qvel[:] = np.arange(12.0).reshape(2, 6)
    assert np.array_equal(world.body_rates, world.qvel[:, 3:6]) and np.array_equal(world.velocities, world.qvel[:, :3])
    assert world.ceiling == max(12.0 + world.spec.clearance, world.spec.altitude) + 50.0


def test_a_world_prints_as_its_setup_without_its_state_arrays():
    world = build_world(MissionSpec(city=box_city()), WorldConfig(n_agents=2))
    text = repr(world)
    assert "WorldConfig(" in text and "MissionSpec(" in text
    # the live views, the rotor bank and the spec would print pages for a large team
    for hidden in ("qpos=", "qvel=", "xfrc=", "rotors=", "mjspec="):
        assert hidden not in text


def test_the_orientation_view_is_each_drones_unit_quaternion_in_mujoco_order():
    world = build_world(MissionSpec(city=box_city()), WorldConfig(n_agents=3))
    assert world.quaternions.shape == (3, 4)
    assert np.array_equal(world.quaternions, np.tile((1.0, 0.0, 0.0, 0.0), (3, 1)))   # level at the start
    yaw = np.array([math.cos(0.4), 0.0, 0.0, math.sin(0.4)])
    world.quaternions[1] = yaw
    mujoco.mj_forward(world.model, world.data)
    assert np.allclose(world.data.xquat[world.drone_body_ids[1]], yaw)
    assert np.allclose(world.data.xquat[world.drone_body_ids[[0, 2]]], (1.0, 0.0, 0.0, 0.0))
    assert np.allclose(world.positions, world.start_positions)   # the positions are not touched


def test_the_world_box_reaches_5_m_past_the_map_on_every_side():
    from urbansim.world import world_box

    spec = MissionSpec(city=box_city())
    x0, x1, y0, y1, z0, z1 = world_box(spec, WorldConfig())
    assert (x0, x1, y0, y1, z0) == (-5.0, 45.0, -5.0, 35.0, -1.0)


def test_a_slanted_building_is_a_prism_standing_on_the_ground():
    # a building whose footprint is no axis-aligned box becomes a mesh of its footprint
    # extruded from the ground to its roof
    diamond = Building(((20.0, 8.0), (28.0, 15.0), (20.0, 22.0), (12.0, 15.0)), 9.0)
    world = build_world(MissionSpec(city=City("diamond", (40.0, 30.0), (diamond,))), WorldConfig(n_agents=2))
    m, d = world.model, world.data
    gid = int(world.building_geom_ids[0])
    assert m.geom_type[gid] == mujoco.mjtGeom.mjGEOM_MESH
    mesh = int(m.geom_dataid[gid])
    local = m.mesh_vert[m.mesh_vertadr[mesh]:m.mesh_vertadr[mesh] + m.mesh_vertnum[mesh]]
    rot = d.geom_xmat[gid].reshape(3, 3)
    verts = local @ rot.T + d.geom_xpos[gid]
    assert verts[:, 2].min() == pytest.approx(0.0, abs=1e-9) and verts[:, 2].max() == pytest.approx(9.0)
    hull = shapely.MultiPoint(verts[:, :2]).convex_hull
    assert hull.symmetric_difference(shapely.Polygon(diamond.footprint)).area < 1e-9
    # a ray straight down just inside the footprint's corner meets the roof, one just outside the ground
    geomid = np.array([-1], dtype=np.int32)
    hit = mujoco.mj_ray(m, d, np.array([20.0, 8.5, 30.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid)
    assert geomid[0] == gid and hit == pytest.approx(30.0 - 9.0)
    # a static building weighs nothing in the model: all the mass is the drones'
    assert math.isclose(float(np.sum(m.body_mass)), 2 * world.vehicle.mass)


@pytest.mark.parametrize("contacts", [True, False])
def test_the_saved_xml_keeps_the_worlds_collisions(tmp_path, contacts):
    world = build_world(MissionSpec(city=box_city()), WorldConfig(n_agents=2, contacts=contacts))
    world.save_xml(tmp_path / "world.xml")
    loaded = mujoco.MjModel.from_xml_path(str(tmp_path / "world.xml"))
    assert np.array_equal(loaded.geom_contype, world.model.geom_contype)
    assert np.array_equal(loaded.geom_conaffinity, world.model.geom_conaffinity)
    assert (world.model.geom_contype[world.drone_geom_ids] == int(contacts)).all()
    # the rotor constants are read once into VehicleParams, not copied into the model per drone
    assert world.model.nnumeric == 0 and loaded.nnumeric == 0


def test_a_world_of_many_bodies_asks_for_an_arena_that_holds_every_body_pair():
    # MuJoCo's broadphase keeps 4 bytes per body pair in the arena; past 4 MiB of pairs the
    # world asks for them plus 32 MiB for everything else, below that MuJoCo's default stands
    buildings = tuple(Building(((x, y), (x + 2.0, y), (x + 2.0, y + 2.0), (x, y + 2.0)), 5.0)
                      for x in np.arange(10.0, 400.0, 10.0) for y in np.arange(10.0, 400.0, 10.0))
    city = City("grid", (400.0, 400.0), buildings)
    n = 20
    world = build_world(MissionSpec(city=city), WorldConfig(n_agents=n, building_tile=5.0))
    bodies = world.model.nbody
    assert bodies == 1 + len(buildings) + n   # one tile body per building here
    assert world.model.narena == 4 * bodies * (bodies - 1) // 2 + 32 * 2 ** 20
    small = build_world(MissionSpec(city=box_city()), WorldConfig(n_agents=n))
    assert small.mjspec.memory == mujoco.MjSpec().memory   # unset: MuJoCo sizes the arena
