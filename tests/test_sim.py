"""The stepping loop: one tick at a time, observers, contacts and faults."""

import numpy as np
import pytest

from controllers import CascadeController
from urbansim.city import Building, City
from urbansim.errors import ConfigError
from urbansim.protocols import Targets
from urbansim.sim import Simulation, SimulationDiverged
from urbansim.spec import steps_per_tick
from urbansim.world import WorldConfig, build_world
from urbansim.spec import MissionSpec


class HoldStart:
    """A planner that asks every drone to hold its start position (or a scripted one)."""

    def __init__(self, override=None):
        self.override = override or {}

    def reset(self, spec, start_positions, rng):
        self.start = start_positions.copy()

    def plan(self, t, positions, velocities):
        target = self.start.copy()
        for agent, position in self.override.items():
            target[agent] = position
        return Targets(position=target)


class Recorder:
    def __init__(self):
        self.ticks, self.times, self.contacts, self.failures = [], [], [], []

    def on_tick(self, state):
        self.ticks.append(state.ticks)
        self.times.append(state.time)
        self.contacts.extend(state.new_contacts)
        self.failures.extend(state.new_failures)


def tower_city():
    tower = Building(((20.0, 20.0), (26.0, 20.0), (26.0, 26.0), (20.0, 26.0)), 10.0)
    return City("tower", (50.0, 50.0), (tower,))


def make_sim(n=4, planner=None, observers=()):
    world = build_world(MissionSpec(city=tower_city()), WorldConfig(n_agents=n, seed=3))
    sim = Simulation(world, planner or HoldStart(), CascadeController(), rng=np.random.default_rng(0),
                     observers=observers)
    sim.reset()
    return world, sim


def test_step_advances_exactly_one_tick_and_streams_state():
    recorder = Recorder()
    world, sim = make_sim(observers=[recorder])
    state = sim.step()
    assert state.ticks == 1 and state.time == pytest.approx(0.1)
    assert world.data.time == pytest.approx(0.1)
    sim.run(9)
    assert recorder.ticks == list(range(1, 11))
    assert np.allclose(recorder.times, np.arange(1, 11) * 0.1)
    # holding the start: nobody moved, nobody touched anything
    assert np.allclose(world.positions, world.start_positions, atol=0.02)
    assert recorder.contacts == [] and recorder.failures == []


def test_tick_must_be_whole_number_of_physics_steps():
    assert steps_per_tick(0.1, 0.004) == 25
    for tick in (0.005, 0.0, -0.1, float("nan")):
        with pytest.raises(ConfigError) as err:
            steps_per_tick(tick, 0.004)
        assert err.value.field == "tick"


def test_drone_flown_into_a_building_counts_one_contact_event():
    recorder = Recorder()
    world, sim = make_sim(n=2, observers=[recorder])
    # scripted: drone 0 aims at the tower's centre at 4 m; no guard, so it hits the wall
    sim.planner = HoldStart({0: (23.0, 23.0, 4.0)})
    sim.reset()
    sim.run(150)
    hits = [c for c in recorder.contacts if c.other == "building"]
    assert hits and all(c.agent == 0 and c.other_index == 0 for c in hits)
    # pressed against the wall it stays in contact: one event, not one per physics step
    assert len(hits) <= 3
    assert not any(c.agent == 1 for c in recorder.contacts)


def test_drone_with_nan_state_is_failed_cut_and_the_others_fly_on():
    recorder = Recorder()
    world, sim = make_sim(n=4, observers=[recorder])
    sim.run(5)
    world.qvel[2, 0] = np.nan
    sim.run(50)
    assert [(f.agent, f.reason) for f in recorder.failures] == [(2, "state not finite or out of range")]
    assert recorder.failures[0].time == pytest.approx(0.6)
    assert world.rotors.failed.tolist() == [False, False, True, False]
    assert (world.rotors.thrust[2] == 0).all()
    others = [0, 1, 3]
    assert np.isfinite(world.qpos).all()
    assert np.allclose(world.positions[others], world.start_positions[others], atol=0.05)


def test_drone_leaving_the_world_is_failed_with_reason():
    recorder = Recorder()
    world, sim = make_sim(n=3, observers=[recorder])
    sim.run(2)
    world.qpos[1, :3] = (200.0, 25.0, 4.0)
    sim.run(3)
    assert [(f.agent, f.reason) for f in recorder.failures] == [(1, "left the world")]
    assert world.rotors.failed[1] and not world.rotors.failed[[0, 2]].any()
    assert (world.xfrc[1] == 0).all()


def test_huge_but_finite_state_is_caught_before_mujoco_resets_the_world():
    recorder = Recorder()
    world, sim = make_sim(n=3, observers=[recorder])
    sim.run(3)
    world.qvel[0, 3] = 1e12  # MuJoCo would call this diverged and reset every drone
    sim.run(10)
    assert [f.agent for f in recorder.failures] == [0]
    assert np.allclose(world.positions[1:], world.start_positions[1:], atol=0.05)


def test_physics_blow_up_is_an_error_not_a_silent_reset():
    world, sim = make_sim(n=2)
    sim.run(2)
    world.model.opt.gravity[2] = np.nan  # every acceleration turns non-finite
    with pytest.raises(SimulationDiverged, match="reset the world"):
        sim.run(5)
