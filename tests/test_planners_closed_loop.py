"""Every planner flown in MuJoCo by the cascade controller: no building contact, and with
separation on, no drone-drone contact.

Ten drones, 120 simulated seconds (1200 ticks) on the tall-dense preset, per planner and
per trial seed (start poses and planner randomness).
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers import CascadeController, load_gains
from planners import make_planner, planner_names
from urbansim.citygen import preset_city
from urbansim.sim import Simulation
from urbansim.spec import MissionSpec
from urbansim.world import WorldConfig, build_world

pytestmark = pytest.mark.slow  # minutes of closed-loop flight: `./dev test -m "not slow"` skips them

TICKS = 1200      # 120 s at the 0.1 s tick
AGENTS = 10
SEEDS = (0, 1, 2)
GAINS = load_gains()
# the planners plan stops and climbs with what this controller can do, as missions do
LIMITS = GAINS.flight_limits()


@pytest.fixture(scope="module")
def city():
    return preset_city("tall-dense", 0)


def fly(city, name: str, seed: int, **overrides):
    world = build_world(MissionSpec(city=city, limits=LIMITS), WorldConfig(n_agents=AGENTS, seed=seed))
    planner = make_planner(name, **overrides)
    sim = Simulation(world, planner, CascadeController(GAINS), rng=np.random.default_rng(seed))
    contacts, failures = [], []
    climbed = 0
    for _ in range(TICKS):
        state = sim.step()
        contacts += state.new_contacts
        failures += state.new_failures
        climbed = max(climbed, float(state.positions[:, 2].max()))
    return contacts, failures, climbed


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("name", planner_names())
def test_planner_flies_tall_dense_without_contact(city, name, seed):
    contacts, failures, climbed = fly(city, name, seed)
    buildings = [c for c in contacts if c.other == "building"]
    drones = [c for c in contacts if c.other == "agent"]
    ground = [c for c in contacts if c.other == "ground"]
    assert not failures, failures[:3]
    assert not buildings, f"{name}: {len(buildings)} building contacts, first {buildings[:3]}"
    assert not drones, f"{name}: {len(drones)} drone-drone contacts, first {drones[:3]}"
    assert not ground, ground[:3]
    if name != "avoiding-ergodic":
        assert climbed > 10.0   # the check did bite: drones crossed tall roofs
    else:
        assert climbed < 4.6    # avoiding-ergodic stays at the sensing altitude


@pytest.mark.parametrize("preset", ["tall-dense", "tall-sparse", "short-dense", "short-sparse", "mixed"])
def test_avoiding_ergodic_flown_positions_stay_out_of_every_footprint(preset):
    import shapely

    city = preset_city(preset, 1)
    world = build_world(MissionSpec(city=city, limits=LIMITS), WorldConfig(n_agents=AGENTS, seed=3))
    sim = Simulation(world, make_planner("avoiding-ergodic"), CascadeController(GAINS),
                     rng=np.random.default_rng(3))
    footprints = city.footprints
    shapely.prepare(footprints)
    closest = np.inf
    for _ in range(600):
        state = sim.step()
        xy = state.positions[:, :2]
        closest = min(closest, float(shapely.distance(shapely.points(xy[:, 0], xy[:, 1]), footprints).min()))
        assert not [c for c in state.new_contacts if c.other == "building"]
    half_width = world.vehicle.half_size[0]
    assert closest > half_width, f"a drone centre came {closest:.2f} m from a wall"


# -- pinned drones -------------------------------------------------------------------------
PIN_TICKS = 2400      # 240 s: every 60 s window starting after the first minute
WINDOW = 600          # ticks, 60 s
PINNED = 0.3          # m/s
DYNAMIC = ("lawnmower", "ergodic", "biased-ergodic", "avoiding-ergodic")


@pytest.mark.parametrize("preset", ["tall-dense", "short-dense"])
@pytest.mark.parametrize("name", DYNAMIC)
def test_no_dynamic_planner_leaves_a_drone_pinned(preset, name):
    """No drone of a dynamic planner averages under 0.3 m/s (path length / 60 s) over any
    60 s window after the first minute: the dense maps are where a wall, a map edge or a
    corner between them used to hold drones still (none of these planners' laws asks a
    drone to hold)."""
    city = preset_city(preset, 0)
    world = build_world(MissionSpec(city=city, limits=LIMITS), WorldConfig(n_agents=AGENTS, seed=0))
    sim = Simulation(world, make_planner(name), CascadeController(GAINS),
                     rng=np.random.default_rng(0))
    positions = np.empty((PIN_TICKS + 1, AGENTS, 3))
    positions[0] = world.positions
    for k in range(PIN_TICKS):
        positions[k + 1] = sim.step().positions
    step = np.linalg.norm(np.diff(positions, axis=0), axis=2)          # (ticks, n) m per tick
    path = np.vstack([np.zeros(AGENTS), np.cumsum(step, axis=0)])      # after tick k
    speed = (path[WINDOW + WINDOW:] - path[WINDOW:-WINDOW]) / (WINDOW * 0.1)   # windows from 60 s
    worst = speed.min(axis=0)
    drone = int(np.argmin(worst))
    end = int(np.argmin(speed[:, drone])) + 2 * WINDOW
    assert worst.min() >= PINNED, (f"{name} on {preset}: drone {drone} averaged {worst.min():.2f} m/s over the "
                                   f"60 s to {end * 0.1:.0f} s, ending at {positions[end, drone].round(2)}")
