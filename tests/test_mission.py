"""The mission end to end, checked against geometry and physics, not against itself."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from controllers import CascadeController
from eval.metrics import CoverageMetrics
from eval.mission import MissionConfig, run_mission
from planners import make_planner
from urbansim.city import City
from urbansim.sensing import DownwardCamera, sample_ground_points
from urbansim.sim import Simulation
from urbansim.spec import MissionSpec
from urbansim.world import WorldConfig, build_world


def fly_rectangular_open_map(n_ticks: int):
    """Four drones holding the centres of a 2 x 2 split of an empty 40 x 40 m map."""
    city = City("open", (40.0, 40.0), ())
    world = build_world(MissionSpec(city=city), WorldConfig(n_agents=4, seed=0))
    centres = np.array([[10.0, 10.0, 4.0], [30.0, 10.0, 4.0], [10.0, 30.0, 4.0], [30.0, 30.0, 4.0]])
    world.start_positions[:] = centres  # start on station: every tick then sees the same discs
    points = sample_ground_points(city, 10000, np.random.default_rng(1))
    metrics = CoverageMetrics(points, world.spec, n_agents=4, log_every=10)
    sim = Simulation(world, make_planner("rectangular"), CascadeController(), rng=np.random.default_rng(2),
                     sensor=DownwardCamera(world.spec, points), observers=[metrics])
    sim.reset()
    sim.run(n_ticks)
    return world, points, metrics.final()


def test_rectangular_on_open_map_covers_four_discs():
    n_ticks = 300
    world, points, final = fly_rectangular_open_map(n_ticks)
    camera_height = 4.0 + world.vehicle.camera_offset
    radius = camera_height * math.tan(math.radians(45.0))
    expected = 4 * math.pi * radius ** 2 / (40.0 * 40.0)
    sampling_sigma = math.sqrt(expected * (1 - expected) / len(points))
    assert abs(final["coverage_percent"] / 100 - expected) < 4 * sampling_sigma + 0.004
    # static drones see the same points all mission long: time spent = share seen x mission time
    mission_time = n_ticks * 0.1
    assert final["time_spent_mean"] == pytest.approx(final["coverage_percent"] / 100 * mission_time, rel=0.02)
    assert final["revisit_time_mean_paper"] == 0.0
    assert final["visits_mean"] == pytest.approx(final["coverage_percent"] / 100, rel=0.02)
    assert final["building_contacts"] == 0 and final["agent_contacts"] == 0


def test_same_config_same_metrics_json(tmp_path):
    config = MissionConfig(city="short-dense", planner="voronoi", agents=4, steps=60, seed=3, points=3000)
    a = json.loads(run_mission(config, tmp_path / "a").to_json())
    b = json.loads(run_mission(config, tmp_path / "b").to_json())
    a.pop("timing"), b.pop("timing")
    assert json.dumps(a) == json.dumps(b)
    files_a = (tmp_path / "a" / "metrics.json").read_text()
    files_b = (tmp_path / "b" / "metrics.json").read_text()
    strip = lambda text: {k: v for k, v in json.loads(text).items() if k != "timing"}  # noqa: E731
    assert strip(files_a) == strip(files_b)
    assert (tmp_path / "a" / "timeseries.csv").read_bytes() == (tmp_path / "b" / "timeseries.csv").read_bytes()
    c = json.loads(run_mission(replace(config, seed=4)).to_json())
    assert c["metrics"] != a["metrics"]


def test_mission_config_round_trips():
    config = MissionConfig(planner="lawnmower", agents=7, planner_options=(("overlap", 0.2),))
    assert MissionConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config


def test_planners_plan_with_the_controllers_limits(tmp_path):
    from controllers import load_gains, save_gains
    from eval.mission import build_mission
    from urbansim.defaults import BRAKE_MARGIN

    gentle = load_gains().replace(xy_acc=2.0, climb_rate=1.2, u_max=2.5, xy_vel_max=5.0)
    path = tmp_path / "gentle.toml"
    save_gains(gentle, path)
    mission = build_mission(MissionConfig(agents=2, steps=1, points=100, gains=str(path)))
    mission.simulation.reset()
    limits = mission.simulation.planner.spec.limits
    assert limits.brake_accel == pytest.approx(BRAKE_MARGIN * 2.0)
    assert limits.climb_rate == 1.2 and limits.u_max == 2.5
    assert mission.simulation.controller.gains == gentle


def test_rectangular_on_an_open_map_holds_and_observes_and_is_not_flagged(tmp_path):
    """Four drones holding their centres on an empty map: the modes say holding, the camera
    observes nearly all the time, no warning; a run with the share forced low is flagged."""
    from eval.mission import MissionResult
    from eval.report import observing_warning

    city = City("open", (40.0, 40.0), ())
    path = tmp_path / "open.json"
    path.write_text(city.to_json())
    result = run_mission(MissionConfig(city=str(path), planner="rectangular", agents=4, steps=400, points=500))
    m = result.metrics
    assert m["mode_share"]["holding"] > 0.5 and m["mode_share"]["crossing"] == 0.0
    assert sum(v for v in m["mode_share"].values()) == pytest.approx(1.0)
    assert m["observing_share"] > 0.8 and observing_warning(result) is None
    low = MissionResult(result.config, {**m, "observing_share": 0.02, "time_above_band_mean": 39.0},
                        result.timeseries, result.wall_time)
    line = observing_warning(low)
    assert line is not None and "rectangular" in line and "2.0%" in line and "39.0 s" in line


def _draws(**changes):
    """What a mission's randomness decided: its map, start poses, ground points and the
    planner's first draws (the ergodic law's initial headings, drawn at reset from the rng)."""
    from eval.mission import build_mission

    config = MissionConfig(**{**dict(city="tall-dense", planner="ergodic", agents=5, points=500, steps=10), **changes})
    m = build_mission(config)
    m.simulation.reset()
    city = [(b.footprint, b.height) for b in m.spec.city.buildings]
    return city, m.world.start_positions.copy(), m.simulation.sensor.points.copy(), m.planner.core.direction.copy()


def test_the_trial_seed_reaches_every_draw_and_the_map_seed_only_the_map():
    city, starts, points, headings = _draws(seed=1, city_seed=0)
    again = _draws(seed=1, city_seed=0)
    assert city == again[0]
    for a, b in zip((starts, points, headings), again[1:]):
        np.testing.assert_array_equal(a, b)
    trial = _draws(seed=2, city_seed=0)
    assert trial[0] == city                                  # same map...
    assert not np.allclose(trial[1], starts)                 # ...new start poses,
    assert not np.allclose(trial[2], points)                 # new ground points,
    assert not np.allclose(trial[3], headings)               # new planner draws
    mapped = _draws(seed=1, city_seed=1)
    assert mapped[0] != city                                 # a new map...
    np.testing.assert_array_equal(mapped[3], headings)       # ...and the planner's draws untouched
    # the streams are apart: more points, or another planner, leave the other draws as they were
    more = _draws(seed=1, points=800)
    np.testing.assert_array_equal(more[1], starts)
    np.testing.assert_array_equal(more[3], headings)
    other = _draws(seed=1, planner="biased-ergodic")
    np.testing.assert_array_equal(other[2], points)


# Every numeric mission field's range and default (docs/paper.md's defaults where the paper
# is silent; the quick start's mission: 10 drones for 600 ticks, 60 s)
MISSION_RANGES = {
    "city_seed": ("[", 0, None, None, 0),
    "agents": ("[", 1, 1000, "]", 10),
    "steps": ("[", 1, 10_000_000, "]", 600),
    "seed": ("[", 0, None, None, 0),
    "tick": (0.1,),          # a whole number of physics steps (tests/test_spec.py)
    "timestep": (0.004,),
    "altitude": (4.0,),      # the band must stay clear of the ground (tests/test_spec.py)
    "band": (0.5,),
    "max_tilt_deg": ("[", 0.0, 90.0, "]", 25.0),
    "fov_deg": ("(", 0.0, 170.0, "]", 90.0),
    "clearance": ("[", 0.5, 50.0, "]", 2.0),
    "points": ("[", 1, 1_000_000, "]", 10000),
    "log_every": ("[", 1, None, None, 10),
    "climb_scale": ("(", 0.0, 4.0, "]", 1.0),
    "intruder_count": ("[", 1, 1_000_000, "]", 10000),
    "intruder_walk_speed": ("(", 0.0, 20.0, "]", None),
    "wind_speed": ("[", 0.0, 20.0, "]", 0.0),
    "wind_direction_deg": ("[", -360.0, 360.0, "]", 0.0),
    "gust_speed": ("[", 0.0, 20.0, "]", 4.0),
    "gust_interval": ("[", 0.1, 100_000.0, "]", 30.0),
}


def test_each_numeric_mission_field_takes_its_documented_range_and_default():
    from helpers import assert_documented_ranges

    assert_documented_ranges(MissionConfig, MISSION_RANGES)
    defaults = MissionConfig()
    # the switches: the paper's planners keep drones apart; the extras are off until asked for
    assert defaults.separation and not defaults.intruders and not defaults.gusts
    assert (defaults.city, defaults.planner, defaults.height_profile) == ("tall-dense", "ergodic", None)
