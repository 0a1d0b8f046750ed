"""The example planner on its own: deterministic, inside the map, new waypoints on arrival."""

import numpy as np

from random_waypoint import RandomWaypoint
from urbansim.city import City
from urbansim.spec import MissionSpec


def test_waypoints_are_seeded_inside_the_map_and_renewed_on_arrival():
    spec = MissionSpec(city=City("open", (40.0, 30.0), ()))
    starts = np.array([[5.0, 5.0, 4.0], [30.0, 20.0, 4.0]])
    a, b = RandomWaypoint(RandomWaypoint.Config()), RandomWaypoint(RandomWaypoint.Config())
    a.reset(spec, starts, np.random.default_rng(7))
    b.reset(spec, starts, np.random.default_rng(7))
    assert np.array_equal(a.goals, b.goals)
    x0, y0, x1, y1 = spec.map_box
    assert ((a.goals >= (x0, y0)) & (a.goals <= (x1, y1))).all()
    first = a.goals.copy()
    at_goal = np.column_stack([first, np.full(2, 4.0)])
    targets = a.plan(0.0, at_goal, np.zeros((2, 3)))
    assert not np.allclose(a.goals, first) and np.allclose(targets.position[:, 2], spec.altitude)
