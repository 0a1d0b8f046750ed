"""The planner registry, config plumbing, the layered pipeline and shared geometry kernels.

A registered planner is a `PlannerEntry`: a frozen config dataclass (every field with a
documented default, unit and range) and a `build(config)` that returns the *whole*
pipeline the paper flies for that method:

    core method -> map bounds -> separation layer -> obstacle layer -> map bounds

where the obstacle layer is `flyOverBuildings` (planners/flyover.py) for every method but
avoiding-ergodic, whose avoidance guard keeps it at the sensing altitude instead. The
simulation loop sees only the `urbansim.protocols.Planner` contract.

Every layer works on whole-team arrays (n, ...); the per-tick work of the layers and of
the ergodic cores is in numba kernels, because numpy's per-call overhead on (n, 3) arrays
would cost more than the arithmetic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np

from planners.separation import Separation
from urbansim.bounds import keep_targets_in_box, map_box
from urbansim.config import Config, param, require
from urbansim.errors import ConfigError
from urbansim.protocols import Planner, Targets
from urbansim.registry import Registry
from urbansim.spec import MissionSpec

#: quantities every part of a mission shares: they come from the mission spec, never from
#: a planner option (urbansim.spec.MissionSpec is their one owner)
MISSION_QUANTITIES = {
    "altitude": "MissionConfig.altitude (--altitude)", "band": "MissionConfig.band (--band)",
    "max_tilt_deg": "MissionConfig.max_tilt_deg (--max-tilt-deg)", "fov_deg": "MissionConfig.fov_deg (--fov-deg)",
    "tick": "MissionConfig.tick (--tick)", "timestep": "MissionConfig.timestep (--timestep)",
    "clearance": "MissionConfig.clearance (--clearance)",
    "u_max": "the controller's gains (--gains: limits.u_max)",
    "climb_rate": "the controller's gains (--gains: limits.climb_rate)",
    "descent_rate": "the controller's gains (--gains: limits.descent_rate)",
    "brake_accel": "the controller's gains (--gains: position.xy_acc)",
}


@dataclass(frozen=True)
class PlannerConfig(Config):
    """Options every planner has. What the whole mission shares (altitude, tick, camera,
    limits) is not here: planners read it from the `MissionSpec` they are reset with."""

    yaw: float = param(0.0, "rad", low=-math.pi, high=math.pi, doc="heading every drone holds")
    separation: bool = param(True, doc="drone-drone separation layer on (planners/separation.py)")
    separation_radius: float = param(3.0, "m", low=0.0, low_open=True, high=20.0,
                                     doc="pairs closer than this (or about to be) are pushed apart "
                                         "(at least 3 vehicle half-widths)")

    def check_spec(self, spec: MissionSpec) -> None:
        """Rules between these options and the mission's shared quantities; subclasses extend."""
        require(self.separation_radius >= 3.0 * spec.half_width, "separation_radius",
                f"must be >= 3 vehicle half-widths ({3.0 * spec.half_width:g} m for the vehicle in "
                f"{Path(spec.vehicle_xml).name}), got {self.separation_radius:g}")


@dataclass(frozen=True)
class FlyoverConfig(PlannerConfig):
    """Options of the planners that cross buildings with flyOverBuildings."""

    flyover: bool = param(True, doc="flyOverBuildings layer on; off only for planar (kinematic) studies")
    flyover_margin: float = param(1.0, "m", low=0.0, low_open=True, high=10.0,
                                  doc="keep-out around a tall footprint below roof + clearance "
                                      "(body centre to wall; at least the vehicle's half-diagonal)")
    climb_lead: float = param(2.0, "m", low=0.5, high=50.0,
                              doc="longest step a target is placed ahead of its drone; a target "
                                  "inside a keep-out already asks for roof + clearance")

    def check_spec(self, spec: MissionSpec) -> None:
        super().check_spec(spec)
        require(self.flyover_margin >= spec.half_diagonal, "flyover_margin",
                f"must be >= the vehicle's half-diagonal {spec.half_diagonal:.3g} m (body centre to "
                f"corner, {Path(spec.vehicle_xml).name}), got {self.flyover_margin:g}")


@dataclass(frozen=True)
class AvoidanceConfig(PlannerConfig):
    """Options of a planner that stays at the sensing altitude behind the avoidance guard
    (avoiding-ergodic's layer) instead of flying over buildings."""

    wall_margin: float = param(0.5, "m", low=0.0, high=5.0,
                               doc="gap the guard keeps beyond the vehicle's half-width from every tall footprint")
    lookahead: float = param(0.05, "s", low=0.0, high=5.0,
                             doc="a target may lead its drone along its velocity by this much")


def hold_goals(goals: np.ndarray, altitude: float, yaw: float) -> Targets:
    """Targets that hold each drone at its (n, 2) goal at `altitude`, observing, at rest."""
    n = goals.shape[0]
    position = np.empty((n, 3))
    position[:, :2] = goals
    position[:, 2] = altitude
    return Targets(position=position, velocity=np.zeros((n, 3)), yaw=np.full(n, yaw),
                   observing=np.ones(n, dtype=bool))


class HoldsGoals:
    """A core whose drones hold goals that change only now and then (Voronoi's refresh,
    Rectangular's assignment): the targets are built when the goals are set and copies
    handed out each tick (the layers edit them in place). Needs `spec` and `config` set
    before the first goals."""

    spec: MissionSpec
    config: PlannerConfig
    held: Targets

    @property
    def goals(self) -> np.ndarray:
        """(n, 2) m, where each drone holds; setting them rebuilds the targets handed out."""
        return self._goals

    @goals.setter
    def goals(self, value: np.ndarray) -> None:
        # the goals hold until they are set again: targets built once, copies handed out
        self._goals = np.asarray(value, dtype=float)
        self.held = hold_goals(self._goals, self.spec.altitude, self.config.yaw)


# -- registry ----------------------------------------------------------------------------
@dataclass(frozen=True)
class PlannerEntry:
    config_type: type
    build: Callable[[Any], Planner]
    summary: str


PLANNERS: Registry[PlannerEntry] = Registry(kind="planner", field="planner")


def planner_names() -> list[str]:
    """Registered planner names, in the paper's Table I order."""
    return PLANNERS.names()


# -- the pipeline -------------------------------------------------------------------------
class Layer(Protocol):
    """One stage after the core method; edits the targets in place and returns them."""

    def reset(self, spec: MissionSpec, n_agents: int) -> None: ...

    def apply(self, t: float, positions: np.ndarray, velocities: np.ndarray, targets: Targets) -> Targets: ...


class Core(Protocol):
    """A coverage method alone; its `plan` fills every field of `Targets`."""

    def reset(self, spec: MissionSpec, start_positions: np.ndarray, rng: np.random.Generator) -> None: ...

    def plan(self, t: float, positions: np.ndarray, velocities: np.ndarray) -> Targets: ...


@runtime_checkable
class ReportsPlan(Protocol):
    """A core that can say what it planned (e.g. the lawnmower cycle's share in the band)."""

    def report(self) -> dict[str, Any]: ...


class MapBounds:
    """Keeps targets inside the mission's map box (`urbansim.bounds`, the controller guard's
    rule too), and limits the feed-forward toward an edge to what the drone can brake
    before that line."""

    def reset(self, spec: MissionSpec, n_agents: int) -> None:
        self.box = map_box(spec)
        self.brake_accel = spec.brake_accel

    def apply(self, t: float, positions: np.ndarray, velocities: np.ndarray, targets: Targets) -> Targets:
        keep_targets_in_box(positions, targets.position, targets.velocity, self.box, self.brake_accel)
        return targets


class LayeredPlanner:
    """A core coverage method followed by its layers; implements the Planner protocol."""

    def __init__(self, name: str, config: PlannerConfig, core: Core, layers: list[Layer]) -> None:
        self.name = name
        self.config = config
        self.core = core
        self.layers = layers
        self.n_agents = 0

    def report(self) -> dict[str, Any]:
        """What the core planned, for metrics.json; empty for a core that does not say."""
        return self.core.report() if isinstance(self.core, ReportsPlan) else {}

    def layer(self, kind: type) -> Any:
        """The first layer of type `kind`, or None."""
        return next((layer for layer in self.layers if isinstance(layer, kind)), None)

    def reset(self, spec: MissionSpec, start_positions: np.ndarray, rng: np.random.Generator) -> None:
        starts = np.asarray(start_positions, dtype=float)
        if starts.ndim != 2 or starts.shape[1] != 3 or len(starts) < 1 or not np.isfinite(starts).all():
            raise ConfigError("start_positions", f"must be a finite (n, 3) array in metres with n >= 1, "
                                                 f"got shape {starts.shape}")
        if not isinstance(rng, np.random.Generator):
            raise ConfigError("rng", f"must be a numpy Generator, got {type(rng).__name__}")
        self.config.check_spec(spec)
        self.spec = spec
        self.n_agents = n = len(starts)
        self.core.reset(spec, starts.copy(), rng)
        for layer in self.layers:
            layer.reset(spec, n)

    def plan(self, t: float, positions: np.ndarray, velocities: np.ndarray) -> Targets:
        positions = np.ascontiguousarray(positions, dtype=float)
        velocities = np.ascontiguousarray(velocities, dtype=float)
        targets = self.core.plan(t, positions, velocities)
        for layer in self.layers:
            targets = layer.apply(t, positions, velocities, targets)
        return targets


def standard_layers(config: PlannerConfig, obstacle_layer: Layer | None, separation_first: bool = False) -> list[Layer]:
    """The layers after a core method.

    flyOverBuildings planners: map bounds -> flyOverBuildings -> separation -> map bounds
    (separation sees the final motion; a push into a keep-out the drone is too low for
    makes it wait instead). avoiding-ergodic (`separation_first`): map bounds ->
    separation -> map bounds -> avoidance guard -> map bounds (generated cities keep
    buildings at least 2 m inside the map, so there the last clamp never moves a target
    toward a wall).
    """
    bounds = MapBounds
    layers: list[Layer] = [bounds()]
    separation = None
    if config.separation:
        keep_out = None if separation_first else obstacle_layer
        separation = Separation(config.separation_radius, keep_out=keep_out, yaw=config.yaw)
    if separation_first:
        if separation is not None:
            layers += [separation, bounds()]
        if obstacle_layer is not None:
            layers += [obstacle_layer, bounds()]
    else:
        if obstacle_layer is not None:
            layers.append(obstacle_layer)
        if separation is not None:
            layers += [separation, bounds()]
    return layers


