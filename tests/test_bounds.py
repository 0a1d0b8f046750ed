"""The map box rule (urbansim/bounds.py), against a plain computation and the braking physics."""

import numpy as np
import pytest

from urbansim.bounds import clamp_to_box, keep_targets_in_box, map_box
from urbansim.city import City
from urbansim.spec import MissionSpec

BOX = np.array([2.0, 3.0, 40.0, 25.0])   # x0, y0, x1, y1: no two sides alike, so a swapped index shows


def test_the_box_is_the_spec_s_edge_margin_inside_the_map():
    spec = MissionSpec(city=City("empty", (50.0, 30.0), ()), edge_margin=1.5)
    box = map_box(spec)
    assert box.dtype == float and box.shape == (4,)
    assert box.tolist() == [1.5, 1.5, 48.5, 28.5]


def test_clamp_moves_a_point_onto_the_nearest_point_of_the_box():
    rng = np.random.default_rng(0)
    for x, y in rng.uniform(-20.0, 60.0, (400, 2)):
        cx, cy = clamp_to_box(x, y, BOX)
        assert (cx, cy) == (min(max(x, BOX[0]), BOX[2]), min(max(y, BOX[1]), BOX[3]))
    assert clamp_to_box(10.0, 10.0, BOX) == (10.0, 10.0)            # inside: unchanged
    assert clamp_to_box(-5.0, 30.0, BOX) == (2.0, 25.0)             # a corner
    assert clamp_to_box(45.0, 0.0, BOX) == (40.0, 3.0)              # the other corner


def _kept(positions, targets, velocities, brake):
    t, v = targets.copy(), velocities.copy()
    keep_targets_in_box(positions, t, v, BOX, brake)
    return t, v


def test_targets_outside_the_box_are_put_on_its_edge_and_heights_are_kept():
    rng = np.random.default_rng(1)
    n = 300
    positions = np.column_stack([rng.uniform(BOX[0], BOX[2], n), rng.uniform(BOX[1], BOX[3], n), np.full(n, 4.0)])
    targets = np.column_stack([rng.uniform(-20.0, 60.0, (n, 2)), rng.uniform(1.0, 9.0, n)])
    t, _ = _kept(positions, targets, np.zeros((n, 3)), 2.0)
    assert np.array_equal(t[:, 0], np.clip(targets[:, 0], BOX[0], BOX[2]))
    assert np.array_equal(t[:, 1], np.clip(targets[:, 1], BOX[1], BOX[3]))
    assert np.array_equal(t[:, 2], targets[:, 2])
    inside = (targets[:, 0] > BOX[0]) & (targets[:, 0] < BOX[2]) & (targets[:, 1] > BOX[1]) & (targets[:, 1] < BOX[3])
    assert inside.any() and (~inside).any()
    assert np.array_equal(t[inside], targets[inside])


@pytest.mark.parametrize("brake", [0.5, 2.0, 6.0])
def test_feed_forward_toward_an_edge_is_what_still_brakes_before_it(brake):
    # a drone at distance d from an edge moving toward it at v stops within d while
    # v^2 / (2 brake) <= d: that is the most speed the feed-forward may ask for
    rng = np.random.default_rng(2)
    n = 500
    positions = np.column_stack([rng.uniform(BOX[0] - 3.0, BOX[2] + 3.0, n), rng.uniform(BOX[1] - 3.0, BOX[3] + 3.0, n),
                                 np.full(n, 4.0)])
    velocities = rng.normal(0.0, 6.0, (n, 3))
    targets = positions.copy()
    _, v = _kept(positions, targets, velocities, brake)
    for a in range(2):
        room_up = np.maximum(BOX[2 + a] - positions[:, a], 0.0)      # to the far edge
        room_down = np.maximum(positions[:, a] - BOX[a], 0.0)        # to the near edge
        expected = np.clip(velocities[:, a], -np.sqrt(2.0 * brake * room_down), np.sqrt(2.0 * brake * room_up))
        assert np.allclose(v[:, a], expected, rtol=1e-12, atol=0.0)
        # the braking distance of what is left fits the room on that side
        toward_up = v[:, a] > 0
        assert (v[toward_up, a] ** 2 / (2.0 * brake) <= room_up[toward_up] * (1 + 1e-12)).all()
        toward_down = v[:, a] < 0
        assert (v[toward_down, a] ** 2 / (2.0 * brake) <= room_down[toward_down] * (1 + 1e-12)).all()
        limited = ~np.isclose(v[:, a], velocities[:, a])
        assert limited.any() and (~limited).any()                   # both happen
    assert np.array_equal(v[:, 2], velocities[:, 2])                 # climb is not the box's business


def test_outside_the_box_no_speed_outward_is_left():
    positions = np.array([[BOX[2] + 1.0, 10.0, 4.0], [BOX[0] - 1.0, 10.0, 4.0],
                          [10.0, BOX[3] + 1.0, 4.0], [10.0, BOX[1] - 1.0, 4.0]])
    outward = np.array([[3.0, 0.0, 0.0], [-3.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.0, -3.0, 0.0]])
    _, v = _kept(positions, positions.copy(), outward, 2.0)
    assert np.array_equal(v, np.zeros((4, 3)))
    _, back = _kept(positions, positions.copy(), -outward, 2.0)     # back in is always allowed
    assert np.array_equal(back, -outward)
