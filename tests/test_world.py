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
