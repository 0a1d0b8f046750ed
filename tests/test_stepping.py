"""Physics steps from compiled code (`urbansim.stepping`): the controller's kernel flying a
tick's physics steps itself flies exactly what the Python loop flies."""

import ctypes

import numpy as np
import pytest

from controllers import CascadeController
from tests.test_clearance import Scripted, two_towers
from urbansim.disturbance import BLOCK, DisturbanceSpec
from urbansim.sim import Simulation
from urbansim.spec import MissionSpec
from urbansim.stepping import mj_step_address, ncon_offset
from urbansim.world import WorldConfig, build_world

GUSTY_NOISY = DisturbanceSpec(wind_speed=2.0, turbulence="light", gusts=True, gust_interval=1.0, gust_speed=3.0,
                              estimation_noise=True, downwash=True, ground_effect=True)


def crash_flight(compiled: bool, disturbance: DisturbanceSpec | None = None, tick: float = 0.1,
                 ticks: int = 50, building_tile: float | None = None):
    """Five drones: two flown head on into each other, one into the tall tower's wall, one
    into the ground, one held in the open."""
    spec = MissionSpec(city=two_towers(), tick=tick,
                       disturbance=disturbance if disturbance is not None else DisturbanceSpec())
    tile = {} if building_tile is None else {"building_tile": building_tile}
    world = build_world(spec, WorldConfig(n_agents=5, seed=1, **tile))
    world.start_positions[:] = [[4.0, 25.0, 4.0], [9.0, 25.0, 4.0], [5.0, 15.0, 4.0], [34.0, 24.0, 4.0],
                                [36.0, 4.0, 4.0]]
    goals = [[12.0, 25.0, 4.0], [1.0, 25.0, 4.0], [14.0, 15.0, 4.0], [34.0, 24.0, 4.0], [36.0, 4.0, -3.0]]
    sim = Simulation(world, Scripted(goals), CascadeController(), rng=np.random.default_rng(0),
                     compiled_steps=compiled)
    sim.reset()
    states, contacts = [], []
    for _ in range(ticks):
        s = sim.step()
        states.append(np.concatenate([world.data.qpos, world.data.qvel, world.rotors.thrust.ravel()]))
        contacts += [(c.time, c.agent, c.other, c.other_index) for c in s.new_contacts]
    return sim, np.array(states), contacts


def test_mujoco_is_reachable_from_compiled_code():
    assert mj_step_address() != 0
    assert ncon_offset() is not None


def test_the_contact_count_read_from_memory_is_mujocos():
    offset = ncon_offset()
    sim, _, _ = crash_flight(compiled=False, ticks=1)
    data = sim.world.data
    seen = set()
    for _ in range(40):
        sim.step()
        raw = np.frombuffer(ctypes.string_at(data._address + offset, 4), dtype=np.int32)[0]
        assert raw == data.ncon
        seen.add(int(data.ncon))
    assert len(seen) >= 3          # zero, and contact counts that change


@pytest.mark.parametrize("disturbance, tick", [
    (None, 0.1),
    (GUSTY_NOISY, 0.1),
    # 0.012 s is 3 steps: the air's 250-step noise block runs out inside a tick
    (GUSTY_NOISY, 0.012),
], ids=["still air", "wind, noise, downwash, ground effect", "noise block ends mid-tick"])
def test_compiled_steps_fly_what_the_python_loop_flies(disturbance, tick):
    compiled, compiled_states, compiled_contacts = crash_flight(True, disturbance, tick,
                                                                ticks=50 if tick == 0.1 else 400)
    python, python_states, python_contacts = crash_flight(False, disturbance, tick,
                                                          ticks=50 if tick == 0.1 else 400)
    assert compiled._compiled_fly is not None and python._compiled_fly is None
    assert {c[2] for c in python_contacts} == {"agent", "building", "ground"}   # every kind of contact
    assert np.array_equal(compiled_states, python_states)
    assert compiled_contacts == python_contacts
    if tick != 0.1:
        assert compiled.substeps * 400 > 2 * BLOCK and BLOCK % compiled.substeps != 0


def test_possible_pairs_are_the_pairs_that_can_touch():
    """Counted apart, from the model's collision flags as the gate left them and the city's
    building boxes: each pair of drone hulls still in within their summed reaches, each hull
    still in with the ground, and with every building whose box (exact clipped distance) is
    within the drone's reach."""
    sim, _, _ = crash_flight(compiled=True, ticks=1)
    world, model = sim.world, sim.world.model
    hulls = np.asarray(world.drone_geom_ids)
    lo = np.array([[*b.polygon.bounds[:2], 0.0] for b in world.city.buildings])
    hi = np.array([[*b.polygon.bounds[2:], b.height] for b in world.city.buildings])
    counts, flown = [], 0
    for _ in range(45):
        start = world.positions.copy()
        sim.step()   # the gate decided this tick's flags and reach before its steps; they hold after them
        inside = np.flatnonzero(model.geom_contype[hulls] != 0)
        m = len(inside)
        gap = np.linalg.norm(start[inside, None, :] - np.clip(start[inside, None, :], lo, hi), axis=2)
        reach = sim.gate.reach[inside]
        near = int((gap <= reach[:, None]).sum())
        apart = np.linalg.norm(start[inside, None, :] - start[None, inside, :], axis=2)
        pairs = int(np.triu(apart <= reach[:, None] + reach[None, :], k=1).sum())
        expected = pairs + m + near
        assert sim.gate.possible_pairs() == expected
        counts.append(expected)
        flown += sim.physics.fits(expected)
    assert 0 in counts and max(counts) > 5      # ticks with the pass off and ticks with much in it
    assert flown > 0


def test_buildings_in_one_body_or_in_a_body_per_tile_fly_the_same():
    one, one_states, one_contacts = crash_flight(True)
    tiled, tiled_states, tiled_contacts = crash_flight(True, building_tile=12.0)
    assert one.world.model.nbody == 1 + 1 + 5 and tiled.world.model.nbody == 1 + 2 + 5
    assert {c[2] for c in one_contacts} == {"agent", "building", "ground"}
    assert np.array_equal(one_states, tiled_states) and one_contacts == tiled_contacts


def test_mujoco_warnings_inside_a_compiled_tick_reach_the_mission(tmp_path, monkeypatch):
    """A drone whose thrust turns non-finite mid-flight: MuJoCo warns (bad qacc) and resets the
    world from inside the compiled call; the warning's text still reaches the mission (no
    MUJOCO_LOG.TXT), the world is put back and that drone alone fails."""
    monkeypatch.chdir(tmp_path)
    sim, _, _ = crash_flight(compiled=True, ticks=5)
    world = sim.world
    world.rotors.thrust[3] = np.nan
    state = sim.step()
    assert sim.physics.fits(sim.gate.possible_pairs())           # this tick was flown compiled
    assert [f.agent for f in state.new_failures] == [3] and "qacc" in state.new_failures[0].reason
    assert sim.warnings.get("badqacc") == 1 and "QACC" in sim.warning_texts[0]
    assert np.isfinite(world.qpos).all() and not (tmp_path / "MUJOCO_LOG.TXT").exists()
