"""Outside planners in process: name resolution, the entry built for a class or factory,
the layers it gets, and the per-tick contract check, each message word for word where a
user reads it (tests/test_plugins.py drives the same paths through the command line)."""

from __future__ import annotations

import sys
import types
from dataclasses import dataclass

import numpy as np
import pytest

from planners.base import (PLANNERS, AvoidanceConfig, FlyoverConfig, LayeredPlanner, MapBounds, PlannerConfig,
                           PlannerEntry)
from planners.ergodic import AvoidanceGuard
from planners.flyover import FlyOver
from planners.plugins import (ENTRY_POINT_GROUP, CheckedCore, PlannerContractError, _positional, complete_targets,
                              installed_planners, known_names, make_planner, outside_entry, planner_config, resolve)
from planners.separation import Separation
from urbansim.errors import ConfigError
from urbansim.protocols import Targets


class _Core:
    """A core holding every drone where it started."""

    def __init__(self, config):
        self.config = config

    def reset(self, spec, start_positions, rng):
        self.start = np.asarray(start_positions, dtype=float).copy()

    def plan(self, t, positions, velocities):
        return Targets(position=self.start.copy())


def _register(tmp_path, monkeypatch, lines: str, dist: str = "outside-0.1") -> None:
    """An installed distribution whose entry points are `lines` (ini text)."""
    info = tmp_path / f"{dist}.dist-info"
    info.mkdir()
    name, _, version = dist.partition("-")
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    (info / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\n{lines}")
    monkeypatch.syspath_prepend(str(tmp_path))


@pytest.fixture
def module(monkeypatch):
    """An importable module `outside_planners_fixture`, filled by each test."""
    mod = types.ModuleType("outside_planners_fixture")
    monkeypatch.setitem(sys.modules, mod.__name__, mod)
    return mod


def _refusal(name: str) -> ConfigError:
    with pytest.raises(ConfigError) as err:
        resolve(name)
    assert err.value.field == "planner"
    return err.value


# -- names ----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", [None, 3, "", "   "])
def test_a_name_that_is_no_string_or_blank_is_refused(name):
    assert _refusal(name).detail == f"must be a planner name, got {name!r}"


def test_a_built_in_name_resolves_to_its_registry_entry():
    for name in PLANNERS.names():
        assert resolve(name) is PLANNERS.get(name)


def test_installed_names_come_after_the_built_ins_sorted_and_resolve(tmp_path, monkeypatch, module):
    module.Zeta = _Core
    module.Alpha = _Core
    _register(tmp_path, monkeypatch, "zeta-outside = outside_planners_fixture:Zeta\n"
                                     "alpha-outside = outside_planners_fixture:Alpha\n")
    assert set(installed_planners()) >= {"zeta-outside", "alpha-outside"}
    names = known_names()
    assert names[:len(PLANNERS.names())] == PLANNERS.names()
    tail = names[len(PLANNERS.names()):]
    assert tail == sorted(tail) and {"alpha-outside", "zeta-outside"} <= set(tail)
    entry = resolve("alpha-outside")
    assert entry.config_type is PlannerConfig and entry.summary == "A core holding every drone where it started."


def test_an_installed_built_in_name_is_listed_once_and_refused_naming_the_package(tmp_path, monkeypatch):
    _register(tmp_path, monkeypatch, "lawnmower = bad_planners:Hold\n", dist="shadow-0.2")
    assert known_names().count("lawnmower") == 1
    detail = _refusal("lawnmower").detail
    assert detail == ("'lawnmower' is a built-in planner and also registered by package 'shadow'; "
                      "uninstall that package or register it under another name")


def test_an_installed_entry_point_that_does_not_load_is_named(tmp_path, monkeypatch):
    _register(tmp_path, monkeypatch, "broken-outside = no_such_module_here:Planner\n")
    detail = _refusal("broken-outside").detail
    assert detail.startswith("'broken-outside': entry point 'no_such_module_here:Planner' does not load "
                             "(ModuleNotFoundError: ")


def test_an_import_path_that_does_not_import_names_the_module_and_the_error():
    detail = _refusal("no_such_module_here:Planner").detail
    assert detail == ("'no_such_module_here:Planner': module 'no_such_module_here' does not import "
                      "(ModuleNotFoundError: No module named 'no_such_module_here')")


def test_an_import_path_without_the_attribute_names_both(module):
    detail = _refusal("outside_planners_fixture:Gone").detail
    assert detail == "'outside_planners_fixture:Gone': module 'outside_planners_fixture' has no attribute 'Gone'"


def test_an_unknown_name_lists_every_known_one():
    detail = _refusal("spiral").detail
    assert detail == (f"unknown planner 'spiral'; choose one of: {', '.join(known_names())}, "
                      f"or give package.module:ClassOrFactory")


def test_an_import_path_resolves_to_an_entry_of_its_class(module):
    @dataclass(frozen=True)
    class Options(FlyoverConfig):
        pass

    class Planner(_Core):
        """Holds still.

        More words."""
        Config = Options

    module.Planner = Planner
    entry = resolve("outside_planners_fixture:Planner")
    assert entry.config_type is Options and entry.summary == "Holds still."


# -- the entry of a class or factory ---------------------------------------------------------
def test_an_entry_is_passed_through_as_it_is():
    entry = PLANNERS.get("voronoi")
    assert outside_entry("x", entry) is entry


@pytest.mark.parametrize("target, kind", [(42, "int"), ("planner", "str"), (None, "NoneType")])
def test_something_not_callable_is_refused_naming_its_type(target, kind):
    with pytest.raises(ConfigError) as err:
        outside_entry("x:y", target)
    assert err.value.field == "planner"
    assert err.value.detail == f"'x:y' is a {kind}, not a planner class or factory"


@pytest.mark.parametrize("config", [dict, 3, PlannerConfig()])
def test_a_config_that_is_no_planner_config_class_is_refused(config):
    class Planner(_Core):
        Config = config

    with pytest.raises(ConfigError) as err:
        outside_entry("x:y", Planner)
    assert err.value.detail == (f"'x:y': its Config must be a PlannerConfig subclass (planners.base), "
                                f"got {config!r}")


def _without(method: str, replacement) -> type:
    attrs = {"reset": _Core.reset, "plan": _Core.plan, "__init__": _Core.__init__}
    if replacement is None:
        del attrs[method]
    else:
        attrs[method] = replacement
    return type("Partial", (), attrs)


@pytest.mark.parametrize("method, replacement, signature", [
    ("reset", None, "reset(spec, start_positions, rng)"),
    ("reset", lambda self, spec, start_positions: None, "reset(spec, start_positions, rng)"),
    ("reset", 5, "reset(spec, start_positions, rng)"),
    ("plan", None, "plan(t, positions, velocities)"),
    ("plan", lambda self, t, positions: None, "plan(t, positions, velocities)"),
    ("plan", lambda self, *, t, positions, velocities: None, "plan(t, positions, velocities)"),
])
def test_a_class_short_of_the_protocol_is_refused_naming_the_method(method, replacement, signature):
    with pytest.raises(ConfigError) as err:
        outside_entry("x:y", _without(method, replacement))
    assert err.value.detail == f"'x:y' does not implement the Planner protocol: it needs {signature}"


@pytest.mark.parametrize("replacement", [
    lambda self, a, b, c: None,               # exactly the arity
    lambda self, a, b, c, d=None: None,       # more, with a default
    lambda *args: None,                       # any number
    lambda self, a, /, b, c: None,            # positional-only counts
])
def test_a_class_whose_methods_take_the_arguments_is_accepted(replacement):
    for method in ("reset", "plan"):
        entry = outside_entry("x:y", _without(method, replacement))
        assert entry.config_type is PlannerConfig and entry.summary == "x:y"


def test_argument_counts_read_from_signatures():
    assert _positional(lambda a, b, *, c: None) == 2
    assert _positional(lambda a, /, b, c=1, **kw: None) == 3
    assert _positional(lambda a, *rest: None) == 99
    assert _positional(dict.fromkeys) == 2
    # an object with no signature to read is given the benefit of the doubt
    assert _positional(type("NoSignature", (), {"__signature__": 5})()) == 99


def test_a_factory_function_is_accepted_without_a_protocol_check():
    def factory(config):
        """Builds the still core."""
        return _Core(config)

    entry = outside_entry("x:factory", factory)
    assert entry.config_type is PlannerConfig and entry.summary == "Builds the still core."


# -- what an entry builds ------------------------------------------------------------------
def _built(config_type: type, **options) -> LayeredPlanner:
    class Planner(_Core):
        Config = config_type

    return outside_entry("x:y", Planner).build(config_type(**options))


def _kinds(planner: LayeredPlanner) -> list[type]:
    return [type(layer) for layer in planner.layers]


def test_an_outside_planner_gets_the_layers_its_config_asks_for():
    plain = _built(PlannerConfig)
    assert _kinds(plain) == [MapBounds, Separation, MapBounds]
    assert plain.name == "x:y" and isinstance(plain.core, CheckedCore) and plain.core.name == "x:y"
    flyover = _built(FlyoverConfig)
    assert _kinds(flyover) == [MapBounds, FlyOver, Separation, MapBounds]
    assert flyover.layer(Separation).keep_out is flyover.layer(FlyOver)
    assert _kinds(_built(FlyoverConfig, flyover=False)) == [MapBounds, Separation, MapBounds]
    avoiding = _built(AvoidanceConfig)
    assert _kinds(avoiding) == [MapBounds, Separation, MapBounds, AvoidanceGuard, MapBounds]
    assert _kinds(_built(AvoidanceConfig, separation=False)) == [MapBounds, AvoidanceGuard, MapBounds]


def test_a_factory_that_raises_is_a_contract_error_and_a_config_error_passes_as_it_is():
    def broken(config):
        raise KeyError("map")

    with pytest.raises(PlannerContractError) as err:
        outside_entry("x:broken", broken).build(PlannerConfig())
    assert err.value.field == "planner" and err.value.detail == "'x:broken' could not be built: KeyError: 'map'"

    refusal = ConfigError("speed", "must be > 0")

    def refusing(config):
        raise refusal

    with pytest.raises(ConfigError) as err:
        outside_entry("x:refusing", refusing).build(PlannerConfig())
    assert err.value is refusal


# -- options -------------------------------------------------------------------------------
def test_options_reach_the_config_and_are_validated():
    config = planner_config("rectangular", yaw=0.5, separation_radius=4.0)
    assert config.yaw == 0.5 and config.separation_radius == 4.0
    assert make_planner("rectangular", yaw=0.5).config.yaw == 0.5
    with pytest.raises(ConfigError) as err:
        planner_config("rectangular", yaw=4.0)
    assert err.value.field == "yaw"


def test_a_mission_quantity_given_as_an_option_names_where_it_is_set():
    with pytest.raises(ConfigError) as err:
        planner_config("voronoi", altitude=12.0)
    assert err.value.field == "planner option altitude"
    assert err.value.detail == ("is shared by the whole mission and set by MissionConfig.altitude (--altitude), "
                                "not by planner 'voronoi'")


def test_an_unknown_option_lists_the_allowed_ones():
    with pytest.raises(ConfigError) as err:
        planner_config("rectangular", speed=3.0)
    known = sorted(PLANNERS.get("rectangular").config_type.__dataclass_fields__)
    assert err.value.field == "speed" and "free_space_targets" in known
    assert err.value.detail == f"unknown option of planner 'rectangular'; allowed: {known}"


# -- the contract every tick ---------------------------------------------------------------
N = 3


def _targets(**fields) -> Targets:
    return Targets(**{"position": np.zeros((N, 3)), **fields})


def test_missing_fields_are_filled_with_their_defaults():
    out = complete_targets("p", Targets(position=np.arange(9).reshape(N, 3)), N, yaw=0.25)
    assert out.position.dtype == float and np.array_equal(out.position, np.arange(9).reshape(N, 3))
    assert np.array_equal(out.velocity, np.zeros((N, 3))) and out.velocity.dtype == float
    assert out.acceleration is None and out.mode is None
    assert np.array_equal(out.yaw, np.full(N, 0.25))
    assert out.observing.dtype == np.bool_ and out.observing.all() and out.observing.shape == (N,)


def test_given_fields_are_kept_and_copied():
    given = _targets(velocity=np.ones((N, 3)), acceleration=np.full((N, 3), 2), yaw=np.array([0.1, 0.2, 0.3]),
                     observing=np.array([True, False, True]))
    out = complete_targets("p", given, N, yaw=0.0)
    for name in ("position", "velocity", "acceleration", "yaw", "observing"):
        mine, theirs = getattr(out, name), getattr(given, name)
        assert np.array_equal(mine, theirs) and not np.shares_memory(mine, theirs), name
    assert out.acceleration.dtype == float


@pytest.mark.parametrize("field, value, shape", [
    ("position", np.zeros((N, 2)), (N, 3)), ("position", np.zeros(N * 3), (N, 3)),
    ("velocity", np.zeros((N + 1, 3)), (N, 3)), ("acceleration", np.zeros((N, 4)), (N, 3)),
    ("yaw", np.zeros((N, 1)), (N,)), ("observing", np.ones(N - 1, dtype=bool), (N,)),
])
def test_a_field_of_the_wrong_shape_is_named_with_both_shapes(field, value, shape):
    with pytest.raises(PlannerContractError) as err:
        complete_targets("p", _targets(**{field: value}), N, 0.0)
    assert err.value.detail == f"'p' returned targets.{field} of shape {value.shape}; the contract is {shape}"


@pytest.mark.parametrize("value", [np.ones(N), np.ones(N, dtype=int), np.array(["yes"] * N)])
def test_observing_must_be_booleans(value):
    with pytest.raises(PlannerContractError) as err:
        complete_targets("p", _targets(observing=value), N, 0.0)
    assert err.value.detail == f"'p' returned targets.observing of dtype {value.dtype}; the contract is bool"


@pytest.mark.parametrize("field, bad", [("position", np.nan), ("velocity", np.inf), ("acceleration", -np.inf),
                                        ("yaw", np.nan), ("position", "a")])
def test_non_finite_or_non_numeric_values_are_refused(field, bad):
    shape = (N,) if field == "yaw" else (N, 3)
    value = np.zeros(shape, dtype=object if isinstance(bad, str) else float)
    value.flat[-1] = bad
    if isinstance(bad, str):
        value = value.astype(str)
    with pytest.raises(PlannerContractError) as err:
        complete_targets("p", _targets(**{field: value}), N, 0.0)
    assert err.value.detail == (f"'p' returned a non-finite or non-numeric targets.{field}; "
                                f"the contract is finite floats in SI units")


def test_targets_without_positions_are_refused():
    with pytest.raises(PlannerContractError) as err:
        complete_targets("p", Targets(position=None), N, 0.0)
    assert err.value.detail == f"'p' returned no targets.position; the contract is {(N, 3)}"


@pytest.mark.parametrize("returned", [None, {"position": np.zeros((N, 3))}, np.zeros((N, 3))])
def test_plan_must_return_targets(returned):
    with pytest.raises(PlannerContractError) as err:
        complete_targets("p", returned, N, 0.0)
    assert err.value.detail == f"'p' plan() must return urbansim.protocols.Targets, got {type(returned).__name__}"


class _Faulty(_Core):
    def __init__(self, config, fail_in: str, error: Exception):
        super().__init__(config)
        self.fail_in = fail_in
        self.error = error

    def reset(self, spec, start_positions, rng):
        if self.fail_in == "reset":
            raise self.error
        super().reset(spec, start_positions, rng)

    def plan(self, t, positions, velocities):
        if self.fail_in == "plan":
            raise self.error
        positions[:] = 99.0     # a core scribbling on what it was handed
        velocities[:] = 99.0
        return super().plan(t, positions, velocities)


def test_a_checked_core_copies_its_inputs_and_fills_the_targets():
    config = PlannerConfig(yaw=-0.5)
    checked = CheckedCore("p", _Faulty(config, "", RuntimeError()), config)
    starts = np.arange(6.0).reshape(2, 3)
    checked.reset(None, starts, np.random.default_rng(0))
    assert checked.n == 2
    positions, velocities = starts.copy(), np.ones((2, 3))
    out = checked.plan(0.5, positions, velocities)
    assert np.array_equal(positions, starts) and np.array_equal(velocities, np.ones((2, 3)))
    assert np.array_equal(out.position, starts) and np.array_equal(out.yaw, [-0.5, -0.5])


@pytest.mark.parametrize("fail_in, words", [("reset", "raised in reset(): KeyError: 'grid'"),
                                            ("plan", "raised in plan(t=0.75): KeyError: 'grid'")])
def test_a_core_that_raises_is_a_contract_error_naming_where(fail_in, words):
    checked = CheckedCore("p", _Faulty(PlannerConfig(), fail_in, KeyError("grid")), PlannerConfig())
    with pytest.raises(PlannerContractError) as err:
        checked.reset(None, np.zeros((2, 3)), np.random.default_rng(0))
        checked.plan(0.75, np.zeros((2, 3)), np.zeros((2, 3)))
    assert err.value.field == "planner" and err.value.detail == f"'p' {words}"


@pytest.mark.parametrize("fail_in", ["reset", "plan"])
def test_a_config_error_from_the_core_passes_as_it_is(fail_in):
    refusal = ConfigError("grid", "too fine")
    checked = CheckedCore("p", _Faulty(PlannerConfig(), fail_in, refusal), PlannerConfig())
    with pytest.raises(ConfigError) as err:
        checked.reset(None, np.zeros((2, 3)), np.random.default_rng(0))
        checked.plan(0.0, np.zeros((2, 3)), np.zeros((2, 3)))
    assert err.value is refusal
