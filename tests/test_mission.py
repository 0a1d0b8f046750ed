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
from urbansim.errors import ConfigError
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


# -- the result, its files and the runner's small parts ----------------------------------------
def _result(**kw):
    from eval.mission import MissionResult

    fields = dict(config=MissionConfig(steps=50, tick=0.2), metrics={"coverage_percent": 12.5},
                  timeseries=[], wall_time=2.0)
    return MissionResult(**{**fields, **kw})


def test_a_results_simulated_time_and_real_time_factor():
    result = _result()
    assert result.simulated_time == pytest.approx(10.0)          # 50 ticks of 0.2 s
    assert result.real_time_factor == pytest.approx(5.0)         # 10 s flown in 2 s
    assert _result(wall_time=0.0).real_time_factor == math.inf
    assert _result(wall_time=0.5).real_time_factor == pytest.approx(20.0)   # under a second of wall time too


def test_metrics_json_keeps_its_block_order_and_says_no_warnings_when_there_were_none():
    text = _result(metrics={"z": np.float64(1.5), "a": np.arange(3), "n": np.int64(4)}).to_json()
    doc = json.loads(text)
    assert list(doc) == ["format", "config", "versions", "metrics", "mujoco_warnings", "timing"]
    assert list(doc["metrics"]) == ["z", "a", "n"]                # as the metrics gave them, not sorted
    assert doc["metrics"] == {"z": 1.5, "a": [0, 1, 2], "n": 4}
    assert doc["mujoco_warnings"] == {"counts": {}, "texts": []}
    assert text.startswith('{\n  "format": "urbansim.metrics/1"')   # two-space indents
    assert doc["timing"] == {"wall_time_s": 2.0, "real_time_factor": 5.0, "stages_s": None}
    warned = json.loads(_result(mujoco_warnings={"counts": {"mjWARN_BADQACC": 2}, "texts": ["x"]}).to_json())
    assert warned["mujoco_warnings"] == {"counts": {"mjWARN_BADQACC": 2}, "texts": ["x"]}
    with pytest.raises(TypeError, match="not JSON serialisable: object"):
        _result(metrics={"bad": object()}).to_json()


def test_timeseries_csv_has_a_header_every_row_and_round_trip_floats():
    import csv
    import io

    rows = [{"ticks": 10, "coverage_percent": 0.1 + 0.2, "revisit_s": None},
            {"ticks": 20, "coverage_percent": 1.0 / 3.0, "revisit_s": 4.5}]
    text = _result(timeseries=rows).timeseries_csv()
    back = list(csv.DictReader(io.StringIO(text)))
    assert text.splitlines()[0] == "ticks,coverage_percent,revisit_s"
    assert [r["ticks"] for r in back] == ["10", "20"]
    assert [float(r["coverage_percent"]) for r in back] == [0.1 + 0.2, 1.0 / 3.0]   # repr: every bit kept
    assert back[0]["revisit_s"] == "" and back[1]["revisit_s"] == "4.5"
    assert _result(timeseries=[]).timeseries_csv() == ""


def test_planner_options_are_parsed_from_key_value_text():
    from eval.mission import parse_planner_options

    assert parse_planner_options(["overlap=0.2", " axis =x", "flyover=false", "K=12", "overlap=0.3"]) == \
        (("K", 12), ("axis", "x"), ("flyover", False), ("overlap", 0.3))    # sorted, the last one wins
    assert parse_planner_options(["note=a=b"]) == (("note", "a=b"),)
    for bad in ["overlap", "=0.2", " =1"]:
        with pytest.raises(ConfigError) as err:
            parse_planner_options([bad])
        assert err.value.field == "--planner-option" and repr(bad) in err.value.detail


def test_a_city_label_names_a_presets_map_seed_and_a_file_as_it_is(tmp_path):
    from eval.mission import city_label

    assert city_label(MissionConfig(city="mixed", city_seed=3)) == "mixed (map seed 3)"
    path = str(tmp_path / "town.json")
    assert city_label(MissionConfig(city=path)) == path


def test_load_city_reads_presets_and_files_and_names_what_it_cannot(tmp_path):
    from eval.mission import load_city
    from urbansim.citygen import preset_city

    assert load_city("short-sparse", 2) == preset_city("short-sparse", 2)
    town = City("town", (30.0, 20.0), ())
    (tmp_path / "town.json").write_text(town.to_json())
    assert load_city(str(tmp_path / "town.json"), 0) == town
    extensionless = tmp_path / "town"
    extensionless.write_text(town.to_json())
    assert load_city(str(extensionless), 0) == town               # an existing file, whatever its name
    with pytest.raises(ConfigError) as err:
        load_city(str(tmp_path / "town.json"), 0, "skewed")
    assert err.value.field == "height_profile" and "city file" in err.value.detail
    with pytest.raises(ConfigError) as err:
        load_city("downtown", 0)
    assert err.value.field == "city" and "neither a preset" in err.value.detail and "tall-dense" in err.value.detail
    with pytest.raises(ConfigError):
        load_city(str(tmp_path / "missing.json"), 0)              # a city file that is not there


def test_climb_scale_scales_both_vertical_rate_limits_and_nothing_else(tmp_path):
    from controllers import load_gains, save_gains
    from eval.mission import mission_gains

    base = load_gains(None)
    assert mission_gains(MissionConfig()) == base
    fine = tmp_path / "gains.toml"                                    # a rate finer than a micrometre a second
    save_gains(base.replace(climb_rate=2.1234567), fine)
    assert mission_gains(MissionConfig(gains=str(fine))).climb_rate == 2.1234567   # scale 1: the file as it is
    doubled = mission_gains(MissionConfig(climb_scale=2.0))
    assert doubled.climb_rate == pytest.approx(2.0 * base.climb_rate)
    assert doubled.descent_rate == pytest.approx(2.0 * base.descent_rate)
    assert doubled.replace(climb_rate=base.climb_rate, descent_rate=base.descent_rate) == base
    slower = mission_gains(MissionConfig(climb_scale=4.0 / 7.0))
    for rate, limit in ((slower.climb_rate, base.climb_rate), (slower.descent_rate, base.descent_rate)):
        assert rate == pytest.approx(limit * 4.0 / 7.0, abs=5e-7)
        assert abs(rate * 1e6 - round(rate * 1e6)) < 1e-6        # whole micrometres a second: a readable config


@pytest.mark.parametrize("steps, rows", [(15, [10, 15]), (20, [10, 20])])
def test_the_time_series_ends_at_the_last_tick_once(steps, rows):
    config = MissionConfig(city="short-sparse", planner="voronoi", agents=2, steps=steps, log_every=10, points=500)
    result = run_mission(config)
    assert [row["ticks"] for row in result.timeseries] == rows
    assert "planner_report" not in result.metrics and result.metrics["target_clips"] == 0


def test_a_lawnmower_mission_reports_its_cycle_in_the_metrics():
    result = run_mission(MissionConfig(city="short-sparse", planner="lawnmower", agents=2, steps=5, points=500))
    report = result.metrics["planner_report"]
    assert report["sweep_axis"] in ("x", "y") and report["cycle_length_m"] > 0
    assert 0.0 <= report["cycle_observing_share"] <= report["best_placement_observing_share"] <= 1.0


def test_the_mission_figure_samples_a_drone_every_steps_over_2000_ticks(tmp_path, monkeypatch):
    import eval.plots

    drawn = []
    monkeypatch.setattr(eval.plots, "plot_mission", lambda path, city, points, visits, trajectories, *a, **k:
                        (drawn.append(trajectories.shape), path.write_bytes(b"")))
    # every max(1, steps // 2000) ticks: under 4000 samples a drone, however long the mission
    for steps, samples in ((30, 30), (3998, 3998), (4000, 2000)):
        config = MissionConfig(city="short-sparse", planner="voronoi", agents=1, steps=steps, points=200)
        run_mission(config, tmp_path / str(steps))
        assert drawn[-1] == (1, samples, 3), steps


def test_a_mission_config_is_frozen_and_its_planner_options_are_key_value_pairs():
    import dataclasses

    config = MissionConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.agents = 3
    for bad in ([("overlap", 0.2)], (("overlap",),), ((1, 0.2),), ("overlap",)):
        with pytest.raises(ConfigError) as err:
            MissionConfig(planner="lawnmower", planner_options=bad).validate()
        assert err.value.field == "planner_options", bad
    MissionConfig(planner="lawnmower", planner_options=(("overlap", 0.2),)).validate()
    assert MissionConfig.from_dict({"agents": 3}).agents == 3          # no planner options given: none


def test_a_height_profile_shapes_a_preset_and_is_refused_for_a_city_file(tmp_path):
    from eval.mission import load_city

    assert MissionConfig(city="mixed", height_profile="skewed").validate().height_profile == "skewed"
    for path in (tmp_path / "town.json", tmp_path / "town.osm", tmp_path / "town.geojson"):   # none of them there
        with pytest.raises(ConfigError) as err:
            MissionConfig(city=str(path), height_profile="skewed").validate()
        assert err.value.field == "height_profile"
        with pytest.raises(ConfigError) as err:
            load_city(str(path), 0, "skewed")
        assert err.value.field == "height_profile", path


def test_a_mission_reports_progress_and_stage_times_only_when_asked(tmp_path):
    config = MissionConfig(city="short-sparse", planner="voronoi", agents=2, steps=12, points=200)
    calls = []
    plain = run_mission(config, progress=lambda ticks, wall: calls.append((ticks, wall)))
    assert [t for t, _ in calls] == list(range(1, 13))
    walls = [w for _, w in calls]
    assert walls == sorted(walls) and 0.0 <= walls[0] and walls[-1] <= plain.wall_time < 60.0
    assert plain.stage_times is None
    profiled = run_mission(config, profile=True)
    assert set(profiled.stage_times) and all(v >= 0.0 for v in profiled.stage_times.values())
    assert plain.metrics == profiled.metrics                           # timing the stages changes nothing
    from eval.mission import build_mission

    assert build_mission(config).simulation.times is None              # built on its own: not profiled either


def test_the_mission_figure_is_titled_with_the_mission(tmp_path, monkeypatch):
    import eval.plots

    titles = []
    monkeypatch.setattr(eval.plots, "plot_mission", lambda path, *a, title, **k:
                        (titles.append(title), path.write_bytes(b"")))
    config = MissionConfig(city="short-sparse", city_seed=2, planner="voronoi", agents=2, steps=30, tick=0.2, points=200)
    result = run_mission(config, tmp_path / "out")
    assert titles == [f"voronoi, 2 drones, short-sparse (map seed 2), 6 s: "
                      f"{result.metrics['coverage_percent']:.1f}% covered"]


def test_a_sweep_output_folder_is_made_with_its_parents_and_may_exist(tmp_path):
    from eval.mission import prepare_out_dir

    nested = tmp_path / "a" / "b" / "c"
    assert prepare_out_dir(nested) == nested and nested.is_dir()
    assert prepare_out_dir(nested) == nested                           # again: it may exist
    assert not any(p.name.startswith(".probe") for p in nested.iterdir())
    for empty in ("", "  "):
        with pytest.raises(ConfigError) as err:
            prepare_out_dir(empty)
        assert err.value.field == "out"
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError) as err:
        prepare_out_dir(tmp_path / "file" / "inside")
    assert err.value.field == "out" and "cannot write to" in err.value.detail


def test_an_output_folder_that_cannot_be_made_is_refused_with_the_systems_reason(tmp_path):
    from eval.mission import open_out_dir, prepare_out_dir

    too_long = tmp_path / ("x" * 300)                  # longer than a file name may be
    for claim in (open_out_dir, prepare_out_dir):
        with pytest.raises(ConfigError) as err:
            claim(too_long)
        assert err.value.field == "out"
        assert err.value.detail == f"cannot write to {str(too_long)!r}: File name too long", claim
    assert list(tmp_path.iterdir()) == []


def test_a_mission_that_fails_after_claiming_its_folder_leaves_nothing(tmp_path, monkeypatch):
    import eval.plots

    def broken(*args, **kwargs):
        raise RuntimeError("the figure failed")

    monkeypatch.setattr(eval.plots, "plot_mission", broken)
    config = MissionConfig(city="short-sparse", planner="voronoi", agents=1, steps=5, points=200)
    with pytest.raises(RuntimeError, match="the figure failed"):
        run_mission(config, tmp_path / "runs" / "one")
    assert list(tmp_path.iterdir()) == []           # no folder, no staging folder, no parent made for it


def test_a_flight_stopped_by_an_error_raises_that_error_and_leaves_its_log_readable(tmp_path):
    from mcap.reader import make_reader

    config = MissionConfig(city="short-sparse", planner="voronoi", agents=1, steps=20, points=200)

    def stop_at_tick_5(ticks, wall):
        if ticks == 5:
            raise RuntimeError("stopped at tick 5")

    with pytest.raises(RuntimeError, match="stopped at tick 5"):
        run_mission(config, progress=stop_at_tick_5)              # no log: the error itself
    log = tmp_path / "run.mcap"
    with pytest.raises(RuntimeError, match="stopped at tick 5"):
        run_mission(config, progress=stop_at_tick_5, log_path=log)
    with open(log, "rb") as f:                                     # closed: a summary, and the ticks flown
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count > 0


def test_bad_input_found_mid_flight_is_raised_and_leaves_no_log(tmp_path):
    config = MissionConfig(city="short-sparse", planner="voronoi", agents=1, steps=20, points=200)

    def refuse_at_tick_5(ticks, wall):   # as an outside planner breaking its contract would
        if ticks == 5:
            raise ConfigError("planner", "returned targets of the wrong shape")

    with pytest.raises(ConfigError, match="wrong shape"):
        run_mission(config, progress=refuse_at_tick_5)
    log = tmp_path / "run.mcap"
    with pytest.raises(ConfigError, match="wrong shape"):
        run_mission(config, progress=refuse_at_tick_5, log_path=log)
    assert not log.exists()                                        # no flight to keep
