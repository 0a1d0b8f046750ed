"""The planner pipeline (`planners.base`): the layers each planner flies and in which order,
the rules between its options and the vehicle at their exact bounds, the held goals, the map
bounds layer, what `plan` hands the core and the layers, and the report."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planners import (PLANNERS, AvoidanceConfig, FlyoverConfig, LayeredPlanner, PlannerConfig, make_planner,
                      planner_names)
from planners.base import HoldsGoals, MapBounds, hold_goals, standard_layers
from planners.ergodic import AvoidanceGuard
from planners.flyover import FlyOver
from planners.separation import Separation
from urbansim.city import City
from urbansim.errors import ConfigError
from urbansim.protocols import Targets
from urbansim.spec import MissionSpec

SPEC = MissionSpec(city=City("open", (40.0, 30.0), ()))
FLYOVER_PLANNERS = [name for name in planner_names() if name != "avoiding-ergodic"]


def _kinds(layers):
    return [type(layer).__name__ for layer in layers]


@pytest.mark.parametrize("name", FLYOVER_PLANNERS)
def test_a_flyover_planner_flies_bounds_flyover_separation_bounds(name):
    planner = make_planner(name)
    assert _kinds(planner.layers) == ["MapBounds", "FlyOver", "Separation", "MapBounds"]
    assert planner.layers[0] is not planner.layers[-1]
    assert planner.layer(Separation).keep_out is planner.layer(FlyOver)   # a push into a keep-out waits
    assert planner.layer(AvoidanceGuard) is None
    assert _kinds(make_planner(name, separation=False).layers) == ["MapBounds", "FlyOver"]
    planar = make_planner(name, flyover=False)
    assert _kinds(planar.layers) == ["MapBounds", "Separation", "MapBounds"]
    assert planar.layer(Separation).keep_out is None


def test_avoiding_ergodic_flies_bounds_separation_bounds_guard_bounds():
    planner = make_planner("avoiding-ergodic")
    assert _kinds(planner.layers) == ["MapBounds", "Separation", "MapBounds", "AvoidanceGuard", "MapBounds"]
    assert planner.layer(Separation).keep_out is None
    assert _kinds(make_planner("avoiding-ergodic", separation=False).layers) == ["MapBounds", "AvoidanceGuard",
                                                                                   "MapBounds"]


def test_a_registered_entry_cannot_be_changed_in_place():
    entry = PLANNERS.get("voronoi")
    with pytest.raises(dataclasses.FrozenInstanceError):
        entry.summary = "something else"


def test_the_standard_layers_without_an_obstacle_layer():
    assert _kinds(standard_layers(PlannerConfig(), None)) == ["MapBounds", "Separation", "MapBounds"]
    assert _kinds(standard_layers(PlannerConfig(), None, separation_first=True)) == ["MapBounds", "Separation",
                                                                                      "MapBounds"]
    assert _kinds(standard_layers(PlannerConfig(separation=False), None)) == ["MapBounds"]
    assert _kinds(standard_layers(PlannerConfig(separation=False), None, separation_first=True)) == ["MapBounds"]


def test_the_separation_layer_takes_the_configs_radius_and_heading():
    layer = make_planner("voronoi", separation_radius=4.5, yaw=0.7).layer(Separation)
    assert (layer.radius, layer.yaw) == (4.5, 0.7)


def test_the_options_are_checked_against_the_vehicle_at_their_exact_bounds():
    three_half_widths, half_diagonal = 3.0 * SPEC.half_width, SPEC.half_diagonal
    for config in (PlannerConfig, FlyoverConfig, AvoidanceConfig):
        config(separation_radius=three_half_widths).check_spec(SPEC)        # at the bound: allowed
        with pytest.raises(ConfigError) as err:
            config(separation_radius=three_half_widths - 1e-6).check_spec(SPEC)
        assert err.value.field == "separation_radius"
        assert f"{three_half_widths:g} m" in str(err.value) and "quadrotor" in str(err.value)
    FlyoverConfig(flyover_margin=half_diagonal).check_spec(SPEC)
    with pytest.raises(ConfigError) as err:
        FlyoverConfig(flyover_margin=half_diagonal - 1e-6).check_spec(SPEC)
    assert err.value.field == "flyover_margin" and f"{half_diagonal:.3g} m" in str(err.value)


def test_held_goals_hold_each_drone_observing_at_rest_at_the_altitude():
    targets = hold_goals(np.array([[1.0, 2.0], [3.0, 4.5]]), 6.5, 0.3)
    np.testing.assert_array_equal(targets.position, [[1.0, 2.0, 6.5], [3.0, 4.5, 6.5]])
    np.testing.assert_array_equal(targets.velocity, np.zeros((2, 3)))
    assert targets.yaw.tolist() == [0.3, 0.3] and targets.observing.tolist() == [True, True]


def test_setting_the_goals_builds_the_targets_held_from_then_on():
    class Holder(HoldsGoals):
        pass

    holder = Holder()
    holder.spec, holder.config = SPEC, PlannerConfig(yaw=-0.4)
    holder.goals = [[5, 6], [7, 8]]
    assert holder.goals.dtype == float and holder.goals.tolist() == [[5.0, 6.0], [7.0, 8.0]]
    first = holder.held
    np.testing.assert_array_equal(first.position, [[5.0, 6.0, SPEC.altitude], [7.0, 8.0, SPEC.altitude]])
    assert (first.yaw == -0.4).all()
    holder.goals = np.array([[1.0, 1.0], [2.0, 2.0]])
    assert holder.held is not first and holder.held.position[:, :2].tolist() == [[1.0, 1.0], [2.0, 2.0]]


def test_the_map_bounds_layer_keeps_every_target_in_the_map_box():
    layer = MapBounds()
    layer.reset(SPEC, 3)
    box = SPEC.map_box
    positions = np.array([[5.0, 5.0, 4.0], [35.0, 25.0, 4.0], [20.0, 15.0, 4.0]])
    targets = Targets(position=np.array([[-9.0, 5.0, 4.0], [35.0, 99.0, 4.0], [20.0, 15.0, 4.0]]),
                      velocity=np.zeros((3, 3)))
    out = layer.apply(0.0, positions, np.zeros((3, 3)), targets)
    assert out is targets
    np.testing.assert_array_equal(out.position, [[box[0], 5.0, 4.0], [35.0, box[3], 4.0], [20.0, 15.0, 4.0]])


class _Recording:
    """A core or layer that notes what it is handed."""

    def __init__(self, log, name):
        self.log, self.name = log, name

    def reset(self, spec, *args):
        self.log.append(("reset", self.name, args[0]))  # the core's starts, a layer's team size

    def plan(self, t, positions, velocities):
        self.log.append(("plan", positions.dtype, positions.flags.c_contiguous, velocities.flags.c_contiguous))
        return Targets(position=np.array(positions, dtype=float), velocity=np.zeros_like(positions, dtype=float))

    def apply(self, t, positions, velocities, targets):
        self.log.append(("apply", self.name))
        targets.position[:, 2] += 1.0
        return targets


def test_plan_hands_the_core_contiguous_floats_then_each_layer_in_order():
    log = []
    planner = LayeredPlanner("recorded", PlannerConfig(), _Recording(log, "core"),
                             [_Recording(log, "first"), _Recording(log, "second")])
    assert planner.n_agents == 0                                              # no team until reset
    starts = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    planner.reset(SPEC, starts, np.random.default_rng(0))
    assert planner.n_agents == 2 and planner.spec is SPEC
    assert [entry[:2] for entry in log] == [("reset", "core"), ("reset", "first"), ("reset", "second")]
    assert log[0][2] is not starts and np.array_equal(log[0][2], starts)      # the core gets a copy
    assert log[1][2] == 2                                                     # the layers the team size
    log.clear()
    positions = np.arange(12).reshape(2, 6)[:, ::2]                            # ints, not contiguous
    out = planner.plan(0.0, positions, np.zeros((2, 6))[:, ::2])
    assert log == [("plan", np.float64, True, True), ("apply", "first"), ("apply", "second")]
    assert out.position[:, 2].tolist() == [4.0 + 2.0, 10.0 + 2.0]
    assert planner.report() == {}                                             # a core that says nothing


def test_a_core_that_reports_its_plan_reports_through_the_pipeline():
    planner = make_planner("lawnmower")
    starts = np.array([[5.0, 5.0, 4.0], [10.0, 5.0, 4.0]])
    planner.reset(SPEC, starts, np.random.default_rng(1))
    assert planner.report() == planner.core.report() and planner.report()
    assert make_planner("voronoi").report() == {}
