"""Contact gating: drones that cannot touch anything skip the collision pass, and nothing changes."""

import numpy as np
import pytest
import shapely

from controllers import CascadeController
from urbansim.city import Building, City
from urbansim.clearance import (A_MAX, GROUND_EFFECT_MAX, MAX_CELLS, NEAR, SLACK, ClearanceField,
                                bodies_within_reach, clear_of_contact, max_acceleration, pairs_within_reach,
                                static_body_boxes)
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


# -- the kernels against the rules written out --------------------------------------------
G = 9.81


def test_the_documented_numbers_and_the_acceleration_bound():
    assert (SLACK, NEAR, MAX_CELLS) == (0.05, 3.0, 1_000_000) and A_MAX == 3.0 * G
    assert GROUND_EFFECT_MAX == pytest.approx(4.0 / 3.0, rel=1e-15)   # at half a rotor radius
    assert max_acceleration(2.0) == 3.0 * G and max_acceleration(3.5) == 4.5 * G
    assert max_acceleration(2.0, DisturbanceSpec(ground_effect=True)) == pytest.approx((2.0 * 4.0 / 3.0 + 1.0) * G)
    assert max_acceleration(2.0, DisturbanceSpec(ground_effect=False, wind_speed=5.0)) == 3.0 * G


@pytest.mark.parametrize("res", [0.5, 1.3])
def test_the_field_bounds_every_point_of_each_cell_by_brute_force(res):
    city = City("three", (20.0, 14.0), (
        Building(((3.0, 3.0), (7.0, 3.0), (7.0, 6.0), (3.0, 6.0)), 9.0),
        Building(((11.0, 2.0), (15.0, 4.0), (12.0, 8.0)), 5.0),
        Building(((4.0, 9.0), (8.0, 9.0), (8.0, 12.5), (4.0, 12.5)), 14.0)))
    field = ClearanceField(city, res=res)
    nx, ny = field.distance.shape
    assert (nx, ny) == (int(np.ceil(20.0 / res)), int(np.ceil(14.0 / res))) and field.res == res
    half_diag = res * np.sqrt(0.5)
    for i in range(nx):
        for j in range(ny):
            centre = shapely.Point((i + 0.5) * res, (j + 0.5) * res)
            near = [b.height for b in city.buildings if b.polygon.distance(centre) <= NEAR + half_diag]
            distance = min(b.polygon.distance(centre) for b in city.buildings) - half_diag
            assert field.distance[i, j] == pytest.approx(distance, abs=1e-12)
            assert field.tallest[i, j] == max(near, default=0.0)
    empty = ClearanceField(City("empty", (20.0, 14.0), ()), res=res)
    assert np.isinf(empty.distance).all() and not empty.tallest.any()
    # a map of more cells than MAX_CELLS gets cells just large enough
    big = ClearanceField(City("big", (3000.0, 2000.0), ()), res=0.5)
    assert big.res == pytest.approx(np.sqrt(3000.0 * 2000.0 / MAX_CELLS)) and big.distance.size <= MAX_CELLS + 4000


def plain_clear(pos, vel, wind, sphere, field, a_max, k, tick=TICK):
    """Each drone's reach (the still-air reach, plus the smallest of the three wind bounds,
    integrated numerically) and whether it is clear: off the ground, on the map, beside every
    footprint or above every roof within NEAR, and off every other drone's grown sphere."""
    by_wind, by_drag, by_speed = pushed(vel, wind, a_max, k)
    by_speed = np.where(wind[:, 5] > 0.0, by_speed, np.inf)
    reach = (sphere + np.linalg.norm(vel, axis=1) * tick + 0.5 * a_max * tick ** 2 + SLACK
             + np.minimum(np.minimum(by_wind, by_drag), by_speed))
    nx, ny = field.distance.shape
    clear = np.zeros(len(pos), dtype=bool)
    for i, (x, y, z) in enumerate(pos):
        cx, cy = (int(x / field.res) if x > 0 else -1), (int(y / field.res) if y > 0 else -1)
        if z - reach[i] > 0 and 0 <= cx < nx and 0 <= cy < ny:
            clear[i] = field.distance[cx, cy] > reach[i] or (reach[i] <= NEAR
                                                              and z - reach[i] > field.tallest[cx, cy])
    gap = np.linalg.norm(pos[:, None] - pos[None], axis=2) - reach[:, None] - reach[None]
    np.fill_diagonal(gap, np.inf)
    return reach, clear & (gap > 0).all(axis=1)


@pytest.mark.parametrize("seed", range(4))
def test_the_kernel_is_the_documented_rule(seed):
    city = two_towers()
    field = ClearanceField(city)
    rng = np.random.default_rng(seed)
    n = 300
    pos = np.column_stack([rng.uniform(-1, 41, n), rng.uniform(-1, 31, n), rng.uniform(-0.5, 16, n)])
    vel = rng.normal(0.0, 3.0, (n, 3)) * rng.uniform(0.0, 1.0, (n, 1))
    w0 = rng.normal(0.0, 3.0, (n, 3))
    jumps = rng.exponential(1.0, n)
    largest = np.linalg.norm(w0, axis=1) + rng.exponential(1.0, n)
    wind = np.column_stack([w0, np.linalg.norm(w0, axis=1) + largest + jumps, jumps, largest])
    wind[: n // 4] = 0.0
    wind[n // 4: n // 3, 5] = 0.0                     # a largest wind of 0: no ground-speed bound
    pos[:4] = [[12.0, 12.0, 14.0], [16.0, 12.0, 14.5], [12.0, 18.0, 15.0], [16.0, 18.0, 13.6]]   # over the roof
    vel[:4] = 0.0
    sphere, k, a_max = 0.73, [0.306, 0.05, 2.0][seed % 3], A_MAX * [1.0, 1.4][seed % 2]
    want_reach, want_clear = plain_clear(pos, vel, wind, sphere, field, a_max, k)
    clear, reach = np.zeros(n, dtype=bool), np.empty(n)
    clear_of_contact(pos, vel, TICK, sphere, field.distance, field.tallest, field.res, NEAR, clear, a_max, wind, k,
                     reach)
    assert np.allclose(reach, want_reach, rtol=1e-7, atol=0)
    assert np.array_equal(clear, want_clear), np.flatnonzero(clear != want_clear)
    assert 0.1 < clear.mean() < 0.9 and clear[:4].any()   # some clear above the roof


def test_a_reach_that_is_not_finite_is_never_clear_and_off_the_map_is_never_clear():
    field = ClearanceField(City("empty", (40.0, 30.0), ()))
    pos = np.array([[20.0, 15.0, 10.0], [-0.2, 5.0, 10.0], [40.2, 15.0, 10.0], [10.0, -0.1, 10.0],
                    [20.0, 30.1, 10.0], [0.0, 25.0, 10.0], [30.0, 0.0, 10.0]])   # each far from the others
    out, reach = np.zeros(7, dtype=bool), np.empty(7)
    clear_of_contact(pos, np.zeros((7, 3)), TICK, 0.73, field.distance, field.tallest, field.res, NEAR, out, A_MAX,
                     np.zeros((7, 6)), 0.306, reach)
    assert out.tolist() == [True, False, False, False, False, False, False]
    clear_of_contact(pos[:1], np.full((1, 3), np.inf), TICK, 0.73, field.distance, field.tallest, field.res, NEAR,
                     out[:1], A_MAX, np.zeros((1, 6)), 0.306, reach[:1])
    assert not out[0] and np.isinf(reach[0])


def _box_distance(p, lo, hi):
    return np.linalg.norm(np.maximum(np.maximum(lo - p, 0.0), p - hi))


@pytest.mark.parametrize("seed", range(3))
def test_pairs_and_bodies_within_reach_are_counted_by_brute_force(seed):
    rng = np.random.default_rng(seed)
    n, m = 30, 25
    pos = rng.uniform(0.0, 20.0, (n, 3))
    reach = rng.uniform(0.5, 3.0, n)
    if seed == 2:
        reach[[3, 17]] = np.inf
    collide = rng.random(n) < 0.7
    lo = rng.uniform(0.0, 18.0, (m, 3))
    hi = lo + rng.uniform(0.2, 4.0, (m, 3))
    pairs = 0
    for i in np.flatnonzero(collide):
        pairs += sum(1 for j in np.flatnonzero(collide) if j > i
                     and not np.linalg.norm(pos[i] - pos[j]) > reach[i] + reach[j])
        pairs += m if np.isinf(reach[i]) else sum(_box_distance(pos[i], lo[g], hi[g]) <= reach[i] for g in range(m))
    assert pairs_within_reach(pos, reach, collide, lo, hi) == pairs
    out = np.zeros(m, dtype=bool)
    bodies_within_reach(pos, reach, collide, lo, hi, out)
    if np.isinf(reach[collide]).any():
        assert out.all()
    else:
        want = [any(_box_distance(pos[i], lo[b], hi[b]) <= reach[i] for i in np.flatnonzero(collide)) for b in range(m)]
        assert out.tolist() == want and 0 < sum(want) < m
    # a drone inside a box is at distance 0 from it, and one exactly at its reach counts
    inside = np.array([[1.0, 1.0, 1.0], [5.0, 0.5, 0.5]])
    boxes_lo, boxes_hi = np.zeros((1, 3)), np.full((1, 3), 2.0)
    assert pairs_within_reach(inside, np.array([0.1, 3.0]), np.array([True, True]), boxes_lo, boxes_hi) == 2
    assert pairs_within_reach(inside[1:], np.array([2.9]), np.array([True]), boxes_lo, boxes_hi) == 0
    touched = np.zeros(1, dtype=bool)
    bodies_within_reach(inside[1:], np.array([3.0]), np.array([True]), boxes_lo, boxes_hi, touched)
    assert touched[0]
    bodies_within_reach(inside[1:], np.array([2.9]), np.array([True]), boxes_lo, boxes_hi, touched)
    assert not touched[0]


def test_a_drone_exactly_at_its_reach_from_a_footprint_or_a_roof_is_not_clear():
    """The rule's two building tests are strict: with a reach of exactly 0.5 m (a 0.45 m
    sphere, still, no acceleration), a cell 0.5 m from every footprint, or a roof 0.5 m below
    the drone less the reach, leaves the drone in."""
    distance = np.full((8, 8), 0.5)
    tallest = np.full((8, 8), 12.0)
    pos = np.array([[1.0, 1.0, 12.5], [3.0, 3.0, 12.5000001], [5.0, 5.0, 20.0], [7.0, 7.0, 12.5]])
    out, reach = np.zeros(4, dtype=bool), np.empty(4)
    distance[7, 7] = 0.5000001
    clear_of_contact(pos, np.zeros((4, 3)), TICK, 0.45, distance, tallest, 1.0, NEAR, out, 0.0, np.zeros((4, 6)),
                     0.306, reach)
    assert reach.tolist() == [0.5] * 4
    assert out.tolist() == [False, True, True, True]
    # and the ground and the pair tests: exactly its reach above the ground, exactly the two
    # reaches apart, is in
    distance[:] = 10.0
    pos = np.array([[1.5, 1.5, 0.5], [1.5, 4.5, 0.5000001], [4.5, 4.5, 9.0], [5.5, 4.5, 9.0], [7.5, 7.5, 9.0]])
    out, reach = np.zeros(5, dtype=bool), np.empty(5)
    clear_of_contact(pos, np.zeros((5, 3)), TICK, 0.45, distance, tallest, 1.0, NEAR, out, 0.0, np.zeros((5, 6)),
                     0.306, reach)
    assert out.tolist() == [False, True, False, False, True]
    two = np.array([[0.0, 0.0, 5.0], [3.0, 0.0, 5.0]])
    assert pairs_within_reach(two, np.array([1.0, 2.0]), np.array([True, True]), np.zeros((0, 3)),
                              np.zeros((0, 3))) == 1


STATIC_XML = """
<mujoco>
  <asset>
    <mesh name="prism" vertex="0 0 0  3 0 0  0 3 0  0 0 2  3 0 2  0 3 2"/>
  </asset>
  <worldbody>
    <geom name="ground" type="plane" size="50 50 0.1"/>
    <body name="tower" pos="5 5 0">
      <geom name="wall" type="box" size="1 2 3" pos="0 0 3" margin="0.1"/>
      <geom name="roof_mark" type="box" size="0.5 0.5 0.1" pos="0 0 6.2" contype="0" conaffinity="0"/>
      <geom name="sign" type="box" size="0.2 0.2 0.2" pos="2 0 1" contype="0" conaffinity="2"/>
    </body>
    <body name="slab" pos="12 0 0" euler="0 0 90">
      <geom name="slab_geom" type="box" size="3 1 0.5" pos="1 0 0.5" contype="2" conaffinity="0"/>
    </body>
    <body name="wedge" pos="40 10 0">
      <geom name="wedge_geom" type="mesh" mesh="prism"/>
    </body>
    <body name="ghost" pos="20 0 0">
      <geom name="ghost_geom" type="box" size="1 1 1" contype="0" conaffinity="0"/>
    </body>
    <body name="crane" mocap="true" pos="30 0 5">
      <geom name="hook" type="box" size="0.5 0.5 0.5"/>
    </body>
    <body name="drone" pos="0 20 4">
      <freejoint/>
      <geom name="hull" type="box" size="0.5 0.5 0.15"/>
    </body>
  </worldbody>
</mujoco>
"""


def test_static_boxes_are_the_colliding_geoms_of_the_bodies_welded_to_the_world():
    import mujoco

    from urbansim.clearance import static_geom_boxes

    model = mujoco.MjModel.from_xml_string(STATIC_XML)

    def geom(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)

    def body(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)

    geoms, lo, hi = static_geom_boxes(model)
    # the wall and the sign (either flag set) and the slab; not the ground, the mark, the
    # ghost body, the mocap crane or the drone
    assert geoms.tolist() == [geom("wall"), geom("sign"), geom("slab_geom"), geom("wedge_geom")]
    # the wedge: MuJoCo holds a mesh in its inertia frame, turned, with its box off centre;
    # the world box of that box's eight corners, which holds the prism [40, 43] x [10, 13] x [0, 2]
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    w = geom("wedge_geom")
    centre, half = model.geom_aabb[w, :3], model.geom_aabb[w, 3:]
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    corners = data.geom_xpos[w] + (centre + signs * half) @ data.geom_xmat[w].reshape(3, 3).T
    wedge_lo, wedge_hi = corners.min(axis=0), corners.max(axis=0)
    assert (wedge_lo <= [40.0, 10.0, 1e-9]).all() and (wedge_hi >= [43.0 - 1e-6, 13.0 - 1e-6, 2.0 - 1e-9]).all()
    # the wall: centred (5, 5, 3), half sizes (1, 2, 3) grown by its 0.1 m margin; the slab
    # turned a quarter about z: its local x offset of 1 m lies along world y
    assert np.allclose(lo, [[3.9, 2.9, -0.1], [6.8, 4.8, 0.8], [11.0, -2.0, 0.0], wedge_lo], atol=1e-9)
    assert np.allclose(hi, [[6.1, 7.1, 6.1], [7.2, 5.2, 1.2], [13.0, 4.0, 1.0], wedge_hi], atol=1e-9)
    bodies, blo, bhi = static_body_boxes(model)
    assert bodies.tolist() == [body("tower"), body("slab"), body("wedge")]
    # a body's box covers its colliding geoms only (not the roof mark)
    assert np.allclose(blo, [[3.9, 2.9, -0.1], [11.0, -2.0, 0.0], wedge_lo], atol=1e-9)
    assert np.allclose(bhi, [[7.2, 7.1, 6.1], [13.0, 4.0, 1.0], wedge_hi], atol=1e-9)


def test_a_gate_assumes_a_two_to_one_drone_in_still_air_unless_told_and_writes_what_changed():
    from urbansim.clearance import ContactGate

    spec = MissionSpec(city=two_towers())
    world = build_world(spec, WorldConfig(n_agents=3, seed=1, building_tile=12.0))
    gate = ContactGate(world.model, world.city, world.drone_body_ids, world.drone_geom_ids, TICK)
    assert gate.a_max == 3.0 * G and gate.drag_per_mass == np.inf and len(gate.static_ids) >= 2
    gate.reset(True)
    tiles = world.model.body_contype[gate.static_ids].copy()
    assert tiles.all()
    # only one tile needed: the other is switched out, and switched back when needed again
    gate.static_needed[:] = False
    gate.static_needed[0] = True
    gate._write_static()
    assert world.model.body_contype[gate.static_ids].tolist() == [tiles[0]] + [0] * (len(tiles) - 1)
    gate.static_needed[:] = True
    gate._write_static()
    assert np.array_equal(world.model.body_contype[gate.static_ids], tiles)
    assert np.array_equal(world.model.body_conaffinity[gate.static_ids], tiles)
    gate.static_needed[:] = False
    gate._write_static()
    assert not world.model.body_contype[gate.static_ids].any()
    assert not world.model.body_conaffinity[gate.static_ids].any()
    # a reset puts every tile back, whatever the last episode left out; a drone released
    # before the first update leaves alone
    gate.reset(True)
    assert np.array_equal(world.model.body_contype[gate.static_ids], tiles)
    gate.release(np.array([True, False, False]))
    assert world.model.geom_contype[world.drone_geom_ids].tolist() == [0, 1, 1]
    assert gate.field.res == 0.5   # the field's default cell


def test_a_gate_switches_hulls_out_and_back_and_counts_the_pairs_that_can_touch():
    from urbansim.clearance import ContactGate, static_geom_boxes

    spec = MissionSpec(city=two_towers())
    # one tile for both towers: the world's first body after it holds two geoms, the world one
    world = build_world(spec, WorldConfig(n_agents=3, seed=1, building_tile=50.0))
    model = world.model
    gate = ContactGate(model, world.city, world.drone_body_ids, world.drone_geom_ids, TICK)
    assert gate.possible_pairs() == 0
    gate.reset(True)
    hulls = world.drone_geom_ids
    static_geoms = len(static_geom_boxes(model)[0])
    # no wind known: every drone stays in, and every pair can touch
    still = np.array([[5.0, 25.0, 8.0], [20.0, 27.0, 8.0], [35.0, 25.0, 8.0]])
    gate.update(still, np.zeros((3, 3)), None)
    assert not gate.clear.any() and model.geom_contype[hulls].all() and model.body_contype[world.drone_body_ids].all()
    assert gate.possible_pairs() == 3 * 1 + 3 + 3 * static_geoms   # the ground, each pair, each static geom
    assert not model.opt.disableflags & int(mujoco_contact_bit())
    # still air, far apart, high above the open: all out, and the collision pass off
    gate.update(still, np.zeros((3, 3)), np.zeros((3, 6)))
    assert gate.clear.all() and gate.possible_pairs() == 0
    assert not model.geom_contype[hulls].any() and not model.geom_conaffinity[hulls].any()
    assert not model.body_contype[world.drone_body_ids].any()
    assert model.opt.disableflags & int(mujoco_contact_bit())
    # one drone down by the tall tower's wall: it alone is back in, with the ground and what
    # is within its reach
    near = still.copy()
    near[0] = (9.5, 15.0, 4.0)
    gate.update(near, np.zeros((3, 3)), np.zeros((3, 6)))
    assert gate.clear.tolist() == [False, True, True]
    assert model.geom_contype[hulls].tolist() == [1, 0, 0]
    assert model.body_conaffinity[world.drone_body_ids].tolist() == [1, 0, 0]
    _, lo, hi = static_geom_boxes(model)
    within = sum(np.linalg.norm(np.maximum(np.maximum(lo[g] - near[0], 0.0), near[0] - hi[g])) <= gate.reach[0]
                 for g in range(len(lo)))
    assert gate.possible_pairs() == 1 + within and within >= 1
    assert not model.opt.disableflags & int(mujoco_contact_bit())
    # a drone released for good stays out
    gate.release(np.array([True, False, False]))
    assert model.geom_contype[hulls].tolist() == [0, 0, 0]


def mujoco_contact_bit():
    import mujoco

    return mujoco.mjtDisableBit.mjDSBL_CONTACT


def _clearance_under_boundscheck():
    """The kernels on drones on, at and past every edge of the map, for run_under_boundscheck."""
    field = ClearanceField(two_towers())
    pos = np.array([[20.0, 15.0, 8.0], [39.9, 29.9, 8.0], [40.0, 15.0, 8.0], [20.0, 30.0, 8.0], [40.3, 30.3, 8.0],
                    [-0.3, 15.0, 8.0], [20.0, -0.3, 8.0], [0.0, 0.0, 8.0]])
    out, reach = np.zeros(len(pos), dtype=bool), np.empty(len(pos))
    clear_of_contact(pos, np.zeros_like(pos), TICK, 0.73, field.distance, field.tallest, field.res, NEAR, out, A_MAX,
                     np.zeros((len(pos), 6)), 0.306, reach)
    lo, hi = np.zeros((2, 3)), np.ones((2, 3))
    touched = np.zeros(2, dtype=bool)
    bodies_within_reach(pos, reach, ~out, lo, hi, touched)
    return [out.tolist(), int(pairs_within_reach(pos, reach, ~out, lo, hi)), touched.tolist()]


def test_the_kernels_index_in_bounds_at_the_maps_edges():
    from tests.helpers import run_under_boundscheck

    assert run_under_boundscheck("test_clearance", "_clearance_under_boundscheck") == _clearance_under_boundscheck()
