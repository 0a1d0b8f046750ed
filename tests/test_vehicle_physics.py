"""The vehicle's physics through the rotor bank alone (no controller): hover, free fall,
motor lag and yaw torque against the parameters in assets/quadrotor.xml."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from helpers import run_under_boundscheck
from urbansim.city import City
from urbansim.disturbance import DisturbanceSpec
from urbansim.vehicle import GRAVITY
from urbansim.world import WorldConfig, build_world, park_positions
from urbansim.spec import MissionSpec, SensingSpec

OPEN = City("open", (100.0, 100.0), ())


def _world(air=False, **kw):
    """One drone over an open map; `air`: the air kernel runs (a noisy estimate, still air)."""
    disturbance = DisturbanceSpec(estimation_noise=air)
    spec = MissionSpec(city=OPEN, sensing=SensingSpec(altitude=10.0), disturbance=disturbance)
    return build_world(spec, WorldConfig(n_agents=1, **kw))


def _fly(world, command, steps):
    z = np.empty(steps)
    for k in range(steps):
        world.rotors.apply(command)
        mujoco.mj_step(world.model, world.data)
        z[k] = world.qpos[0, 2]
    return z


def test_thrust_equal_to_weight_holds_altitude():
    w = _world()
    z0 = w.qpos[0, 2]
    command = np.full((1, 4), w.vehicle.weight / 4)
    z = _fly(w, command, int(2.0 / w.timestep))
    assert np.abs(z - z0).max() < 0.01
    assert np.abs(w.qpos[0, 3:7] - (1, 0, 0, 0)).max() < 1e-9


def test_zero_thrust_falls_with_g():
    # drag off: the inertia-box drag at the ~10 m/s reached in 1 s is a large share of the
    # weight, so with it on the fall would not be a test of gravity and mass alone
    w = _world(drag=False)
    w.rotors.reset(0.0)  # thrust already zero: no motor lag tail
    z0 = w.qpos[0, 2]
    dt = w.timestep
    steps = int(round(1.0 / dt))
    z = _fly(w, np.zeros((1, 4)), steps)
    t = (np.arange(steps) + 1) * dt
    drop = z0 - z
    assert drop[-1] == pytest.approx(0.5 * GRAVITY * t[-1] ** 2, rel=0.01)
    c2 = np.polyfit(t, z, 2)[0]  # z = z0 - g t^2 / 2 (plus the integrator's O(dt) term in t)
    assert -2 * c2 == pytest.approx(GRAVITY, rel=0.01)


def test_thrust_step_reaches_63_percent_at_motor_time_constant():
    # drag off so the body acceleration below is thrust and gravity alone (at the 0.5 m/s
    # reached here drag is already ~0.03 m/s^2)
    w = _world(drag=False)
    tau = w.vehicle.motor_time_constant
    t0 = w.vehicle.hover_rotor_thrust
    t1 = t0 + 2.0
    dt = w.timestep
    command = np.full((1, 4), t1)
    steps = int(round(5 * tau / dt))
    frac = np.empty(steps + 1)
    frac[0] = 0.0
    accel = np.empty(steps)
    for k in range(steps):
        w.rotors.apply(command)
        mujoco.mj_step(w.model, w.data)
        frac[k + 1] = (w.rotors.thrust[0, 0] - t0) / (t1 - t0)
        accel[k] = w.data.qacc[2]
    times = np.arange(steps + 1) * dt
    crossing = float(np.interp(1 - math.exp(-1), frac, times))
    assert crossing == pytest.approx(tau, rel=0.02)
    # the body feels exactly that thrust: a = (sum of rotor thrusts) / m - g
    expected = 4 * (t0 + (t1 - t0) * frac[1:]) / w.vehicle.mass - GRAVITY
    assert np.abs(accel - expected).max() < 1e-6


def test_yaw_torque_sign_and_magnitude():
    w = _world()
    v = w.vehicle
    delta = 1.0
    spin = np.array(v.rotor_spin)
    # counter-clockwise rotors (spin +1) faster, clockwise slower: same total thrust
    thrust = v.hover_rotor_thrust + delta * spin
    w.rotors.reset(0.0)
    w.rotors.thrust[:] = thrust
    command = thrust[None, :].copy()
    steps = 10
    for _ in range(steps):
        w.rotors.apply(command)
        mujoco.mj_step(w.model, w.data)
    alpha = w.qvel[0, 5] / (steps * w.timestep)
    tau_z = float(v.allocation_matrix()[3] @ thrust)
    assert tau_z == pytest.approx(-4 * v.yaw_moment_per_thrust * delta)  # CCW rotors twist the body clockwise
    assert alpha < 0
    assert alpha == pytest.approx(tau_z / v.inertia[2], rel=0.01)
    # and nothing else moves: no roll/pitch torque, no net extra thrust
    assert np.abs(w.qvel[0, 3:5]).max() < 1e-9


@pytest.mark.parametrize("axis,area", [(0, 1.0 * 0.3), (1, 1.0 * 0.3), (2, 1.0 * 1.0)])
def test_quadratic_drag_decelerates_a_coasting_drone_as_the_analytic_solution(axis, area):
    # hover thrust cancels gravity; the only other force is drag, m dv/dt = -k v^2 with
    # k = 0.5 rho Cd A, whose solution is v(t) = v0 / (1 + k v0 t / m)
    world = _world()
    params = world.vehicle
    world.qvel[0, axis] = 5.0
    hover = np.full((1, 4), params.hover_rotor_thrust)
    seconds = 2.0
    _fly(world, hover, int(round(seconds / world.timestep)))
    k = 0.5 * 1.225 * params.drag_coefficient * area
    expected = 5.0 / (1 + k * 5.0 * seconds / params.mass)
    assert world.qvel[0, axis] == pytest.approx(expected, rel=0.01)
    assert expected < 4.0  # the effect is large enough to be seen


def test_no_drag_when_switched_off():
    world = _world(drag=False)
    world.qvel[0, 0] = 5.0
    _fly(world, np.full((1, 4), world.vehicle.hover_rotor_thrust), 500)
    assert world.qvel[0, 0] == pytest.approx(5.0, abs=1e-9)
    # nor the rate damping: a spinning drone feels only its rotors' torque (none at equal thrusts)
    world.qvel[0, 3:] = (0.5, -0.4, 0.3)
    world.rotors.apply(np.full((1, 4), world.vehicle.hover_rotor_thrust))
    assert np.abs(world.xfrc[0, 3:]).max() < 1e-12


def test_thrust_never_exceeds_the_rotor_limit_whatever_is_commanded():
    # any controller (or a raw thrust action) may ask for more than the rotors make: the
    # bank clamps each rotor to [0, max], so the climb is that of four rotors at their limit
    w = _world(drag=False)
    v = w.vehicle
    limit = v.max_rotor_thrust
    command = np.array([[10 * limit, 1e6, 3 * limit, -5 * limit]])
    seen = []
    for _ in range(int(round(0.5 / w.timestep))):
        w.rotors.apply(command)
        mujoco.mj_step(w.model, w.data)
        seen.append(w.rotors.thrust[0].copy())
    seen = np.array(seen)
    assert seen.max() <= limit + 1e-12 and seen.min() >= 0.0
    assert seen[-1, :3] == pytest.approx(limit, rel=1e-3)  # the lag has long settled on the limit
    # the body feels the clamped thrusts and nothing more: every rotor at the limit climbs at
    # 4 T_max / m - g, whatever the command above it
    w = _world(drag=False)
    w.rotors.reset(limit)
    for _ in range(10):
        w.rotors.apply(np.full((1, 4), 50 * limit))
        mujoco.mj_step(w.model, w.data)
    assert w.data.qacc[2] == pytest.approx(4 * limit / v.mass - GRAVITY, rel=1e-6)


@pytest.mark.parametrize("air", [False, True])
def test_rotor_bank_faults_cut_only_the_faulty_drone_and_say_why(air):
    from urbansim import actuation as a

    spec = MissionSpec(city=OPEN, sensing=SensingSpec(altitude=10.0), disturbance=DisturbanceSpec(estimation_noise=air))
    w = build_world(spec, WorldConfig(n_agents=5))
    hover = w.vehicle.hover_rotor_thrust
    command = np.full((5, 4), hover)
    command[0, 3] = np.nan                      # 0: a non-finite command (the last rotor's)
    w.qvel[1, 0] = 1e9                          # 1: a diverged state: parked at rest, level
    w.qvel[1, 5] = 3.0
    w.qpos[1, 3:7] = (0.5, 0.5, 0.5, 0.5)
    w.qpos[2, 0] = 1e4                          # 2: outside the world box
    w.qvel[3, 1] = a.MAX_SPEED + 1.0            # 3: faster than any flight
    w.qvel[[0, 2]] = np.arange(1.0, 13.0).reshape(2, 6) / 10.0   # the cut drones in motion
    park = park_positions(spec, 5)[1]
    w.xfrc[:] = 7.0                             # whatever was there: a cut drone feels nothing
    qpos, qvel = w.qpos.copy(), w.qvel.copy()
    w.rotors.apply(command)
    others = [0, 2, 3, 4]   # parking drone 1 leaves every other drone's state as it was
    assert np.array_equal(w.qpos[others], qpos[others]) and np.array_equal(w.qvel[others], qvel[others])
    assert w.rotors.fault.tolist() == [a.FAULT_COMMAND, a.FAULT_STATE, a.FAULT_OUTSIDE, a.FAULT_SPEED, a.FAULT_NONE]
    assert w.rotors.failed.tolist() == [True, True, True, True, False]
    assert (w.rotors.thrust[:4] == 0).all() and (w.xfrc[:4] == 0).all()
    np.testing.assert_array_equal(w.qpos[1, :3], park)
    np.testing.assert_array_equal(w.qpos[1, 3:], [1, 0, 0, 0])
    assert (w.qvel[1] == 0).all()
    # the healthy drone's rotors hold hover, its wrench is its weight, the impulse counts it
    assert w.rotors.thrust[4] == pytest.approx(hover)
    assert w.xfrc[4, 2] == pytest.approx(w.vehicle.weight) and np.abs(w.xfrc[4, [0, 1, 3, 4, 5]]).max() < 1e-9
    assert w.rotors.impulse[4] == pytest.approx(w.vehicle.weight * w.timestep)
    # a cut drone stays cut, a fixed command changes nothing
    w.rotors.apply(np.full((5, 4), hover))
    assert w.rotors.failed[:4].all() and (w.rotors.thrust[:4] == 0).all()
    w.rotors.reset(hover)
    assert not w.rotors.failed.any() and (w.rotors.impulse == 0).all()
    assert (w.xfrc == 0).all()


@pytest.mark.parametrize("where, value, fault", [
    (("qpos", 6), 1e9, "FAULT_STATE"),          # the quaternion's last component too
    (("qpos", 0), 1e8, "FAULT_STATE"),          # 1e8 is diverged already (else: outside)
    (("qvel", 2), -1e8, "FAULT_STATE"),
    (("qvel", 5), -1e9, "FAULT_STATE"),
    (("qpos", 1), -20.0, "FAULT_OUTSIDE"),      # past each face of the world box
    (("qpos", 1), 120.0, "FAULT_OUTSIDE"),
    (("qpos", 0), -20.0, "FAULT_OUTSIDE"),
    (("qpos", 2), 500.0, "FAULT_OUTSIDE"),
    (("qpos", 2), -2.0, "FAULT_OUTSIDE"),
    (("qvel", 1), -61.0, "FAULT_SPEED"),        # too fast along any axis, either way
    (("qvel", 2), -61.0, "FAULT_SPEED"),
    (("qvel", 0), 61.0, "FAULT_SPEED"),
    (("qvel", 0), -61.0, "FAULT_SPEED"),
    (("qvel", 1), 59.0, "FAULT_NONE"),
    (("qvel", 0), 60.0, "FAULT_NONE"),          # at the limit is not past it
    (("qvel", 2), -99999999.5, "FAULT_SPEED"),  # just below 1e8 is not yet diverged
    (("qpos", 2), -1.0, "FAULT_NONE"),          # on the box's floor is still inside
    (("qpos", 0), -3.0, "FAULT_NONE"),          # past the map edge but within the box's 5 m margin
    (("qpos", 1), -3.0, "FAULT_NONE"),
    (("qpos", 0), 103.0, "FAULT_NONE"),
    (("qpos", 1), 103.0, "FAULT_NONE"),
])
@pytest.mark.parametrize("air", [False, True])
def test_each_fault_is_caught_on_each_axis(where, value, fault, air):
    from urbansim import actuation as a

    w = _world(air=air)
    getattr(w, where[0])[0, where[1]] = value
    w.rotors.apply(np.full((1, 4), w.vehicle.hover_rotor_thrust))
    assert w.rotors.fault[0] == getattr(a, fault)


@pytest.mark.parametrize("air", [False, True])
@pytest.mark.parametrize("face", range(6))
def test_a_drone_exactly_on_a_face_of_the_world_box_is_still_inside(face, air):
    from urbansim.world import world_box

    w = _world(air=air)
    w.qpos[0, face // 2] = world_box(w.spec, w.config)[face]
    w.rotors.apply(np.full((1, 4), w.vehicle.hover_rotor_thrust))
    assert not w.rotors.failed.any()


def test_drag_acts_in_the_body_frame_of_a_turned_tilted_drone():
    # the wrench the bank writes for a rotated drone, from MuJoCo's own rotation matrix:
    # F = R (-k_b |v_b| v_b + T e_z), v_b = R^T v; torque = R (-c w_b), w_b the body rates
    w = _world()
    v = w.vehicle
    w.rotors.reset(0.0)
    q = np.array([0.8, 0.3, -0.4, 0.5])
    q /= np.linalg.norm(q)
    w.qpos[0, 3:7] = q
    w.qvel[0] = (3.0, -2.0, 1.5, 0.4, -0.7, 0.9)
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, q)
    R = R.reshape(3, 3)
    w.rotors.apply(np.zeros((1, 4)))
    k = 0.5 * 1.225 * v.drag_coefficient * np.asarray(v.face_areas)
    vb = R.T @ w.qvel[0, :3]
    np.testing.assert_allclose(w.xfrc[0, :3], R @ (-k * np.abs(vb) * vb), atol=1e-12)
    np.testing.assert_allclose(w.xfrc[0, 3:], R @ (-v.rotational_damping * w.qvel[0, 3:]), atol=1e-12)


def test_rotor_bank_without_a_world_box_never_calls_a_drone_outside():
    from urbansim.actuation import RotorBank

    w = _world()
    w.qpos[0, :3] = (-1e5, 1e5, -50.0)
    bank = RotorBank(w.vehicle, 1, w.timestep, w.qpos, w.qvel, w.xfrc, np.zeros((1, 3)))
    bank.apply(np.full((1, 4), w.vehicle.hover_rotor_thrust))
    assert not bank.failed.any()


def _reference_rotor_step(vehicle, timestep, qpos, qvel, thrust, command, wind, factor):
    """One drone's rotor step written out plainly: the lagged, clipped thrusts, and the world
    wrench of the (factored) thrusts, the hull's face drag on the air-relative body velocity
    and the rate damping, through MuJoCo's own rotation matrix of the normalised quaternion."""
    alpha = 1.0 - math.exp(-timestep / vehicle.motor_time_constant)
    clipped = np.clip(command, 0.0, vehicle.max_rotor_thrust)
    new_thrust = thrust + alpha * (clipped - thrust)
    total, tau_x, tau_y, tau_z = vehicle.allocation_matrix() @ (new_thrust * factor)
    q = qpos[3:7] / np.linalg.norm(qpos[3:7])
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, q)
    rot = rot.reshape(3, 3)
    face_drag = 0.5 * 1.225 * vehicle.drag_coefficient * np.asarray(vehicle.face_areas)
    v_body = rot.T @ (qvel[:3] - wind)
    force = rot @ (-face_drag * np.abs(v_body) * v_body + (0.0, 0.0, total))
    torque = rot @ (np.array([tau_x, tau_y, tau_z]) - vehicle.rotational_damping * qvel[3:6])
    return new_thrust, np.concatenate([force, torque])


@pytest.mark.parametrize("air", [False, True])
def test_the_rotor_kernel_equals_a_plain_per_drone_reference(air):
    # every drone in its own pose, motion, rotor state and command (some past either limit),
    # the quaternions a little off unit length; in moving air each takes the wind and the
    # thrust factors the air holds for it this step
    from urbansim.actuation import RotorBank
    from urbansim.disturbance import P_FACTOR

    disturbance = DisturbanceSpec(wind_speed=6.0, wind_direction_deg=30.0, turbulence="moderate",
                                  downwash=True, ground_effect=True, estimation_noise=True) if air else DisturbanceSpec()
    spec = MissionSpec(city=OPEN, sensing=SensingSpec(altitude=10.0), disturbance=disturbance)
    n = 6
    w = build_world(spec, WorldConfig(n_agents=n, seed=4))
    # a hull longer than it is wide, so each face has its own drag, and drag constants of its own
    v = dataclasses.replace(w.vehicle, half_size=(0.6, 0.4, 0.15), drag_coefficient=0.8, rotational_damping=0.03)
    xfrc = np.zeros((n, 6))
    bank = RotorBank(v, n, w.timestep, w.qpos, w.qvel, xfrc, np.zeros((n, 3)), air=w.rotors.air)
    rng = np.random.default_rng(11)
    w.qpos[:, :2] = (50.0, 50.0)
    w.qpos[:, 2] = (10.0, 8.5, 0.6, 0.9, 20.0, 12.0)   # a stack (downwash) and two near the ground
    w.qpos[:, 0] += (0.0, 0.3, 10.0, 20.0, 30.0, 40.0)
    q = rng.normal(size=(n, 4))
    w.qpos[:, 3:7] = 1.2 * q / np.linalg.norm(q, axis=1, keepdims=True)
    w.qpos[:2, 3:7] = (1.0, 0.0, 0.0, 0.0)   # the stack level, so its downwash is known to bite
    w.qvel[:] = rng.uniform(-8.0, 8.0, size=(n, 6))
    mujoco.mj_forward(w.model, w.data)
    bank.thrust[:] = rng.uniform(0.0, v.max_rotor_thrust, size=(n, 4))
    for step in range(3):
        before = bank.thrust.copy()
        impulse = bank.impulse.copy()
        command = rng.uniform(-3.0, v.max_rotor_thrust + 3.0, size=(n, 4))
        bank.apply(command)
        assert not bank.failed.any()
        wind = w.wind.copy()
        factor = w.rotors.air.persistent[:, P_FACTOR:P_FACTOR + 4] if air else np.ones((n, 4))
        for i in range(n):
            thrust, wrench = _reference_rotor_step(v, w.timestep, w.qpos[i], w.qvel[i], before[i], command[i],
                                                   wind[i], factor[i])
            np.testing.assert_allclose(bank.thrust[i], thrust, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(xfrc[i], wrench, rtol=1e-9, atol=1e-9)
            # the impulse counts the rotors' effort, before the air's factors
            assert bank.impulse[i] - impulse[i] == pytest.approx(thrust.sum() * w.timestep, rel=1e-12)
    if air:   # the case exercises what it means to: wind on every axis, factors off one both ways
        assert (np.abs(wind) > 1e-3).all()
        assert (factor[1] < 0.999).all() and (factor[2] > 1.001).all() and (factor[3] > 1.0).all()
    bank.reset()   # stopped rotors, no wrench, unless told a thrust to start from
    assert (bank.thrust == 0).all() and (xfrc == 0).all() and (bank.impulse == 0).all()


def test_each_fault_has_a_code_of_its_own_and_a_reason():
    from urbansim import actuation as a
    from urbansim.sim import DOWN_REASONS, FAULT_REASONS

    codes = {name: getattr(a, name) for name in dir(a) if name.startswith("FAULT_")}
    assert len(set(codes.values())) == len(codes) == 9   # none, and eight ways to fail
    assert a.FAULT_NONE == 0 and all(0 < c <= np.iinfo(np.int8).max for n, c in codes.items() if n != "FAULT_NONE")
    assert set(FAULT_REASONS) | set(DOWN_REASONS) == set(codes.values()) - {a.FAULT_NONE}


def test_the_stepping_loop_is_handed_the_air_only_when_it_is_on():
    still, windy = _world(), _world(air=True)
    args, air_args = still.rotors.kernel_arguments, windy.rotors.kernel_arguments
    assert args[-1] is False and air_args[-1] is True
    assert air_args[6] is windy.rotors.air.buffer
    for world, given in ((still, args), (windy, air_args)):   # the live views, not copies
        assert np.shares_memory(given[0], world.data.qpos) and np.shares_memory(given[1], world.data.qvel)
        assert np.shares_memory(given[2], world.data.xfrc_applied) and given[5] is world.rotors.fault


def rotor_bounds_scenarios() -> dict:
    """Both rotor kernels where an index could stray: a diverged drone parked, the last drone
    failed (its wrench cleared), every part of the air on, the wind read ahead; returns the
    wrenches, thrusts, winds and winds ahead of every step, for comparison."""
    out = {}
    for air in (False, True):
        disturbance = (DisturbanceSpec(wind_speed=5.0, turbulence="light", gusts=True, gust_interval=0.2,
                                       estimation_noise=True, downwash=True, ground_effect=True)
                       if air else DisturbanceSpec())
        spec = MissionSpec(city=OPEN, sensing=SensingSpec(altitude=10.0), disturbance=disturbance)
        w = build_world(spec, WorldConfig(n_agents=4, seed=1))
        w.qpos[:, :3] = [(50.0, 50.0, 10.0), (50.2, 50.0, 8.0), (60.0, 50.0, 0.5), (70.0, 50.0, 10.0)]
        command = np.full((4, 4), w.vehicle.hover_rotor_thrust)
        trace = []
        for step in range(12):
            if step == 3:
                w.qvel[1, 0] = np.inf
            if step == 5:
                command[3, 0] = np.nan
            w.rotors.apply(command)
            ahead = w.rotors.wind_ahead(7)
            trace.append([w.xfrc.tolist(), w.rotors.thrust.tolist(), w.wind.tolist(), ahead.tolist(),
                          w.rotors.fault.tolist()])
        out[str(air)] = trace
    return out


def test_the_rotor_kernels_stay_inside_their_arrays():
    checked = run_under_boundscheck("test_vehicle_physics", "rotor_bounds_scenarios")
    assert checked == rotor_bounds_scenarios()
    assert checked["True"][-1][4] == [0, 2, 0, 1] == checked["False"][-1][4]   # parked and cut


def test_thin_air_drags_and_damps_in_proportion_to_its_density():
    from urbansim.actuation import AIR_DENSITY, RotorBank

    w = _world()
    v = w.vehicle
    w.qvel[0] = (4.0, -3.0, 2.0, 0.5, -0.4, 0.3)
    for density in (0.6, AIR_DENSITY):
        xfrc = np.zeros((1, 6))
        bank = RotorBank(v, 1, w.timestep, w.qpos, w.qvel, xfrc, np.zeros((1, 3)), air_density=density)
        bank.apply(np.zeros((1, 4)))
        k = 0.5 * density * v.drag_coefficient * np.asarray(v.face_areas)
        np.testing.assert_allclose(xfrc[0, :3], -k * np.abs(w.qvel[0, :3]) * w.qvel[0, :3], rtol=1e-12)
        # the rate damping is on in any air, off only with none
        np.testing.assert_allclose(xfrc[0, 3:], -v.rotational_damping * w.qvel[0, 3:], rtol=1e-12)


def test_the_drag_bound_per_mass_holds_and_is_reached_along_the_largest_face():
    # `drag_per_mass` bounds the drag's acceleration by k |v|^2 (urbansim.clearance's reach)
    w = _world()
    v = w.vehicle
    w.rotors.reset(0.0)
    reached = []
    for axis in range(3):
        w.qvel[0] = 0.0
        w.qvel[0, axis] = 7.0
        w.rotors.apply(np.zeros((1, 4)))
        accel = np.linalg.norm(w.xfrc[0, :3]) / v.mass
        assert accel <= w.rotors.drag_per_mass * 49.0 * (1 + 1e-12)
        reached.append(accel / (w.rotors.drag_per_mass * 49.0))
    assert max(reached) == pytest.approx(1.0, rel=1e-12)
