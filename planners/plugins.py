"""Planners from outside the project: by import path or by an installed package.

A planner name is one of three things, everywhere a name is accepted (`urbansim run`,
experiment files, the dm_env coverage task, `make_planner`):

* a built-in name (`planner_names()`);
* `package.module:Attribute`, importable from the user's environment;
* a name an installed package registers in the `urbansim.planners` entry-point group,
  so `pip install my-planner` is enough (`[project.entry-points."urbansim.planners"]`
  `my-planner = "my_planner:MyPlanner"` in its pyproject).

The attribute is a `PlannerEntry` (full control), or a class (or factory) that takes the
planner's validated config and returns a *core*: an object with
`reset(spec, start_positions, rng)` and `plan(t, positions, velocities) -> Targets`, the
`urbansim.protocols.Planner` contract. Its options are the fields of its `Config`
attribute (a frozen `PlannerConfig` subclass declared with `param`), or `PlannerConfig`'s
own. The config's base class asks for the layers the built-ins use:

* `FlyoverConfig`: flyOverBuildings over tall buildings (as five of the paper's six);
* `AvoidanceConfig`: the avoidance guard that keeps drones at the sensing altitude and off
  every tall footprint (as avoiding-ergodic);
* `PlannerConfig`: neither; the map bounds and, unless switched off, the separation layer
  come with every planner.

An outside core's targets are checked every tick: shapes, dtypes and finite values. A
broken contract, or an exception from the core, stops the mission with a
`PlannerContractError` (a `ConfigError`: one line naming the planner, exit code 2).
"""

from __future__ import annotations

import importlib
import inspect
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any, Callable

import numpy as np

from dataclasses import fields

from planners.base import (MISSION_QUANTITIES, PLANNERS, AvoidanceConfig, FlyoverConfig, LayeredPlanner, PlannerConfig,
                           PlannerEntry, standard_layers)
from urbansim.errors import ConfigError
from urbansim.protocols import Targets
from urbansim.spec import MissionSpec

ENTRY_POINT_GROUP = "urbansim.planners"


class PlannerContractError(ConfigError):
    """An outside planner broke the `Planner` contract (bad targets, or it raised)."""

    def __init__(self, planner: str, message: str) -> None:
        super().__init__("planner", f"{planner!r} {message}")


def planner_config(name: str, **overrides: Any) -> PlannerConfig:
    """The validated config of planner `name` (any of the three kinds) with `overrides` applied.

    A mission quantity given as a planner option (say `altitude`) is refused, naming the
    one place that sets it: a planner that flew at another altitude than the camera
    observes from would make a mission that disagrees with itself.
    """
    entry = resolve(name)
    known = {f.name for f in fields(entry.config_type)}
    for key in overrides:
        if key in MISSION_QUANTITIES:
            raise ConfigError(f"planner option {key}", f"is shared by the whole mission and set by "
                                                       f"{MISSION_QUANTITIES[key]}, not by planner {name!r}")
        if key not in known:
            raise ConfigError(key, f"unknown option of planner {name!r}; allowed: {sorted(known)}")
    return entry.config_type(**overrides).validate()


def make_planner(name: str, **overrides: Any) -> LayeredPlanner:
    """The full pipeline of planner `name`: core method + separation + obstacle layer.

    Everything the mission shares comes from the `MissionSpec` passed to `reset`.
    """
    return resolve(name).build(planner_config(name, **overrides))


def installed_planners() -> dict[str, Any]:
    """Entry points of the `urbansim.planners` group, by name."""
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def known_names() -> list[str]:
    """Built-in names, then installed ones."""
    return [*PLANNERS.names(), *sorted(n for n in installed_planners() if n not in PLANNERS)]


def resolve(name: str) -> PlannerEntry:
    """The registry entry behind a planner name (built-in, `module:Attribute` or installed)."""
    if not isinstance(name, str) or not name.strip():
        raise ConfigError("planner", f"must be a planner name, got {name!r}")
    installed = installed_planners()
    if name in PLANNERS:
        if name in installed:
            dist = getattr(installed[name], "dist", None)
            source = f"package {dist.name!r}" if dist is not None else installed[name].value
            raise ConfigError("planner", f"{name!r} is a built-in planner and also registered by {source}; "
                                         f"uninstall that package or register it under another name")
        return PLANNERS.get(name)
    if ":" in name:
        module_name, _, attribute = name.partition(":")
        try:
            module = importlib.import_module(module_name)
        except Exception as exc:  # the user's module: any import error is theirs to fix
            raise ConfigError("planner", f"{name!r}: module {module_name!r} does not import "
                                         f"({type(exc).__name__}: {exc})") from None
        try:
            target = getattr(module, attribute)
        except AttributeError:
            raise ConfigError("planner", f"{name!r}: module {module_name!r} has no attribute {attribute!r}") from None
        return outside_entry(name, target)
    if name in installed:
        try:
            target = installed[name].load()
        except Exception as exc:
            raise ConfigError("planner", f"{name!r}: entry point {installed[name].value!r} does not load "
                                         f"({type(exc).__name__}: {exc})") from None
        return outside_entry(name, target)
    raise ConfigError("planner", f"unknown planner {name!r}; choose one of: {', '.join(known_names())}, "
                                 f"or give package.module:ClassOrFactory")


def outside_entry(name: str, target: Any) -> PlannerEntry:
    """A `PlannerEntry` for an outside planner's class or factory (or the entry itself)."""
    if isinstance(target, PlannerEntry):
        return target
    if not callable(target):
        raise ConfigError("planner", f"{name!r} is a {type(target).__name__}, not a planner class or factory")
    config_type = getattr(target, "Config", PlannerConfig)
    if not (isinstance(config_type, type) and issubclass(config_type, PlannerConfig)):
        raise ConfigError("planner", f"{name!r}: its Config must be a PlannerConfig subclass (planners.base), "
                                     f"got {config_type!r}")
    if inspect.isclass(target):
        for method, arity in (("reset", 3), ("plan", 3)):
            fn = getattr(target, method, None)
            if not callable(fn) or _positional(fn) < arity + 1:  # + self
                raise ConfigError("planner", f"{name!r} does not implement the Planner protocol: it needs "
                                             f"{method}({'spec, start_positions, rng' if method == 'reset' else 't, positions, velocities'})")
    return PlannerEntry(config_type, _builder(name, target), (inspect.getdoc(target) or name).splitlines()[0])


def _positional(fn: Callable[..., Any]) -> int:
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return 99
    if any(p.kind is p.VAR_POSITIONAL for p in params):
        return 99
    return sum(p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) for p in params)


def _builder(name: str, factory: Callable[[Any], Any]) -> Callable[[PlannerConfig], LayeredPlanner]:
    def build(config: PlannerConfig) -> LayeredPlanner:
        try:
            core = factory(config)
        except ConfigError:
            raise
        except Exception as exc:
            raise PlannerContractError(name, f"could not be built: {type(exc).__name__}: {exc}") from None
        checked = CheckedCore(name, core, config)
        if isinstance(config, AvoidanceConfig):
            from planners.ergodic import AvoidanceGuard

            return LayeredPlanner(name, config, checked,
                                  standard_layers(config, AvoidanceGuard(config), separation_first=True))
        if isinstance(config, FlyoverConfig):
            from planners.flyover import FlyOver

            return LayeredPlanner(name, config, checked,
                                  standard_layers(config, FlyOver(config) if config.flyover else None))
        return LayeredPlanner(name, config, checked, standard_layers(config, None))
    return build


@dataclass
class CheckedCore:
    """An outside core behind the checks the layers rely on: every field of `Targets` filled,
    shapes and dtypes right, values finite; anything else is a `PlannerContractError`."""

    name: str
    core: Any
    config: PlannerConfig

    def reset(self, spec: MissionSpec, start_positions: np.ndarray, rng: np.random.Generator) -> None:
        self.n = len(start_positions)
        try:
            self.core.reset(spec, start_positions, rng)
        except ConfigError:
            raise
        except Exception as exc:
            raise PlannerContractError(self.name, f"raised in reset(): {type(exc).__name__}: {exc}") from None

    def plan(self, t: float, positions: np.ndarray, velocities: np.ndarray) -> Targets:
        try:
            targets = self.core.plan(t, positions.copy(), velocities.copy())
        except ConfigError:
            raise
        except Exception as exc:
            raise PlannerContractError(self.name, f"raised in plan(t={t:g}): {type(exc).__name__}: {exc}") from None
        return complete_targets(self.name, targets, self.n, self.config.yaw)


def complete_targets(name: str, targets: Any, n: int, yaw: float) -> Targets:
    """`targets` checked against the contract for n drones, with its optional fields filled."""
    if not isinstance(targets, Targets):
        raise PlannerContractError(name, f"plan() must return urbansim.protocols.Targets, got {type(targets).__name__}")

    def field(value: Any, shape: tuple[int, ...], label: str, default: Any = None, dtype: type = float) -> np.ndarray:
        if value is None:
            if default is None:   # a field the contract requires
                raise PlannerContractError(name, f"returned no targets.{label}; the contract is {shape}")
            return np.full(shape, default, dtype=dtype)
        a = np.asarray(value)
        if a.shape != shape:
            raise PlannerContractError(name, f"returned targets.{label} of shape {a.shape}; the contract is {shape}")
        if dtype is bool:
            if a.dtype != np.bool_:
                raise PlannerContractError(name, f"returned targets.{label} of dtype {a.dtype}; the contract is bool")
            return a.copy()
        if not np.issubdtype(a.dtype, np.number) or not np.isfinite(a).all():
            raise PlannerContractError(name, f"returned a non-finite or non-numeric targets.{label}; "
                                             f"the contract is finite {dtype.__name__}s in SI units")
        return np.array(a, dtype=float)

    return Targets(position=field(targets.position, (n, 3), "position"),
                   velocity=field(targets.velocity, (n, 3), "velocity", 0.0),
                   acceleration=None if targets.acceleration is None else
                   field(targets.acceleration, (n, 3), "acceleration"),
                   yaw=field(targets.yaw, (n,), "yaw", yaw),
                   observing=field(targets.observing, (n,), "observing", True, bool))
