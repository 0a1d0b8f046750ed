"""Random input to every validator gives a valid object or a clean ConfigError, never another
exception: city specs (JSON objects), experiment files (TOML tables), mission configs, gains
sections, planner options, and the raw text of JSON and TOML files."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from urbansim.city import City
from urbansim.errors import ConfigError, one_line

SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                             HealthCheck.too_slow])

# any JSON value (TOML's are a subset, plus dates, which the validators must refuse too)
scalars = (st.none() | st.booleans() | st.integers(-10**20, 10**20) | st.floats(allow_nan=True, allow_infinity=True)
           | st.text(max_size=12))
json_values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4)
                           | st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=16)
numbers = st.integers(-5, 2100) | st.floats(-10.0, 2100.0) | st.sampled_from([math.nan, math.inf, -0.0, 1e-300, 1e308])
loose_number = numbers | scalars


def mostly(sane, wild):
    """`sane` three times in four, so that most examples pass the early checks and reach the deep ones."""
    return st.sampled_from([True, True, True, False]).flatmap(lambda ok: sane if ok else wild)


def outcome(build, *args, **kwargs):
    """`build(...)`'s result, or None when it raised ConfigError; any other exception fails."""
    try:
        result = build(*args, **kwargs)
        event("accepted")
        return result
    except ConfigError as exc:
        event(f"refused: {exc.field.split('[')[0].split('.')[-1][:20]}")
        text = str(exc)
        assert text.startswith(f"{one_line(exc.field)}: ") and text.isprintable(), text
        return None



def chance(draw, k, n) -> bool:
    """True in k of n draws: how often a generator includes an optional key (shrinks to False)."""
    return draw(st.integers(0, n - 1)) >= n - k

@st.composite
def footprints(draw):
    """Mostly near-valid footprints (boxes, triangles, in and out of the map), some garbage."""
    kind = draw(st.sampled_from(["sane"] * 12 + ["box", "poly", "junk"]))
    if kind == "sane":
        x, y = draw(st.floats(0, 90)), draw(st.floats(0, 90))
        w, h = draw(st.floats(0.5, 10)), draw(st.floats(0.5, 10))
        return [[x, y], [x + w, y], [x + w, y + h], [x, y + h]]
    if kind == "box":
        x, y = draw(numbers), draw(numbers)
        w, h = draw(numbers), draw(numbers)
        return [[x, y], [x + w, y], [x + w, y + h], [x, y + h]] if all(
            isinstance(v, (int, float)) for v in (x, y, w, h)) else [[x, y]]
    if kind == "poly":
        return draw(st.lists(st.lists(loose_number, min_size=2, max_size=2) | st.lists(loose_number, max_size=3),
                             max_size=7))
    return draw(json_values)


@st.composite
def buildings(draw):
    building = {"footprint": draw(footprints()), "height": draw(mostly(st.floats(1, 60), loose_number))}
    if draw(st.booleans()):
        building["complex_id"] = draw(st.integers(0, 3) | scalars)
    if chance(draw, 1, 30):
        building[draw(st.text(max_size=6))] = draw(scalars)
    return building


@st.composite
def city_specs(draw):
    spec = {"extent": draw(mostly(st.lists(st.floats(20, 150), min_size=2, max_size=2),
                                  st.lists(loose_number, min_size=0, max_size=3) | scalars)),
            "buildings": draw(mostly(st.lists(buildings(), max_size=3), json_values))}
    for key, value in (("format", mostly(st.just("urbansim.city/1"), st.just("urbansim.city/2") | scalars)),
                       ("name", mostly(st.text(max_size=8), scalars)),
                       ("seed", mostly(st.integers(0, 10**12), st.integers(-3, 0) | scalars)),
                       ("params", json_values)):
        if chance(draw, 1 if key == "params" else 4, 10):
            spec[key] = draw(value)
    if chance(draw, 1, 20):
        spec[draw(st.text(max_size=6))] = draw(json_values)
    return spec


@SETTINGS
@given(city_specs())
def test_a_random_city_spec_is_a_valid_city_or_a_config_error(spec):
    city = outcome(City.from_dict, spec)
    if city is not None:  # what was accepted honours the schema: inside the map, disjoint
        l1, l2 = city.extent
        assert 0 < l1 <= 2000 and 0 < l2 <= 2000
        for i, a in enumerate(city.buildings):
            assert city.map_polygon.buffer(1e-6).contains(a.polygon) and a.height > 0
            for b in city.buildings[i + 1:]:
                assert a.polygon.distance(b.polygon) > 0 or (a.complex_id is not None and a.complex_id == b.complex_id)


@SETTINGS
@given(json_values)
def test_any_json_value_as_a_city_is_a_city_or_a_config_error(value):
    outcome(City.from_dict, value)


@SETTINGS
@given(st.text(max_size=200) | st.sampled_from(["[" * 5000, '{"a":' * 3000, "[1e400]", '{"extent": [NaN, 1]}']))
def test_any_text_as_a_city_file_is_a_city_or_a_config_error(text):
    outcome(City.from_json, text)


@SETTINGS
@given(st.text(max_size=200) | st.sampled_from(["a = 2023-02-30", "a = [" * 3000, "[a.b.c]\n[a]\nb = 1",
                                                 "a = 1979-05-27T07:32:00-99:00"]))
def test_any_text_as_a_toml_file_is_a_table_or_a_config_error(text):
    from urbansim.limits import parse_toml

    data = outcome(parse_toml, text, "file.toml")
    assert data is None or isinstance(data, dict)


MISSION_FIELDS = ("city", "city_seed", "planner", "agents", "steps", "seed", "tick", "timestep", "altitude", "band",
                  "max_tilt_deg", "fov_deg", "clearance", "points", "log_every", "separation", "planner_options",
                  "gains", "intruders", "intruder_count", "intruder_dwells", "intruder_strategies",
                  "intruder_walk_speed")
field_values = (loose_number | st.sampled_from(["tall-dense", "mixed", "ergodic", "lawnmower", "nope", "1,2", "x.json",
                                                "random,timing", "", "0.1"])
                | st.dictionaries(st.sampled_from(["K", "overlap", "separation", "u_max", "zz"]), loose_number,
                                  max_size=3))


SANE_MISSION = {"city": st.sampled_from(["tall-dense", "mixed", "nope"]), "city_seed": st.integers(0, 3),
                "planner": st.sampled_from(["ergodic", "lawnmower", "voronoi", "nope"]), "agents": st.integers(1, 30),
                "steps": st.integers(1, 1000), "tick": st.sampled_from([0.1, 0.2, 0.05, 0.004, 0.07]),
                "timestep": st.sampled_from([0.004, 0.002, 0.001, 0.01]), "altitude": st.floats(1, 12),
                "band": st.floats(0, 2), "fov_deg": st.floats(10, 170), "points": st.integers(1, 20000),
                "separation": st.booleans(), "intruders": st.booleans(),
                "intruder_dwells": st.sampled_from(["10", "5,20", "0", "x", ",".join(["1"] * 101)]),
                "planner_options": st.fixed_dictionaries({}, optional={"u_max": st.floats(0.1, 5),
                                                                       "separation": st.booleans()})}


@st.composite
def mission_dicts(draw):
    data = {}
    for key in draw(st.lists(st.sampled_from(MISSION_FIELDS), max_size=7, unique=True)):
        data[key] = draw(mostly(SANE_MISSION.get(key, field_values), field_values))
    if chance(draw, 1, 20):
        data[draw(st.text(max_size=6))] = draw(field_values)
    return data


@SETTINGS
@given(mission_dicts())
def test_a_random_mission_config_is_valid_or_a_config_error(data):
    from eval.mission import MissionConfig

    config = outcome(MissionConfig.from_dict, data)
    if config is not None:
        assert config.validate() is config


@pytest.fixture(scope="module")
def experiment_dir(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("experiments")
    (folder / "c.json").write_text('{"extent": [40, 40], "buildings": [{"footprint": [[5,5],[11,5],[11,11],[5,11]], '
                                   '"height": 9}]}')
    return folder


experiment_values = {
    "name": mostly(st.text(max_size=8), scalars),
    "description": mostly(st.text(max_size=8), scalars),
    "cities": mostly(st.lists(st.sampled_from(["tall-sparse", "c.json"]), min_size=1, max_size=2, unique=True),
                     st.lists(st.sampled_from(["tall-dense", "mixed", "c.json", "nope", "../c.json"]), max_size=2)
                     | scalars),
    "planners": mostly(st.lists(st.sampled_from(["ergodic", "lawnmower", "voronoi"]), min_size=1, max_size=2,
                                unique=True),
                       st.lists(st.sampled_from(["ergodic", "lawnmower", "voronoi", "nope", ""]), max_size=2) | scalars),
    "agents": mostly(st.lists(st.integers(1, 4), min_size=1, max_size=2, unique=True),
                     st.lists(st.integers(-1, 4) | scalars, max_size=3)
                     | st.fixed_dictionaries({"from": st.integers(-1, 3) | scalars, "to": st.integers(-1, 4) | scalars})
                     | st.dictionaries(st.sampled_from(["from", "to", "step", "by"]), st.integers(-2, 4), max_size=3)
                     | scalars),
    "trials": mostly(st.integers(1, 2), st.integers(-1, 3) | scalars | st.just(10**9)),
    "seed": mostly(st.integers(0, 10**6), st.integers(-1, 0) | scalars),
    "steps": mostly(st.integers(1, 50), st.integers(-1, 50) | scalars),
    "set": mostly(st.fixed_dictionaries({}, optional={"points": st.integers(1, 5000), "altitude": st.floats(2, 8),
                                                      "planner_options": st.fixed_dictionaries(
                                                          {}, optional={"u_max": st.floats(0.5, 5)})}),
                  st.dictionaries(st.sampled_from(list(MISSION_FIELDS)) | st.text(max_size=5), field_values,
                                  max_size=3) | scalars),
    "override": st.lists(st.fixed_dictionaries({"where": st.dictionaries(
        st.sampled_from(["planner", "city", "agents", "trial", "nope"]), field_values, max_size=2),
        "set": st.dictionaries(st.sampled_from(["points", "steps", "planner_options", "agents"]), field_values,
                               max_size=2)}) | json_values, max_size=2) | scalars,
    "axis": st.fixed_dictionaries({"field": st.sampled_from(["planner_options.K", "points", "agents", "nope",
                                                             "planner_options"]) | scalars,
                                   "values": st.lists(st.integers(-1, 20) | scalars, max_size=3) | scalars}) | scalars,
}


@st.composite
def experiments(draw):
    data = {}
    for key, values in experiment_values.items():
        # the required keys are usually there, so that the deeper checks are reached
        if chance(draw, 19 if key in ("cities", "planners", "agents") else 4, 20):
            data[key] = draw(values)
    if chance(draw, 1, 50):
        data[draw(st.text(max_size=5))] = draw(scalars)
    return data


@SETTINGS
@given(experiments())
def test_a_random_experiment_is_a_grid_of_valid_runs_or_a_config_error(experiment_dir, data):
    from eval.experiments.spec import build_experiment

    experiment = outcome(build_experiment, data, base_dir=experiment_dir)
    if experiment is not None:
        assert experiment.runs and all(r.config.validate() is r.config for r in experiment.runs)
        assert len({r.run_id for r in experiment.runs}) == len(experiment.runs)


GAINS_SECTIONS = {"position": ["xy_p", "z_p", "xy_acc"], "velocity": ["xy_vel_p", "z_vel_i"],
                  "attitude": ["roll_p", "yaw_weight"], "rates": ["outer_hz"], "wings": ["span"]}


@SETTINGS
@given(st.dictionaries(st.sampled_from(sorted(GAINS_SECTIONS)) | st.text(max_size=5),
                       st.dictionaries(st.sampled_from(sorted({k for v in GAINS_SECTIONS.values() for k in v}))
                                       | st.text(max_size=5), mostly(st.floats(0.1, 20), loose_number),
                                       max_size=3) | scalars, max_size=3))
def test_random_gains_sections_are_valid_gains_or_a_config_error(sections):
    from controllers.gains import ControllerGains

    gains = outcome(ControllerGains.from_sections, sections)
    if gains is not None:
        assert gains.validate() is gains


PLANNER_OPTIONS = ["K", "overlap", "u_max", "influence", "separation", "altitude", "no_such", "lane_spacing",
                   "bias", "horizon"]


@SETTINGS
@given(st.sampled_from(["ergodic", "biased-ergodic", "avoiding-ergodic", "lawnmower", "voronoi", "rectangular",
                        "nope", ""]),
       st.dictionaries(st.sampled_from(PLANNER_OPTIONS),
                       mostly(st.integers(1, 20) | st.floats(0.05, 5), loose_number | st.text(max_size=4)),
                       max_size=2))
def test_random_planner_options_build_a_planner_or_a_config_error(name, options):
    from planners import planner_config

    config = outcome(planner_config, name, **options)
    if config is not None:
        assert config.validate() is config


@SETTINGS
@given(st.lists(mostly(st.builds("{}={}".format, st.sampled_from(["K", " overlap ", "u_max"]),
                                  st.sampled_from(["3", "0.2", "true", "[1, 2]", "x", ""])), st.text(max_size=12)),
                max_size=4))
def test_any_planner_option_strings_parse_or_are_a_config_error(pairs):
    from eval.mission import parse_planner_options

    parsed = outcome(parse_planner_options, pairs)
    assert parsed is None or all(isinstance(k, str) and k for k, _ in parsed)
