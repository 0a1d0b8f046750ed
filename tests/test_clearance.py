"""Contact gating: drones that cannot touch anything skip the collision pass, and nothing changes."""

import numpy as np
import pytest
import shapely

from controllers import CascadeController
from urbansim.city import Building, City
from urbansim.clearance import (A_MAX, GROUND_EFFECT_MAX, NEAR, SLACK, ClearanceField, bodies_within_reach,
                                clear_of_contact, max_acceleration, static_body_boxes)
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
    # a tile per tower, so that one can be left out of the collision pass while the other is in
    world = build_world(spec, WorldConfig(n_agents=4, seed=1, building_tile=12.0))
    world.start_positions[:] = [[4.0, 25.0, 4.0], [9.0, 25.0, 4.0], [5.0, 15.0, 4.0], [34.0, 24.0, 4.0]]
    goals = [[12.0, 25.0, 4.0], [1.0, 25.0, 4.0], [14.0, 15.0, 4.0], [34.0, 24.0, 4.0]]
    controller = Cut(CascadeController(), after=cut_after * 25)
    sim = Simulation(world, Scripted(goals), controller, rng=np.random.default_rng(0), contact_gate=gate)
    sim.reset()
    states, contacts, gated = [np.concatenate([world.data.qpos, world.data.qvel])], [], []
    towers_out = 0   # ticks a drone was in the collision pass with a tower left out
    for _ in range(ticks):
        s = sim.step()
        states.append(np.concatenate([world.data.qpos, world.data.qvel]))
        contacts += [(c.time, c.agent, c.other, c.other_index) for c in s.new_contacts]
        if sim.gate is not None:
            gated.append(sim.gate.clear.copy())
            towers_in = world.model.body_contype[sim.gate.static_ids] != 0
            towers_out += int(not sim.gate.clear.all() and not towers_in.all())
    fly.towers_out = towers_out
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
    assert fly.towers_out > 10                            # and left a tower out while drones were in


def test_static_bodies_within_reach_match_exact_box_distances():
    rng = np.random.default_rng(5)
    lo = rng.uniform(0.0, 30.0, (40, 3))
    hi = lo + rng.uniform(0.5, 12.0, (40, 3))
    pos = rng.uniform(-5.0, 45.0, (12, 3))
    reach = rng.uniform(0.5, 8.0, 12)
    collide = rng.random(12) < 0.6
    out = np.zeros(40, dtype=bool)
    bodies_within_reach(pos, reach, collide, lo, hi, out)
    # the nearest point of each box, by clipping, and its distance from each drone
    gap = np.linalg.norm(pos[:, None, :] - np.clip(pos[:, None, :], lo, hi), axis=2)    # (drones, boxes)
    expected = ((gap <= reach[:, None]) & collide[:, None]).any(axis=0)
    assert np.array_equal(out, expected)
    assert 0 < expected.sum() < 40                          # some boxes in, some out
    reach[0] = np.inf                                       # an unbounded reach needs everything
    bodies_within_reach(pos, reach, collide, lo, hi, out)
    assert out.all()


def test_static_body_boxes_are_the_buildings():
    world = build_world(MissionSpec(city=two_towers()), WorldConfig(n_agents=2, seed=1, building_tile=12.0))
    ids, lo, hi = static_body_boxes(world.model)
    assert len(ids) == 2 and not np.isin(ids, world.drone_body_ids).any()
    boxes = sorted(zip(lo.tolist(), hi.tolist()))
    for (blo, bhi), building in zip(boxes, two_towers().buildings):
        x0, y0, x1, y1 = building.polygon.bounds
        assert np.allclose(blo, [x0, y0, 0.0]) and np.allclose(bhi, [x1, y1, building.height])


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


GUSTY = DisturbanceSpec(wind_speed=4.0, turbulence="severe", gusts=True, gust_interval=1.0, gust_speed=8.0)


def test_gated_flight_in_turbulence_and_gusts_is_bit_identical():
    for air in (DisturbanceSpec(turbulence="severe"), DisturbanceSpec(gusts=True, gust_interval=1.0), GUSTY):
        plain, plain_contacts, _ = fly(gate=False, ticks=45, disturbance=air)
        gated, gated_contacts, clear = fly(gate=True, ticks=45, disturbance=air)
        assert np.array_equal(plain, gated) and plain_contacts == gated_contacts
        assert plain_contacts                           # contacts do happen there
        assert clear.any() and not clear.all()          # and the gate still leaves drones out


class Recording:
    """A controller that keeps the wind at every drone each physics step (the step before's)."""

    def __init__(self, inner, world):
        self.inner, self.world, self.winds = inner, world, []

    def reset(self, vehicle, timestep, qpos, qvel):
        self.inner.reset(vehicle, timestep, qpos, qvel)

    def set_targets(self, targets):
        self.inner.set_targets(targets)

    def step(self, step_index, qpos, qvel):
        self.winds.append(self.world.rotors.air.wind.copy())
        return self.inner.step(step_index, qpos, qvel)


def test_wind_read_ahead_is_the_wind_the_drones_then_meet():
    spec = MissionSpec(city=two_towers(), disturbance=GUSTY)
    world = build_world(spec, WorldConfig(n_agents=4, seed=3))
    controller = Recording(CascadeController(), world)
    sim = Simulation(world, Scripted(world.start_positions.copy()), controller, rng=np.random.default_rng(0))
    sim.reset()
    steps = spec.steps_per_tick
    ahead, met = [], []
    for _ in range(30):
        controller.winds.clear()
        before = world.rotors.air.wind.copy()
        predicted = world.rotors.wind_ahead(steps).copy()
        sim.step()
        winds = np.array([before, *controller.winds[1:], world.rotors.air.wind.copy()])   # (steps + 1, n, 3)
        speed = np.linalg.norm(winds, axis=2)
        jumps = np.linalg.norm(np.diff(winds, axis=0), axis=2).sum(axis=0)
        ahead.append(predicted)
        met.append(np.column_stack([before, speed[0] + speed.max(axis=0) + jumps, jumps, speed.max(axis=0)]))
    assert np.allclose(np.array(ahead), np.array(met), rtol=1e-12, atol=1e-12)
    assert np.array(met)[:, :, 3].max() > 8.0           # gusts and severe turbulence: a real range


def pushed(vel, wind, a_max, drag_per_mass):
    """The three bounds on what the wind adds to a tick's reach (m), written out per drone."""
    by_wind = wind[:, 3] * TICK
    # the drag's acceleration at time s is at most k (c + a s)^2; its reach, integrated
    # numerically here: the integral of (T - s) k (c + a s)^2 ds over the tick
    c = np.linalg.norm(vel - wind[:, :3], axis=1) + wind[:, 4]
    s = np.linspace(0.0, TICK, 2001)
    by_drag = drag_per_mass * np.trapezoid((TICK - s) * (c[:, None] + a_max * s) ** 2, s, axis=1)
    # the ground speed never crosses max(|v_0|, W) + (a + 4/27 k W^2) s, W the largest wind:
    # its integral less the still-air reach |v_0| T + a T^2 / 2
    speed0, largest = np.linalg.norm(vel, axis=1), wind[:, 5]
    bound = (np.maximum(speed0, largest)[:, None]
             + (a_max + 4.0 / 27.0 * drag_per_mass * largest[:, None] ** 2) * s)
    by_speed = np.trapezoid(bound, s, axis=1) - (speed0 * TICK + 0.5 * a_max * TICK ** 2)
    return by_wind, by_drag, by_speed


@pytest.mark.parametrize("air", [GUSTY, DisturbanceSpec(wind_speed=20.0, wind_direction_deg=200.0, ground_effect=True)],
                         ids=["turbulence-gusts", "strong-wind-ground-effect"])
def test_motion_bound_holds_for_drones_blown_and_falling(air):
    # drones held, then cut and blown down onto the ground: over every tick each one moves
    # less than either bound's reach (without the sphere)
    spec = MissionSpec(city=two_towers(), disturbance=air)
    world = build_world(spec, WorldConfig(n_agents=4, seed=1))
    world.start_positions[:] = [[4.0, 25.0, 9.0], [9.0, 25.0, 9.0], [34.0, 15.0, 9.0], [34.0, 24.0, 9.0]]
    sim = Simulation(world, Scripted(world.start_positions.copy()), Cut(CascadeController(), after=10 * 25),
                     rng=np.random.default_rng(0), contact_gate=False)
    sim.reset()
    a_max = max_acceleration(2.0, air)
    k = world.rotors.drag_per_mass
    assert np.isclose(k, 0.5 * 1.225 * 1.0 * 1.0 / 2.0)   # rho Cd A_top / 2 over the 2 kg mass
    moved_most, drag_smaller, speed_smallest = 0.0, 0, 0
    for _ in range(40):
        pos, vel = world.positions.copy(), world.velocities.copy()
        by_wind, by_drag, by_speed = pushed(vel, world.rotors.wind_ahead(spec.steps_per_tick), a_max, k)
        sim.step()
        moved = np.linalg.norm(world.positions - pos, axis=1)
        still = np.linalg.norm(vel, axis=1) * TICK + 0.5 * a_max * TICK ** 2 + SLACK
        for bound in (by_wind, by_drag, by_speed):
            assert (moved <= still + bound).all()
        moved_most = max(moved_most, float((moved / (still + np.minimum(np.minimum(by_wind, by_drag), by_speed))).max()))
        drag_smaller += int((by_drag < by_wind).sum())
        speed_smallest += int((by_speed < np.minimum(by_wind, by_drag)).sum())
    assert moved_most > 0.3 and drag_smaller > 40        # no bound is vacuous, the drag's is used
    if air.wind_speed < 10.0:
        # falling drones outrun a 4 m/s wind (never a 20 m/s one): the ground speed's is used
        assert speed_smallest > 10
    if air.ground_effect:
        assert np.isclose(a_max, (2.0 * GROUND_EFFECT_MAX + 1.0) * 9.81)
        assert np.isclose(GROUND_EFFECT_MAX, float(ground_effect_ratio(0.0, 0.2)))  # the law's held maximum


def test_a_drone_marked_clear_is_out_of_reach_of_everything():
    # an independent check of the bound: exact distances from shapely, per drone, in random wind
    city = two_towers()
    field = ClearanceField(city)
    rng = np.random.default_rng(7)
    n = 4000
    pos = np.column_stack([rng.uniform(-1, 41, n), rng.uniform(-1, 31, n), rng.uniform(-0.5, 16, n)])
    vel = rng.normal(0.0, 3.0, (n, 3))
    w0 = rng.normal(0.0, 3.0, (n, 3))
    jumps = rng.exponential(1.0, n)
    largest = np.linalg.norm(w0, axis=1) + rng.exponential(1.0, n)
    wind = np.column_stack([w0, np.linalg.norm(w0, axis=1) + largest + jumps, jumps, largest])
    wind[: n // 4] = 0.0                                    # a quarter in still air
    sphere, k = 0.73, 0.306
    clear = np.zeros(n, dtype=bool)
    # one drone at a time, so pairs do not interfere with the building test
    for i in range(n):
        out = np.zeros(1, dtype=bool)
        clear_of_contact(pos[i:i + 1], vel[i:i + 1], TICK, sphere, field.distance, field.tallest, field.res, NEAR,
                         out, A_MAX, wind[i:i + 1], k, np.empty(1))
        clear[i] = out[0]
    reach = (sphere + np.linalg.norm(vel, axis=1) * TICK + 0.5 * A_MAX * TICK ** 2 + SLACK
             + np.min(pushed(vel, wind, A_MAX, k), axis=0))
    points = shapely.points(pos[:, 0], pos[:, 1])
    for b in city.buildings:
        horizontal = shapely.distance(b.polygon, points)
        # a building is out of reach when the grown sphere is beside it or above its roof
        out_of_reach = (horizontal > reach) | (pos[:, 2] - reach > b.height)
        assert out_of_reach[clear].all()
    assert (pos[clear, 2] > reach[clear]).all()            # and off the ground
    assert 0.3 < clear.mean() < 0.95                        # neither always nor never
    assert clear[: n // 4].mean() > clear[n // 4:].mean()   # the wind does widen the reach


def test_close_pairs_are_never_clear():
    field = ClearanceField(City("empty", (40.0, 30.0), ()))
    pos = np.array([[10.0, 10.0, 8.0], [11.7, 10.0, 8.0], [30.0, 20.0, 8.0]])   # spheres + reach overlap
    out = np.zeros(3, dtype=bool)
    clear_of_contact(pos, np.zeros((3, 3)), TICK, 0.73, field.distance, field.tallest, field.res, NEAR, out, A_MAX, np.zeros((len(out), 6)), 0.306, np.empty(len(out)))
    assert out.tolist() == [False, False, True]
    # at speed, the reach grows: a pair 3.5 m apart closing at 10 m/s each may touch within a tick
    pos = np.array([[10.0, 10.0, 8.0], [13.5, 10.0, 8.0]])
    vel = np.array([[10.0, 0.0, 0.0], [-10.0, 0.0, 0.0]])
    out = np.zeros(2, dtype=bool)
    clear_of_contact(pos, vel, TICK, 0.73, field.distance, field.tallest, field.res, NEAR, out, A_MAX, np.zeros((len(out), 6)), 0.306, np.empty(len(out)))
    assert not out.any()
