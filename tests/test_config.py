"""The one way a config field is declared: checks, messages, description and round trips."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers import ControllerGains
from eval.mission import MissionConfig
from planners import planner_config, planner_names
from urbansim.config import Config, allowed_text, check_value, param
from urbansim.errors import ConfigError
from urbansim.spec import FlightLimits, SensingSpec
from urbansim.world import WorldConfig


@dataclass(frozen=True)
class Sample(Config):
    count: int = param(3, low=1, high=10, doc="how many")
    length: float = param(2.0, "m", low=0.0, low_open=True, doc="how long")
    mode: str = param("a", choices=("a", "b"), doc="which")
    on: bool = param(True, doc="whether")
    path: str | None = param(None, optional=True, kind="str", doc="where")


@pytest.mark.parametrize("field, value, allowed", [
    ("count", 0, "a whole number in [1, 10]"), ("count", 11, "a whole number in [1, 10]"),
    ("count", 2.0, "a whole number"), ("count", True, "a whole number"),
    ("length", 0.0, "a finite number in (0, inf) m"), ("length", math.inf, "a finite number"),
    ("length", math.nan, "a finite number"), ("length", "2", "a finite number"),
    ("mode", "c", "one of a, b"), ("on", 1, "true or false"), ("path", 3, "a text or none"),
])
def test_each_bad_value_names_the_field_the_value_and_what_is_allowed(field, value, allowed):
    with pytest.raises(ConfigError) as err:
        Sample(**{field: value}).validate()
    assert err.value.field == field
    assert allowed in err.value.detail and repr(value) in err.value.detail


def test_good_values_pass_and_integers_serve_floats():
    assert Sample(count=10, length=3, mode="b", on=False, path="x").validate().length == 3
    assert check_value("length", 3, dict(Sample.__dataclass_fields__["length"].metadata)) == 3.0


def test_describe_and_round_trip():
    rows = {r.name: r for r in Sample.describe()}
    assert rows["length"].unit == "m" and rows["length"].default == 2.0 and rows["length"].doc == "how long"
    assert rows["count"].allowed == "a whole number in [1, 10]"
    sample = Sample(count=4, path="p")
    assert Sample.from_dict(sample.to_dict()) == sample
    with pytest.raises(ConfigError) as err:
        Sample.from_dict({"count": 4, "colour": "red"}, where="sample")
    assert err.value.field == "sample" and "colour" in err.value.detail
    with pytest.raises(ConfigError):
        Sample.from_dict(["count", 4])
    with pytest.raises(ConfigError) as err:
        Sample().replace(count=0)
    assert err.value.field == "count"


def test_every_config_of_the_project_is_declared_the_one_way():
    configs = [MissionConfig, WorldConfig, SensingSpec, FlightLimits, ControllerGains,
               *(type(planner_config(name)) for name in planner_names())]
    for config in configs:
        assert issubclass(config, Config), config
        for row in config.describe():
            assert row.doc, f"{config.__name__}.{row.name} has no meaning"
        config().validate()  # the defaults are valid


def test_gains_fields_are_named_by_section():
    with pytest.raises(ConfigError) as err:
        ControllerGains(xy_p=-1.0).validate()
    assert err.value.field == "position.xy_p" and "(0, inf) 1/s" in err.value.detail


def test_allowed_text_reads_like_the_range():
    assert allowed_text({"kind": "float", "low": 0.0, "high": 1.0, "high_open": True, "unit": "-"}) == \
        "a finite number in [0, 1)"


scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
                    st.text(max_size=8), st.lists(st.integers(), max_size=3))
keys = st.sampled_from([r.name for r in MissionConfig.describe()] + ["unknown", "tick_length"])


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.dictionaries(keys, scalars, max_size=6))
def test_random_mission_files_are_a_valid_config_or_one_clean_error(data):
    try:
        config = MissionConfig.from_dict(data)
    except ConfigError as exc:
        assert exc.field and exc.detail
    else:
        assert config.validate() == config
