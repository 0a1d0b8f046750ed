"""Contact gating: drones that cannot touch anything skip the collision pass, and nothing changes."""

import numpy as np
import shapely

from controllers import CascadeController
from urbansim.city import Building, City
from urbansim.clearance import A_MAX, ClearanceField, clear_of_contact, NEAR, SLACK
from urbansim.protocols import Targets
from urbansim.sim import Simulation
from urbansim.spec import MissionSpec
from urbansim.world import WorldConfig, build_world

TICK = 0.1


def two_towers() -> City:
    return City("towers", (40.0, 30.0), (
        Building(((10.0, 10.0), (18.0, 10.0), (18.0, 20.0), (10.0, 20.0)), 12.0),
        Building(((24.0, 4.0), (30.0, 4.0), (30.0, 12.0), (24.0, 12.0)), 6.0),
    ))


class Scripted:
    """A planner whose targets are fixed per drone, so drones can be flown into things."""

    def __init__(self, goals):
        self.goals = np.asarray(goals, dtype=float)

    def reset(self, spec, start_positions, rng):
        pass

    def plan(self, t, positions, velocities):
        return Targets(position=self.goals.copy())


class Cut:
    """A controller that cuts every rotor after `after` physics steps: the drones fall."""

    def __init__(self, inner, after):
        self.inner, self.after = inner, after

    def reset(self, vehicle, timestep, qpos, qvel):
        self.inner.reset(vehicle, timestep, qpos, qvel)

    def set_targets(self, targets):
        self.inner.set_targets(targets)

    def step(self, step_index, qpos, qvel):
        out = self.inner.step(step_index, qpos, qvel)
        if step_index >= self.after:
            out = np.zeros_like(out)
        return out


def fly(gate: bool, ticks: int = 60):
    """Four drones: two flown head on into each other, one into the tall tower's wall, one
    held in the open; then every rotor is cut and they all fall onto the ground."""
    world = build_world(MissionSpec(city=two_towers()), WorldConfig(n_agents=4, seed=1))
    world.start_positions[:] = [[4.0, 25.0, 4.0], [9.0, 25.0, 4.0], [5.0, 15.0, 4.0], [34.0, 24.0, 4.0]]
    goals = [[12.0, 25.0, 4.0], [1.0, 25.0, 4.0], [14.0, 15.0, 4.0], [34.0, 24.0, 4.0]]
    controller = Cut(CascadeController(), after=40 * 25)
    sim = Simulation(world, Scripted(goals), controller, rng=np.random.default_rng(0), contact_gate=gate)
    sim.reset()
    states, contacts, gated = [], [], []
    for _ in range(ticks):
        s = sim.step()
        states.append(np.concatenate([world.data.qpos, world.data.qvel]))
        contacts += [(c.time, c.agent, c.other, c.other_index) for c in s.new_contacts]
        if sim.gate is not None:
            gated.append(sim.gate.clear.copy())
    return np.array(states), contacts, np.array(gated)


def test_gated_flight_is_bit_identical_and_keeps_every_contact():
    plain, plain_contacts, _ = fly(gate=False)
    gated, gated_contacts, clear = fly(gate=True)
    kinds = {c[2] for c in plain_contacts}
    assert kinds == {"agent", "building", "ground"}       # the flight really touches all three
    assert np.array_equal(plain, gated)
    assert plain_contacts == gated_contacts
    assert clear.any() and not clear.all()                # the gate did leave drones out, not all
    assert clear.all(axis=1).any()                        # and switched the whole collision pass off


def test_a_drone_marked_clear_is_out_of_reach_of_everything():
    # an independent check of the bound: exact distances from shapely, per drone
    city = two_towers()
    field = ClearanceField(city)
    rng = np.random.default_rng(7)
    n = 4000
    pos = np.column_stack([rng.uniform(-1, 41, n), rng.uniform(-1, 31, n), rng.uniform(-0.5, 16, n)])
    vel = rng.normal(0.0, 3.0, (n, 3))
    sphere = 0.73
    clear = np.zeros(n, dtype=bool)
    # one drone at a time, so pairs do not interfere with the building test
    for i in range(n):
        out = np.zeros(1, dtype=bool)
        clear_of_contact(pos[i:i + 1], vel[i:i + 1], TICK, sphere, field.distance, field.tallest, field.res, NEAR, out)
        clear[i] = out[0]
    reach = sphere + np.linalg.norm(vel, axis=1) * TICK + 0.5 * A_MAX * TICK ** 2 + SLACK
    points = shapely.points(pos[:, 0], pos[:, 1])
    for b in city.buildings:
        horizontal = shapely.distance(b.polygon, points)
        # a building is out of reach when the grown sphere is beside it or above its roof
        out_of_reach = (horizontal > reach) | (pos[:, 2] - reach > b.height)
        assert out_of_reach[clear].all()
    assert (pos[clear, 2] > reach[clear]).all()            # and off the ground
    assert 0.3 < clear.mean() < 0.95                        # neither always nor never


def test_close_pairs_are_never_clear():
    field = ClearanceField(City("empty", (40.0, 30.0), ()))
    pos = np.array([[10.0, 10.0, 8.0], [11.7, 10.0, 8.0], [30.0, 20.0, 8.0]])   # spheres + reach overlap
    out = np.zeros(3, dtype=bool)
    clear_of_contact(pos, np.zeros((3, 3)), TICK, 0.73, field.distance, field.tallest, field.res, NEAR, out)
    assert out.tolist() == [False, False, True]
    # at speed, the reach grows: a pair 3.5 m apart closing at 10 m/s each may touch within a tick
    pos = np.array([[10.0, 10.0, 8.0], [13.5, 10.0, 8.0]])
    vel = np.array([[10.0, 0.0, 0.0], [-10.0, 0.0, 0.0]])
    out = np.zeros(2, dtype=bool)
    clear_of_contact(pos, vel, TICK, 0.73, field.distance, field.tallest, field.res, NEAR, out)
    assert not out.any()
