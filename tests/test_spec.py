"""One owner per shared quantity: set a value once and every part of the mission uses it.

Each test flies (or builds) a mission with one non-default value and checks every part
that uses the quantity against geometry or physics, not against the spec's own fields.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from eval.mission import MissionConfig, build_mission
from planners.flyover import FlyOver
from urbansim.city import Building, City
from urbansim.errors import ConfigError
from urbansim.spec import MissionSpec, SensingSpec

CAMERA_BELOW_BODY = 0.16  # m, the camera site of assets/quadrotor.xml


@pytest.fixture(scope="module")
def open_city(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("cities") / "open.json"
    path.write_text(City("open", (40.0, 40.0), ()).to_json())
    return str(path)


@pytest.fixture(scope="module")
def tower_city(tmp_path_factory) -> str:
    tower = Building(((15.0, 15.0), (25.0, 15.0), (25.0, 25.0), (15.0, 25.0)), 12.0)
    path = tmp_path_factory.mktemp("cities") / "tower.json"
    path.write_text(City("tower", (40.0, 40.0), (tower,)).to_json())
    return str(path)


def flown(ticks: int, on_station: bool = False, **config):
    """Fly a 4-drone mission; `on_station`: rectangular drones start on their 2 x 2 centres
    of the 40 x 40 m map, so every tick sees the same four discs."""
    mission = build_mission(MissionConfig(**{"agents": 4, "points": 4000, "steps": ticks, **config}))
    if on_station:
        xy = np.array([[10.0, 10.0], [30.0, 10.0], [10.0, 30.0], [30.0, 30.0]])
        mission.world.start_positions[:, :2] = xy
    mission.simulation.reset()
    mission.simulation.run(ticks)
    return mission


def test_every_part_is_built_from_the_one_spec(open_city):
    mission = build_mission(MissionConfig(city=open_city, planner="ergodic", agents=2, points=100))
    sim = mission.simulation
    sim.reset()
    spec = mission.spec
    assert sim.planner.spec is spec and sim.planner.core.spec is spec
    assert sim.planner.layer(FlyOver).spec is spec
    assert sim.sensor.spec is spec and mission.world.spec is spec
    assert mission.metrics.tick == spec.tick and mission.metrics.above_band_altitude == spec.above_band


def test_altitude_moves_the_drones_the_camera_the_metrics_and_the_lanes(open_city):
    altitude = 6.0
    mission = flown(200, on_station=True, city=open_city, planner="rectangular", altitude=altitude)
    world, metrics = mission.world, mission.metrics
    # start poses and the hover are at 6 m
    assert np.allclose(world.start_positions[:, 2], altitude)
    assert np.abs(world.positions[:, 2] - altitude).max() < 0.05
    final = metrics.final()
    # the camera observes at 6 m (with its band): all the time once on station, never "above the band"
    assert final["time_above_band_mean"] == 0.0
    assert final["time_observing_mean"] == pytest.approx(200 * 0.1)
    # and sees the disc of the camera's real height: (6 - 0.16) tan 45 deg
    radius = altitude - CAMERA_BELOW_BODY
    expected = 4 * math.pi * radius ** 2 / 40.0 ** 2
    sigma = math.sqrt(expected * (1 - expected) / 4000)
    assert abs(final["coverage_percent"] / 100 - expected) < 4 * sigma + 0.01
    # the lawnmower spaces its lanes by that same radius
    lawnmower = build_mission(MissionConfig(city=open_city, planner="lawnmower", agents=2, points=100,
                                            altitude=altitude,
                                            planner_options=(("overlap", 0.0), ("placement", "paper"))))
    lawnmower.simulation.reset()
    core = lawnmower.simulation.planner.core
    assert core.swath == pytest.approx(2 * radius)
    lanes = np.unique(np.round(core.planar[:, 1], 6))  # passes along x on this square map
    # with no overlap the strips of half-width r touch: no gap between lanes, and the
    # outer lanes sit exactly r inside the map's edges, so no strip along an edge is unseen
    assert np.diff(lanes).max() <= 2 * radius + 1e-9
    assert lanes[0] == pytest.approx(radius) and lanes[-1] == pytest.approx(40.0 - radius)


def test_band_and_tilt_limit_decide_when_the_camera_observes(open_city):
    def observing(z: float, tilt_deg: float, **config) -> bool:
        mission = build_mission(MissionConfig(city=open_city, planner="rectangular", agents=1, points=100, **config))
        half = math.radians(tilt_deg) / 2
        q = np.array([[math.cos(half), math.sin(half), 0.0, 0.0]])
        _, _, obs = mission.simulation.sensor.camera_state(np.array([[20.0, 20.0, z]]), q)
        return bool(obs[0])

    assert not observing(4.7, 0.0)                 # default band 0.5 m
    assert observing(4.7, 0.0, band=0.8)
    assert observing(4.0, 20.0) and not observing(4.0, 20.0, max_tilt_deg=15.0)
    mission = build_mission(MissionConfig(city=open_city, agents=1, points=100, band=0.8))
    assert mission.metrics.above_band_altitude == pytest.approx(4.8)


def test_field_of_view_sets_the_footprint_and_the_lanes(open_city):
    fov = 60.0
    mission = flown(100, on_station=True, city=open_city, planner="rectangular", fov_deg=fov)
    radius = (4.0 - CAMERA_BELOW_BODY) * math.tan(math.radians(fov / 2))
    expected = 4 * math.pi * radius ** 2 / 40.0 ** 2
    sigma = math.sqrt(expected * (1 - expected) / 4000)
    assert abs(mission.metrics.final()["coverage_percent"] / 100 - expected) < 4 * sigma + 0.01
    lawnmower = build_mission(MissionConfig(city=open_city, planner="lawnmower", agents=2, points=100,
                                            fov_deg=fov, planner_options=(("overlap", 0.0), ("placement", "paper"))))
    lawnmower.simulation.reset()
    assert lawnmower.simulation.planner.core.swath == pytest.approx(2 * radius)


def test_tick_sets_the_loop_the_metrics_and_the_planners(open_city):
    mission = flown(10, city=open_city, planner="ergodic", tick=0.2, log_every=5)
    sim = mission.simulation
    assert sim.substeps == 50 and mission.world.data.time == pytest.approx(2.0)
    assert [row["time"] for row in mission.metrics.timeseries] == pytest.approx([1.0, 2.0])
    assert sim.planner.core.time == pytest.approx(2.0)          # the ergodic law's clock
    assert sim.planner.layer(FlyOver).spec.tick == 0.2           # crossings measured in 0.2 s ticks


def test_timestep_sets_the_physics_and_the_controllers_loops(open_city):
    mission = flown(5, city=open_city, planner="rectangular", timestep=0.002)
    assert mission.world.model.opt.timestep == 0.002 and mission.simulation.substeps == 50
    outer = next(r for r in mission.simulation.controller.schedule() if r.stage == "outer")
    assert outer.every_steps == 10 and outer.hz == pytest.approx(50.0)
    assert mission.world.data.time == pytest.approx(0.5)


@pytest.mark.filterwarnings("ignore:drone 0. target")
def test_clearance_sets_the_crossing_height_the_guard_and_the_world(tower_city):
    mission = build_mission(MissionConfig(city=tower_city, planner="ergodic", agents=2, points=100, clearance=3.5))
    mission.simulation.reset()
    flyover = mission.simulation.planner.layer(FlyOver)
    assert flyover.required_altitude(np.array([[20.0, 20.0]]))[0] == pytest.approx(12.0 + 3.5)
    moved, clipped = mission.guard.apply(np.array([[20.0, 20.0, 5.0]]))
    assert clipped[0] and moved[0, 2] == pytest.approx(12.0 + 3.5)
    assert mission.world.ceiling == pytest.approx(12.0 + 3.5 + mission.world.config.ceiling_margin)


def test_the_gains_limits_reach_the_planner(open_city, tmp_path):
    from controllers import load_gains, save_gains

    path = tmp_path / "slow.toml"
    save_gains(load_gains().replace(u_max=1.5, climb_rate=1.0, descent_rate=0.8), path)
    mission = build_mission(MissionConfig(city=open_city, planner="ergodic", agents=2, points=100, gains=str(path)))
    mission.simulation.reset()
    assert mission.spec.limits == mission.simulation.controller.gains.flight_limits()
    planner = mission.simulation.planner
    for k in range(20):  # the ergodic law's reference flies at the controller's cruise speed
        planner.plan(0.1 * k, mission.world.positions.copy(), np.zeros((2, 3)))
    assert np.linalg.norm(planner.core.velocity, axis=1) == pytest.approx([1.5, 1.5], rel=1e-9)


@pytest.mark.parametrize("sensing, field", [
    (dict(altitude=4.0, band=3.6), "band"),
    (dict(altitude=0.5), "altitude"),
    (dict(fov_deg=175.0), "fov_deg"),
])
def test_sensing_rules_that_contradict_each_other_are_refused(sensing, field):
    with pytest.raises(ConfigError) as err:
        MissionSpec(city=City("open", (40.0, 40.0), ()), sensing=SensingSpec(**sensing))
    assert err.value.field == field


def test_a_camera_below_the_ground_is_refused(tmp_path):
    # a vehicle whose camera hangs 2 m below the body cannot observe from 1.5 m
    from urbansim.vehicle import QUADROTOR_XML

    text = QUADROTOR_XML.read_text()
    assert 'name="camera" pos="0 0 -0.16"' in text
    xml = tmp_path / "low_camera.xml"
    xml.write_text(text.replace('name="camera" pos="0 0 -0.16"', 'name="camera" pos="0 0 -2.0"'))
    with pytest.raises(ConfigError) as err:
        MissionSpec(city=City("open", (40.0, 40.0), ()), sensing=SensingSpec(altitude=1.5), vehicle_xml=str(xml))
    assert err.value.field == "altitude" and "below the ground" in err.value.detail
    assert MissionSpec(city=City("open", (40.0, 40.0), ()), vehicle_xml=str(xml)).footprint_radius == \
        pytest.approx(2.0)  # (4 - 2) tan 45 deg


def test_the_vehicles_size_comes_from_its_mjcf():
    spec = MissionSpec(city=City("open", (40.0, 40.0), ()))
    assert spec.half_width == pytest.approx(0.5) and spec.half_diagonal == pytest.approx(math.sqrt(0.5))
    assert spec.camera_offset == pytest.approx(-CAMERA_BELOW_BODY)
    assert spec.footprint_radius == pytest.approx((4.0 - CAMERA_BELOW_BODY) * math.tan(math.radians(45)))
