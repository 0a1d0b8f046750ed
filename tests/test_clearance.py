"""Contact gating: drones that cannot touch anything skip the collision pass, and nothing changes."""

import numpy as np
import shapely

from controllers import CascadeController
from urbansim.city import Building, City
from urbansim.clearance import A_MAX, GROUND_EFFECT_MAX, ClearanceField, clear_of_contact, motion_bound, NEAR, SLACK
from urbansim.disturbance import DisturbanceSpec, ground_effect_ratio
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


def fly(gate: bool, ticks: int = 60, disturbance: DisturbanceSpec | None = None, cut_after: int = 40):
    """Four drones: two flown head on into each other, one into the tall tower's wall, one
    held in the open; then every rotor is cut and they all fall onto the ground."""
    spec = MissionSpec(city=two_towers(), disturbance=disturbance if disturbance is not None else DisturbanceSpec())
    world = build_world(spec, WorldConfig(n_agents=4, seed=1))
    world.start_positions[:] = [[4.0, 25.0, 4.0], [9.0, 25.0, 4.0], [5.0, 15.0, 4.0], [34.0, 24.0, 4.0]]
    goals = [[12.0, 25.0, 4.0], [1.0, 25.0, 4.0], [14.0, 15.0, 4.0], [34.0, 24.0, 4.0]]
    controller = Cut(CascadeController(), after=cut_after * 25)
    sim = Simulation(world, Scripted(goals), controller, rng=np.random.default_rng(0), contact_gate=gate)
    sim.reset()
    if sim.gate is not None:
        assert sim.gate.active == (motion_bound(2.0, spec.disturbance) is not None)
    states, contacts, gated = [np.concatenate([world.data.qpos, world.data.qvel])], [], []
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


def test_gated_flight_in_a_steady_wind_with_ground_effect_is_bit_identical():
    # everything the gate's bound must cover: a mean wind through the drag, ground effect's
    # extra thrust next to the ground, downwash between the colliding pair, a noisy estimate
    air = DisturbanceSpec(wind_speed=5.0, wind_direction_deg=30.0, ground_effect=True, downwash=True,
                          estimation_noise=True)
    plain, plain_contacts, _ = fly(gate=False, disturbance=air)
    gated, gated_contacts, clear = fly(gate=True, disturbance=air)
    assert {c[2] for c in plain_contacts} == {"agent", "building", "ground"}
    assert np.array_equal(plain, gated)
    assert plain_contacts == gated_contacts
    assert clear.any() and not clear.all()


def test_gate_is_off_in_turbulence_and_gusts_and_the_flight_unchanged():
    for air in (DisturbanceSpec(turbulence="severe"), DisturbanceSpec(gusts=True, gust_interval=1.0)):
        plain, plain_contacts, _ = fly(gate=False, ticks=45, disturbance=air)
        gated, gated_contacts, clear = fly(gate=True, ticks=45, disturbance=air)
        assert not clear.any()                          # no bound in this air: every drone stays in
        assert np.array_equal(plain, gated) and plain_contacts == gated_contacts
        assert plain_contacts                           # and contacts do happen there


def test_motion_bound_covers_a_strong_wind_and_ground_effect():
    # drones held, then cut and blown down through a 20 m/s wind onto the ground: over every
    # tick each one moves less than the bound's reach (without the sphere)
    a_max, extra = motion_bound(2.0, DisturbanceSpec(wind_speed=20.0, ground_effect=True))
    assert extra == 40.0 and np.isclose(a_max, (2.0 * GROUND_EFFECT_MAX + 1.0) * 9.81)
    assert np.isclose(GROUND_EFFECT_MAX, float(ground_effect_ratio(0.0, 0.2)))  # the law's held maximum
    states, _, _ = fly(gate=False, ticks=40, cut_after=10,
                       disturbance=DisturbanceSpec(wind_speed=20.0, wind_direction_deg=200.0, ground_effect=True))
    n = 4
    pos = states[:, :7 * n].reshape(-1, n, 7)[:, :, :3]
    vel = states[:, 7 * n:].reshape(-1, n, 6)[:, :, :3]
    moved = np.linalg.norm(pos[1:] - pos[:-1], axis=2)
    speed = np.linalg.norm(vel[:-1], axis=2)
    assert (moved <= (speed + extra) * TICK + 0.5 * a_max * TICK ** 2 + SLACK).all()
    assert moved.max() > 0.5                               # they do move, blown and falling
    # the gate reads that bound: 2 m from a wall a resting drone is clear in still air,
    # not in a 5 m/s wind (reach + 2 * 5 m/s * 0.1 s)
    field = ClearanceField(two_towers())
    pos = np.array([[8.0, 15.0, 4.0]])                     # 2 m west of the 12 m tower
    clear = []
    for air in (DisturbanceSpec(), DisturbanceSpec(wind_speed=5.0), DisturbanceSpec(ground_effect=True)):
        a, e = motion_bound(2.0, air)
        out = np.zeros(1, dtype=bool)
        clear_of_contact(pos, np.zeros((1, 3)), TICK, 0.73, field.distance, field.tallest, field.res, NEAR, out, a, e)
        clear.append(bool(out[0]))
    assert clear == [True, False, True]
    assert motion_bound(2.0, DisturbanceSpec(turbulence="light")) is None
    assert motion_bound(2.0, DisturbanceSpec(gusts=True)) is None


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
