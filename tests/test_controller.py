"""The cascade controller: batched kernel against the reference (random states, and the
edges of its branches), its compiled pieces against MuJoCo's math, the required performance
on the real model with the shipped gains, gains validation, the target guard, faults and
multi-drone independence."""

from __future__ import annotations

import dataclasses
import math
import re
import warnings

import mujoco
import numpy as np
import pytest

from controllers import CascadeController, ControllerGains, TargetGuard, load_gains, save_gains
from controllers import cascade as c
from controllers.reference import ReferenceController, braking_speed, quat_mul
from controllers.tuning import MANOEUVRES, evaluate
from tests.helpers import run_under_boundscheck
from urbansim.city import Building, City
from urbansim.errors import ConfigError
from urbansim.protocols import FlightController, Targets
from urbansim.sim import Simulation
from urbansim.stepping import PhysicsStepper
from urbansim.vehicle import VehicleParams
from urbansim.world import WorldConfig, build_world
from urbansim.spec import MissionSpec, SensingSpec

OPEN = City("open", (100.0, 100.0), ())


def _world(n, altitude=10.0, city=OPEN, seed=0):
    return build_world(MissionSpec(city=city, sensing=SensingSpec(altitude=altitude)), WorldConfig(n_agents=n, seed=seed))


def _fly(world, ctrl, steps, k0=0):
    for k in range(k0, k0 + steps):
        world.rotors.apply(ctrl.step(k, world.qpos, world.qvel))
        mujoco.mj_step(world.model, world.data)
    return k0 + steps


# -- batched kernel == per-drone reference ----------------------------------------------------

def _random_state(ctrl, rng, near_hover):
    s = ctrl.state
    n = s.shape[0]
    def r(scale, shape):
        return rng.normal(0.0, scale, shape)
    base = rng.uniform(10, 90, (n, 3))
    s["target_pos"] = base + (r(0.01, (n, 3)) if near_hover else r(10.0, (n, 3)))
    s["target_vel"] = r(0.02 if near_hover else 3.0, (n, 3))
    s["target_acc"] = r(0.1 if near_hover else 3.0, (n, 3))
    s["target_yaw"] = r(0.05, n) if near_hover else rng.uniform(-math.pi, math.pi, n)
    s["hold_pos"] = base + r(0.01 if near_hover else 0.5, (n, 3))
    s["hold_yaw"] = r(0.05, n) if near_hover else rng.uniform(-4, 4, n)
    s["mode"] = rng.choice([c.MODE_TRACK, c.MODE_HOVER, c.MODE_LAND, c.MODE_OFF], n, p=[0.55, 0.2, 0.2, 0.05])
    s["vel_int"] = r(0.3, (n, 3))
    s["vel_prev"] = r(0.05 if near_hover else 1.0, (n, 3))
    s["rate_int"] = r(1.0, (n, 3))
    s["rate_prev"] = r(0.02 if near_hover else 0.5, (n, 3))
    q = np.column_stack([np.ones(n), r(0.02, (n, 3))]) if near_hover else r(1.0, (n, 4))
    s["q_sp"] = q / np.linalg.norm(q, axis=1)[:, None]
    s["thrust_sp"] = rng.uniform(15, 25, n) if near_hover else rng.uniform(2, 38, n)
    s["sat"] = rng.choice([-1.0, 0.0, 1.0], (n, 3), p=[0.15, 0.7, 0.15])
    s["corr"] = r(0.02 if near_hover else 2.0, (n, 3))
    s["corr_acc"] = r(0.05 if near_hover else 2.0, (n, 3))
    s["target_age"] = rng.choice([0.0, 0.1, 0.3, 0.6], n)
    s["mode"][0] = c.MODE_LAND  # and one about to touch down
    base[0, 2] = 0.2
    return base


def _assert_states_close(a, b, atol):
    assert a.dtype == b.dtype == c.STATE
    for name in c.STATE.names:
        np.testing.assert_allclose(a[name], b[name], rtol=0, atol=atol, equal_nan=True, err_msg=name)


@pytest.mark.parametrize("near_hover", [True, False])
def test_batched_matches_reference(near_hover):
    n = 40
    world = _world(n)
    ctrl = CascadeController(load_gains())
    ctrl.reset(world.vehicle, world.timestep, world.qpos, world.qvel)
    rng = np.random.default_rng(7 if near_hover else 8)
    base = _random_state(ctrl, rng, near_hover)
    ref = ReferenceController.from_controller(ctrl, world.vehicle, world.timestep)
    div_out, div_in = ctrl.gains.divisors(world.timestep)
    assert (div_out, div_in) == (5, 1)
    for k in range(12):  # outer updates at k = 0, 5, 10; inner at every k
        qpos = np.empty((n, 7))
        qpos[:, :3] = base + rng.normal(0, 0.01 if near_hover else 5.0, (n, 3))
        quat = np.column_stack([np.ones(n), rng.normal(0, 0.02, (n, 3))]) if near_hover else rng.normal(size=(n, 4))
        qpos[:, 3:] = quat / np.linalg.norm(quat, axis=1)[:, None]
        qvel = rng.normal(0, 0.02 if near_hover else 3.0, (n, 6))
        if k == 3:
            qvel[5, 2] = np.nan  # a failing drone in the batch
        a = ctrl.step(k, qpos, qvel).copy()
        b = ref.step(k, qpos, qvel)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9, equal_nan=True)
        _assert_states_close(ctrl.state, ref.state_table(), atol=1e-9)
    assert np.isfinite(a[np.arange(n) != 5]).all()
    assert ctrl.state["mode"][0] == c.MODE_OFF and (a[0] == 0).all()
    if near_hover:
        # the unsaturated paths were exercised too, not only the clamps
        assert (ctrl.state["sat"] == 0).all(axis=1).sum() > n // 3


def test_batched_matches_reference_on_both_sides_of_the_integrator_gate():
    # gates set inside the spread of the random states, so drones fall on both sides; the
    # same states flown with the gate shut (0) and wide open (30 m/s) show that both did
    n = 40
    world = _world(n)
    rng = np.random.default_rng(11)
    gains = load_gains().replace(xy_vel_i=2.5, xy_vel_i_track=0.4, xy_vel_i_speed=4.5, xy_vel_i_error=5.0)
    runs = {}
    for label, g in (("mid", gains), ("shut", gains.replace(xy_vel_i_speed=0.0)),
                     ("open", gains.replace(xy_vel_i_speed=30.0, xy_vel_i_error=30.0))):
        ctrl = CascadeController(g)
        ctrl.reset(world.vehicle, world.timestep, world.qpos, world.qvel)
        r = np.random.default_rng(11)
        base = _random_state(ctrl, r, near_hover=False)
        ctrl.state["mode"][:] = c.MODE_TRACK
        ref = ReferenceController.from_controller(ctrl, world.vehicle, world.timestep)
        qpos = np.empty((n, 7))
        qpos[:, :3] = base + r.normal(0, 1.0, (n, 3))
        qpos[:, 3:] = [1.0, 0.0, 0.0, 0.0]
        qvel = r.normal(0, 2.0, (n, 6))
        qvel[:, 3:] = 0.0
        a = ctrl.step(0, qpos, qvel).copy()                   # one outer update
        np.testing.assert_allclose(a, ref.step(0, qpos, qvel), rtol=0, atol=1e-9)
        _assert_states_close(ctrl.state, ref.state_table(), atol=1e-9)
        runs[label] = ctrl.state["vel_int"][:, :2].copy()
    strong = np.isclose(runs["mid"], runs["open"], rtol=0, atol=1e-12).all(axis=1)
    weak = np.isclose(runs["mid"], runs["shut"], rtol=0, atol=1e-12).all(axis=1)
    moved = ~np.isclose(runs["open"], runs["shut"], rtol=0, atol=1e-12).all(axis=1)
    assert (strong & moved).sum() >= 5 and (weak & moved).sum() >= 5
    assert (strong | weak).all()                              # nothing else in between


# -- the kernel's pieces, against MuJoCo's math or their defining equations; the whole kernel
# against the reference at the edges of its branches (exact zeros, values exactly at a limit,
# half turns, saturated thrust), on gains and a vehicle whose roll and pitch differ -----------

TIMESTEP = 0.004
def _vehicle() -> VehicleParams:
    return _world(1).vehicle


def _unequal_axes():
    """Gains and a vehicle whose roll and pitch differ in every constant (gains, rate limits,
    inertia, arms), so that one axis's constant used for the other shows; its rotors sit on
    no mirror line either, so neither does a sign slip in the mixer hide behind a symmetry."""
    gains = load_gains().replace(roll_p=8.0, pitch_p=11.5, rollrate_p=21.0, pitchrate_p=31.0,
                                 rollrate_i=7.0, pitchrate_i=13.0, rollrate_d=0.08, pitchrate_d=0.14,
                                 max_roll_rate_deg=190.0, max_pitch_rate_deg=260.0,
                                 z_vel_d=0.05, yawrate_d=0.02)  # the shipped gains leave these two at 0
    vehicle = dataclasses.replace(_vehicle(), inertia=(0.06, 0.095, 0.14),
                                  rotor_positions=((0.36, 0.24), (0.30, -0.27), (-0.33, -0.21), (-0.27, 0.29)))
    return gains, vehicle


def _axis_angle(axis, angle):
    q = np.zeros(4)
    axis = np.asarray(axis, float)
    mujoco.mju_axisAngle2Quat(q, axis / np.linalg.norm(axis), angle)
    return q


def _matrix(q):
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, float))
    return m.reshape(3, 3)


def _bound(n, gains, vehicle, positions):
    qpos = np.zeros((n, 7))
    qpos[:, :3] = positions
    qpos[:, 3] = 1.0
    qvel = np.zeros((n, 6))
    ctrl = CascadeController(gains)
    ctrl.reset(vehicle, TIMESTEP, qpos, qvel)
    return ctrl, qpos, qvel


def _assert_same(ctrl, ref, commands, expected):
    np.testing.assert_allclose(commands, expected, rtol=0, atol=1e-9, equal_nan=True)
    table = ref.state_table()
    for name in c.STATE.names:
        np.testing.assert_allclose(ctrl.state[name], table[name], rtol=0, atol=1e-9, err_msg=name)


def test_a_rotation_matrix_becomes_mujocos_quaternion_in_every_branch():
    rng = np.random.default_rng(5)
    # a turn of nearly half a circle about x, y or z makes that diagonal entry the largest
    # with a negative trace: the three branches that a small tilt never reaches
    quats = [_axis_angle(axis, math.pi - 0.2) for axis in np.eye(3)]
    quats += [_axis_angle(axis, -(math.pi - 0.05)) for axis in ([1.0, 0.3, -0.2], [0.2, -1.0, 0.4], [0.1, 0.3, -1.0])]
    # nearly a half turn about z, r00 a hair above r11: the z branch, where the x branch
    # would divide by almost nothing
    quats.append(_axis_angle([1e-6, 0.0, 1.0], math.pi - 0.2))
    quats += list(rng.normal(size=(40, 4)))
    branches = set()
    for q in quats:
        q = q / np.linalg.norm(q)
        r = _matrix(q)
        got = np.array(c._matrix_to_quat(*r.ravel()))
        want = q if q[0] >= 0 else -q
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
        branches.add(0 if np.trace(r) > 0 else 1 + int(np.argmax(np.diag(r))))
    assert branches == {0, 1, 2, 3}


def test_the_braking_speed_stops_exactly_within_the_distance():
    # from v, braking at acc reached at jerk covers v^2 / (2 acc) + v acc / (2 jerk)
    for dist, acc, jerk in ((0.01, 4.0, 40.0), (2.0, 3.0, 10.0), (50.0, 4.5, 50.0), (7.0, 1.0, 0.5)):
        v = c._braking_speed(dist, acc, jerk)
        assert v > 0
        assert v * v / (2 * acc) + v * acc / (2 * jerk) == pytest.approx(dist, rel=1e-12)
    assert c._braking_speed(0.0, 4.0, 40.0) == 0.0


@pytest.mark.parametrize("thrust", [(3.0, -2.0, 9.0), (0.3, 0.1, 0.5), (1e-6, 0.0, 2e-6)])
def test_the_attitude_setpoint_points_body_z_along_any_nonzero_thrust(thrust):
    f = np.array(thrust)
    for yaw in (0.0, 1.2, -2.9, math.pi):
        *q, norm = c._attitude_setpoint(*f, yaw)
        r = _matrix(q)
        assert norm == pytest.approx(np.linalg.norm(f), rel=1e-12)
        np.testing.assert_allclose(r[:, 2], f / np.linalg.norm(f), rtol=0, atol=1e-12)
        bx = r[:, 0]  # body x heads for the yaw setpoint, seen from above
        heading = math.atan2(bx[1], bx[0]) - yaw
        assert math.cos(heading) == pytest.approx(1.0, abs=1e-12) and abs(math.sin(heading)) < 1e-9


def test_without_thrust_the_attitude_setpoint_is_level_at_the_yaw_setpoint():
    for yaw in (0.0, 0.7, -2.0):
        *q, norm = c._attitude_setpoint(0.0, 0.0, 0.0, yaw)
        assert norm == 0.0
        np.testing.assert_allclose(q, [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)], rtol=0, atol=1e-12)


def _body_z(q):
    return _matrix(q)[:, 2]


def test_the_reduced_attitude_turns_the_thrust_axis_the_shortest_way():
    rng = np.random.default_rng(9)
    for _ in range(30):
        q, qd = rng.normal(size=4), rng.normal(size=4)
        q, qd = q / np.linalg.norm(q), qd / np.linalg.norm(qd)
        red = np.array(c._reduced_attitude(*q, *qd))
        np.testing.assert_allclose(_body_z(red), _body_z(qd), rtol=0, atol=1e-9)
        # red = a q with a the turn about the axis normal to both body z axes
        turn = quat_mul(red, q * [1, -1, -1, -1])
        axis = turn[1:] / np.linalg.norm(turn[1:])
        assert abs(axis @ _body_z(q)) < 1e-9 and abs(axis @ _body_z(qd)) < 1e-9


@pytest.mark.parametrize("axis,angle", [((1, 0, 0), math.pi), ((0, 1, 0), math.pi), ((1, 1, 0), math.pi),
                                        ((1, -2, 0), math.pi - 1e-6), ((1, 0, 0), math.pi - 0.003),
                                        ((0, 1, 0), -(math.pi - 0.003))])
def test_at_a_half_turn_of_the_thrust_axis_the_reduced_attitude_is_the_setpoint(axis, angle):
    # body z opposite (or within a few mrad of a half turn about x or y): the shortest way is
    # undefined or unstable, so the full setpoint, yaw included, is the target
    for yaw in (0.0, 0.8):
        qd = quat_mul(_axis_angle(axis, angle), _axis_angle((0, 0, 1), yaw))
        for sign in (1.0, -1.0):
            red = c._reduced_attitude(1.0, 0.0, 0.0, 0.0, *(sign * qd))
            np.testing.assert_array_equal(red, sign * qd)


@pytest.mark.parametrize("axis", [(0.0, 0.0, 1.0), (0.5, 0.8, 0.33), (0.8, 0.33, 0.5), (0.33, 0.5, 0.8)])
def test_with_the_thrust_axes_opposite_but_for_a_hair_the_reduced_attitude_is_the_setpoint(axis):
    # the axes' tiny cross product lies along `axis`, mostly along one world axis or another:
    # its length, not a part of it, says the shortest way is undefined
    u = np.array(axis) / np.linalg.norm(axis)
    ez = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
    ez /= np.linalg.norm(ez)
    q = np.zeros(4)
    mujoco.mju_quatZ2Vec(q, ez)                        # body z along ez
    qd = quat_mul(_axis_angle(u, math.pi - 1e-7), q)   # body z turned about u to within 1e-7 of -ez
    np.testing.assert_allclose(_body_z(qd), -ez, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(c._reduced_attitude(*q, *qd), qd)


def test_a_yaw_half_turn_alone_asks_for_its_weighted_share_about_body_z():
    # the mixing quaternion is then a half turn about z, its z part within rounding of +-1
    # (past it, for about one attitude in five): the error stays finite
    rng = np.random.default_rng(17)
    weight = 0.4
    for _ in range(300):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        qd = quat_mul(q, _axis_angle((0, 0, 1), math.pi * rng.choice([-1.0, 1.0])))
        ex, ey, ez = c._attitude_error(*q, *qd, weight)
        assert abs(ex) < 1e-7 and abs(ey) < 1e-7
        assert abs(ez) == pytest.approx(math.sin(weight * math.pi / 2), abs=1e-7)


def test_sign_is_zero_at_zero():
    assert (c._sign(2.0), c._sign(-1e-300), c._sign(0.0), c._sign(-0.0)) == (1.0, -1.0, 0.0, 0.0)


def test_the_heading_of_one_quaternion_or_of_any_stack_of_them():
    q = _axis_angle((0, 0, 1), 1.1)
    assert c.yaw_of(q) == pytest.approx(1.1, abs=1e-12)
    stack = np.stack([[_axis_angle((0, 0, 1), a + 0.1 * b) for b in range(3)] for a in (-2.0, 0.5)])
    np.testing.assert_allclose(c.yaw_of(stack), [[-2.0, -1.9, -1.8], [0.5, 0.6, 0.7]], rtol=0, atol=1e-12)


def _outer_edges(ctrl, gains, positions, velocities):
    """Drone by drone, a state at the edge of one branch of the outer loops."""
    s = ctrl.state
    dt = gains.divisors(TIMESTEP)[0] * TIMESTEP
    up = np.array([0.0, 0.0, 1.0])
    # 0: exactly on its target, nothing moving (no horizontal direction to correct in)
    # 1: a target exactly `target_horizon` old, its velocity and acceleration still fed forward
    s["target_age"][1] = gains.target_horizon
    s["target_pos"][1] += (2.0, 1.0, 0.5)
    s["target_vel"][1], s["target_acc"][1] = (1.0, 0.5, 0.2), (0.3, -0.2, 0.1)
    # 2, 3: climbing (descending) exactly at the limit, the reference accelerating further
    s["target_pos"][2] += 100.0 * up
    s["corr"][2, 2], s["target_acc"][2, 2] = gains.climb_rate, 1.0
    s["target_pos"][3] -= 15.0 * up
    s["corr"][3, 2], s["target_acc"][3, 2] = -gains.descent_rate, -1.0
    # 4: just short of the correction velocity, its acceleration still pointing away
    s["corr"][4] = (0.01, 0.0, 0.0)
    s["corr_acc"][4] = (gains.xy_jerk * dt + 1.0, 0.0, 0.0)
    # 5, 6: collective thrust past its ceiling (floor), the velocity error small and upward
    s["target_pos"][5:7] += 0.05 * up
    s["target_acc"][5, 2], s["target_acc"][6, 2] = 100.0, -100.0
    # 7: fed forward exactly at the speed limit and flying it, accelerating along it (below
    # the tilt limit, which would hide the difference); 8: past it, obliquely
    s["target_vel"][7], s["target_acc"][7] = (gains.xy_vel_max, 0.0, 0.0), (1.0, 0.0, 0.0)
    velocities[7, 0] = s["vel_prev"][7, 0] = gains.xy_vel_max
    s["target_vel"][8], s["target_acc"][8] = (6.0, 2.0, 0.0), (1.0, 1.0, 0.0)
    # 9: hovering exactly on its hold point; 10, 11: landing exactly at, and just below, the cut
    s["mode"][9:12] = c.MODE_HOVER, c.MODE_LAND, c.MODE_LAND
    positions[10, 2] = h = gains.land_cut_height
    # already at the correction velocity that descent asks for there (slower than land_speed
    # just above a low cut)
    s["corr"][10, 2] = -min(gains.z_p * h, braking_speed(h, gains.z_acc, gains.z_jerk), gains.land_speed)
    positions[11, 2] = gains.land_cut_height - 1e-9
    # 12: the integrators at their clamps with the error pushing further; 13: facing back
    s["vel_int"][12] = (gains.xy_vel_int_lim, -gains.xy_vel_int_lim, gains.z_vel_int_lim)
    s["target_pos"][12] += (3.0, -3.0, 1.0)
    s["target_yaw"][13] = math.pi
    s["target_pos"][13] += (-4.0, 1.0, 0.0)
    # 14: exactly at its correction velocity, still accelerating; 15: thrust past
    # its ceiling while the velocity error is small and downward (the integrator unwinds)
    s["corr_acc"][14] = (2.0, -1.0, 2.0)
    s["target_pos"][15] -= 0.05 * up
    s["target_acc"][15, 2] = 100.0
    return 16


@pytest.mark.parametrize("limits", ["shipped", "slow"])
def test_the_kernel_equals_the_reference_at_the_edges_of_the_outer_loops(limits):
    gains, vehicle = _unequal_axes()
    if limits == "slow":  # speed limits below 1 m/s, where a unit speed is no longer the limit
        # and a cut so low that the landing slows down before it
        gains = gains.replace(u_max=0.5, xy_vel_max=0.8, climb_rate=0.6, descent_rate=0.4, land_speed=0.3,
                              land_cut_height=0.02)
    n = 16 + 26
    rng = np.random.default_rng(21)
    positions = np.column_stack([np.linspace(5, 95, n), np.full(n, 50.0), np.full(n, 20.0)])
    ctrl, qpos, qvel = _bound(n, gains, vehicle, positions)
    edges = _outer_edges(ctrl, gains, positions, qvel)
    s = ctrl.state
    # the rest: far from anything, tumbling, fast, to clip every rate on either axis
    rest = slice(edges, n)
    m = n - edges
    s["target_pos"][rest] += rng.normal(0, 10.0, (m, 3))
    s["target_vel"][rest], s["target_acc"][rest] = rng.normal(0, 3.0, (m, 3)), rng.normal(0, 3.0, (m, 3))
    s["target_yaw"][rest] = rng.uniform(-math.pi, math.pi, m)
    s["vel_int"][rest], s["rate_int"][rest] = rng.normal(0, 0.3, (m, 3)), rng.normal(0, 1.0, (m, 3))
    s["sat"][rest] = rng.choice([-1.0, 0.0, 1.0], (m, 3))
    qpos[:, :3] = positions
    quat = rng.normal(size=(m, 4))
    qpos[rest, 3:] = quat / np.linalg.norm(quat, axis=1)[:, None]
    qvel[rest] = rng.normal(0, 3.0, (m, 6))
    ref = ReferenceController.from_controller(ctrl, vehicle, TIMESTEP)
    for k in range(7):  # outer updates at 0 and 5
        commands = ctrl.step(k, qpos, qvel).copy()
        _assert_same(ctrl, ref, commands, ref.step(k, qpos, qvel))
        qvel[rest] += rng.normal(0, 0.3, (m, 6))
    assert ctrl.modes[10:12] == ["land", "off"]
    assert (commands[11] == 0).all() and (commands[:edges] >= 0).all()


def _inner_edges(ctrl, vehicle):
    """Drone by drone, an attitude and thrust command at the edge of one branch of the inner loops."""
    s = ctrl.state
    x, y, z = (1, 0, 0), (0, 1, 0), (0, 0, 1)
    half = math.pi - 0.003
    setpoints = [
        _axis_angle(y, 1.2),                                           # 0: pitch past the mixer, roll exactly 0
        -quat_mul(_axis_angle(x, half), _axis_angle(z, 0.8)),          # 1: near a half turn about x, sign flipped
        quat_mul(_axis_angle(y, half), _axis_angle(z, -0.6)),          # 2: near a half turn about y
        -quat_mul(_axis_angle(y, -half), _axis_angle(z, 2.0)),         # 3: the same the other way, flipped
        _axis_angle(x, math.pi),                                       # 4: upside down
        quat_mul(_axis_angle(x, math.pi), _axis_angle(z, 0.5)),        # 5: upside down and turned
        quat_mul(_axis_angle(x, 0.8), _axis_angle(y, -0.5)),           # 6-8: a big tilt at odd collectives
        quat_mul(_axis_angle(x, 0.8), _axis_angle(y, -0.5)),
        quat_mul(_axis_angle(x, -0.3), _axis_angle(y, 0.9)),
        _axis_angle(z, 2.5),                                           # 9: a yaw the mixer cannot fit
        _axis_angle(z, -0.2),                                          # 10: a small yaw
        quat_mul(_axis_angle(z, 0.5), _axis_angle(x, 1e-6)),            # 11: a yaw, the tilt already right but for 1 urad
    ]
    for i, q in enumerate(setpoints):
        s["q_sp"][i] = q
    s["thrust_sp"][:len(setpoints)] = vehicle.weight
    s["thrust_sp"][6:9] = -30.0, 0.0, 500.0
    # 10: the rate integrators at their clamps, pushed toward the side the mixer just cut
    s["rate_int"][10] = (1.0, -1.0, 0.5)
    s["sat"][10] = (1.0, -1.0, 1.0)
    s["rate_prev"][10] = (-0.3, 0.3, -0.2)
    return len(setpoints)


def test_the_kernel_equals_the_reference_at_the_edges_of_the_inner_loops():
    gains, vehicle = _unequal_axes()
    n = 12 + 20
    rng = np.random.default_rng(4)
    ctrl, qpos, qvel = _bound(n, gains, vehicle, np.zeros((n, 3)))
    edges = _inner_edges(ctrl, vehicle)
    rest = slice(edges, n)
    m = n - edges
    q = rng.normal(size=(m, 4))
    ctrl.state["q_sp"][rest] = q / np.linalg.norm(q, axis=1)[:, None]
    ctrl.state["thrust_sp"][rest] = rng.uniform(-10.0, 60.0, m)
    q = rng.normal(size=(m, 4))  # not of unit length: read as the rotation it stands for
    qpos[rest, 3:] = q / np.linalg.norm(q, axis=1)[:, None] * rng.uniform(0.5, 1.5, (m, 1))
    # ten asked for a half turn in yaw alone: their mixing quaternion's z part rounds past +-1
    for i in range(edges, edges + 10):
        half = _axis_angle((0, 0, 1), math.pi if i % 2 else -math.pi)
        ctrl.state["q_sp"][i] = quat_mul(qpos[i, 3:] / np.linalg.norm(qpos[i, 3:]), half)
    ref = ReferenceController.from_controller(ctrl, vehicle, TIMESTEP)
    for k in range(4):
        qvel[rest, 3:] = rng.normal(0, 4.0, (m, 3))
        if k == 2:
            qvel[n - 3, 5] = np.nan  # not the last: the drones after it are still flown
        commands = ctrl.step_attitude(k, qpos, qvel).copy()
        for i, d in enumerate(ref.drones):
            if np.isfinite(qvel[i]).all():
                ref.inner(d, qpos[i].copy(), qvel[i].copy())
            else:
                d.command = np.full(4, np.nan)
        _assert_same(ctrl, ref, commands, ref.commands())
        finite = np.isfinite(commands).all(axis=1)
        assert finite.sum() == n - (k == 2) and (k != 2 or np.isnan(commands[n - 3]).all())
        assert (commands[finite] >= 0).all() and (commands[finite] <= vehicle.max_rotor_thrust).all()
        if k == 0:  # the cases are what they claim: roll not cut, pitch cut; the big yaw cut too
            assert ctrl.state["sat"][0, 0] == 0 and ctrl.state["sat"][0, 1] != 0
            assert ctrl.state["sat"][9, 2] != 0


def test_an_unbound_controller_has_no_drones_and_asks_for_reset():
    ctrl = CascadeController()
    assert ctrl.state.shape == (0,) and ctrl.modes == [] and ctrl.params.shape == (1,)
    assert ctrl.nonfinite_targets.shape == (0,)
    with pytest.raises(RuntimeError, match="reset"):
        ctrl.set_targets(Targets(position=np.zeros((0, 3))))
    with pytest.raises(RuntimeError, match="reset"):
        ctrl.hover()


def test_reset_levels_each_drone_at_its_heading_and_schedules_for_its_timestep():
    vehicle = _vehicle()
    yaw = np.array([0.0, 1.0, -2.5])
    qpos = np.zeros((3, 7))
    qpos[:, 3:] = [quat_mul(_axis_angle((0, 0, 1), a), _axis_angle((1, 0, 0), 0.2)) for a in yaw]
    ctrl = CascadeController()
    ctrl.reset(vehicle, 0.002, qpos, np.zeros((3, 6)))
    assert ctrl.params.shape == (1,)
    np.testing.assert_allclose(ctrl.state["q_sp"], np.column_stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw,
                                                                    np.sin(yaw / 2)]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(ctrl.state["target_yaw"], yaw, rtol=0, atol=1e-12)
    assert len(set(ctrl.schedule())) == 6  # values: frozen, hashable
    with pytest.raises(dataclasses.FrozenInstanceError):
        ctrl.schedule()[0].hz = 1.0
    every = {rate.stage: rate.every_steps for rate in ctrl.schedule()}
    assert every == {"outer": 10, "inner": 2}  # 50 and 250 Hz on 500 Hz physics
    assert {rate.stage: rate.every_steps for rate in CascadeController().schedule()} == {"outer": 5, "inner": 1}


def test_protocol_and_schedule():
    ctrl = CascadeController()
    assert isinstance(ctrl, FlightController)
    world = _world(2)
    ctrl.reset(world.vehicle, world.timestep, world.qpos, world.qvel)
    sched = {s.loop: s for s in ctrl.schedule()}
    outer = [s for s in sched.values() if s.stage == "outer"]
    inner = [s for s in sched.values() if s.stage == "inner"]
    assert {s.hz for s in outer} == {50.0} and {s.every_steps for s in outer} == {5}
    assert {s.hz for s in inner} == {250.0} and {s.every_steps for s in inner} == {1}
    assert any("position" in s.loop for s in outer) and any("mixer" in s.loop for s in inner)
    out1 = ctrl.step(0, world.qpos, world.qvel)
    out2 = ctrl.step(1, world.qpos, world.qvel)
    assert out1 is out2 and out1.shape == (2, 4)  # preallocated, reused
    with pytest.raises(ValueError, match="qvel"):  # n comes from qpos; qvel must agree
        ctrl.reset(world.vehicle, world.timestep, world.qpos, world.qvel[:1])


def test_rates_must_divide_physics():
    w = _world(1)
    with pytest.raises(ConfigError) as err:
        CascadeController(ControllerGains(inner_hz=240.0)).reset(w.vehicle, w.timestep, w.qpos, w.qvel)
    assert err.value.field == "rates.inner_hz" and "250" in err.value.detail
    with pytest.raises(ConfigError) as err:  # inner >= 200
        CascadeController(ControllerGains(outer_hz=50.0, inner_hz=125.0)).reset(w.vehicle, w.timestep, w.qpos, w.qvel)
    with pytest.raises(ConfigError):
        ControllerGains(outer_hz=300.0).validate()


# -- required performance on the real model ---------------------------------------------------

@pytest.fixture(scope="module")
def shipped_evaluation():
    return evaluate(load_gains(), [m for m in MANOEUVRES if m != "figure_eight"])


def test_requirements_with_shipped_gains(shipped_evaluation):
    ev = shipped_evaluation
    lines = [r.line() for r in ev.requirements]
    assert len(ev.requirements) == 16, lines
    assert ev.passed, "\n".join(lines)
    m = ev.metrics
    assert m["lateral_step"].overshoot_pct <= 10 and m["lateral_step"].inside_0p1_time <= 4.0
    assert m["climb"].overshoot_pct <= 10 and m["climb"].inside_0p1_time <= 4.0
    assert m["circle"].rms_error <= 0.25
    assert not m["tilt_recovery"].ground_contact and m["tilt_recovery"].final_tilt_deg <= 2.0


def test_disturbances_are_rejected(shipped_evaluation):
    """The hover is disturbed, not merely held from exact equilibrium: moderate turbulence,
    a 3 N push, a gust and a step on the noisy estimate."""
    tr, m = shipped_evaluation.traces, shipped_evaluation.metrics
    hover = m["turbulence_hover"]
    # the turbulence really moves the drone (it tilts against the gusts) ...
    assert hover.peak_tilt_deg > 3.0 and hover.spread_rms > 0.005
    # ... and the loops hold it within the spread target
    assert hover.spread_rms <= 0.10 and hover.spread_p95 <= 0.25
    push = m["push"]
    t, x = tr["push"].t, tr["push"].pos[:, 0] - tr["push"].start[0]
    # pushed along +x it is carried along +x, then the integrator takes the 3 N over
    assert x[np.argmax(np.abs(x))] > 0.02 and push.recovery_time <= 5.0
    # at rest again, the tilt holds the push: tan(tilt) = F / (m g)
    w = tr["push"]
    mass = 2.0
    assert w.tilt[t > t[-1] - 1].mean() == pytest.approx(math.degrees(math.atan(3.0 / (mass * 9.81))), abs=0.3)
    gust = m["gust"]
    assert 0.01 < gust.peak_offset and gust.recovery_time <= 5.0
    noisy = m["noisy_step"]
    assert noisy.overshoot_pct <= 10 and noisy.inside_0p1_time <= 4.0 and noisy.command_roughness > m["lateral_step"].command_roughness


def test_limits_respected_in_flight(shipped_evaluation):
    g = load_gains()
    lateral = shipped_evaluation.traces["lateral_step"]
    v = np.diff(lateral.pos, axis=0) / np.diff(lateral.t)[:, None]
    assert np.linalg.norm(v[:, :2], axis=1).max() <= g.u_max * 1.1  # the setpoint is limited; the flown speed overshoots it a little
    # flown vertical speed within 5 % of the rates, for every manoeuvre and for velocity
    # references of twice the limits (climb_ramp, descent_ramp)
    for name, tr in shipped_evaluation.traces.items():
        vz = np.diff(tr.pos[:, 2]) / np.diff(tr.t)
        assert vz.max() <= g.climb_rate * 1.05, name
        if name != "tilt_recovery":  # released tilted, it falls before it flies
            assert -vz.min() <= g.descent_rate * 1.05, name
        tilt = tr.tilt if name != "tilt_recovery" else tr.tilt[np.argmax(tr.tilt <= 22.5):]
        assert tilt.max() <= g.max_tilt_deg + 1.0, name
    # the ramps do reach the limits: the references ask for twice as much
    up = shipped_evaluation.traces["climb_ramp"].vel[:, 2].max()
    down = -shipped_evaluation.traces["descent_ramp"].vel[:, 2].min()
    assert up >= 0.9 * g.climb_rate and down >= 0.9 * g.descent_rate
    assert (lateral.command >= 0).all() and (lateral.command <= lateral.max_rotor + 1e-9).all()


# -- gains ------------------------------------------------------------------------------------

@pytest.mark.parametrize("field,value,needle", [
    ("xy_vel_p", -1.0, "(0, inf)"),
    ("xy_p", 0.0, "(0, inf)"),
    ("rollrate_p", float("nan"), "finite"),
    ("z_vel_i", float("inf"), "[0, inf)"),
    ("yaw_weight", 1.5, "(0, 1]"),
    ("max_tilt_deg", 90.0, "(0, 80]"),
    ("inner_hz", 100.0, "[200, inf)"),
    ("thrust_max", 0.0, "(0, 1]"),
])
def test_gains_validation_names_field_and_range(field, value, needle):
    with pytest.raises(ConfigError) as err:
        ControllerGains(**{field: value}).validate()
    assert err.value.field.endswith("." + field)
    assert needle in err.value.detail and "got" in err.value.detail


def test_gains_cross_checks():
    with pytest.raises(ConfigError, match="land_speed"):
        ControllerGains(land_speed=2.0, descent_rate=1.5).validate()
    with pytest.raises(ConfigError, match="thrust_min"):
        ControllerGains(thrust_min=0.5, thrust_max=0.4).validate()
    with pytest.raises(ConfigError) as err:
        CascadeController(ControllerGains(xy_p=-2.0))
    assert err.value.field == "position.xy_p"


def test_a_gains_file_without_the_schedule_flies_unscheduled(tmp_path):
    # a file written before the integrator schedule existed: one xy_vel_i everywhere, so
    # the same states give the same integrators whatever the gates say
    g = load_gains()
    path = tmp_path / "old.toml"
    save_gains(g.replace(xy_vel_i_track=None), path)
    assert "xy_vel_i_track" not in path.read_text()
    old = load_gains(path)
    assert old.xy_vel_i_track is None and old.xy_vel_i_tracking == old.xy_vel_i
    world = _world(6)
    ints = []
    for gains in (old, old.replace(xy_vel_i_speed=30.0, xy_vel_i_error=30.0), g):
        ctrl = CascadeController(gains)
        ctrl.reset(world.vehicle, world.timestep, world.qpos, world.qvel)
        base = _random_state(ctrl, np.random.default_rng(3), near_hover=False)
        ctrl.state["mode"][:] = c.MODE_TRACK
        qpos = np.zeros((6, 7))
        qpos[:, :3], qpos[:, 3] = base, 1.0
        ctrl.step(0, qpos, np.full((6, 6), 2.0))
        ints.append(ctrl.state["vel_int"].copy())
    assert np.array_equal(ints[0], ints[1])
    assert not np.array_equal(ints[0], ints[2])       # while the shipped schedule does differ


def test_gains_toml_round_trip_and_unknown_keys(tmp_path):
    g = load_gains()
    path = tmp_path / "g.toml"
    save_gains(g, path, header="made by a test")
    assert path.read_text().startswith("# made by a test\n")
    assert load_gains(path) == g
    assert [p.name for p in tmp_path.iterdir()] == ["g.toml"]  # no temporary left behind
    text = path.read_text()
    (tmp_path / "bad.toml").write_text(text.replace("xy_vel_p =", "xy_vel_pp =", 1))
    with pytest.raises(ConfigError) as err:
        load_gains(tmp_path / "bad.toml")
    assert err.value.field == "velocity.xy_vel_pp" and "unknown key" in err.value.detail
    (tmp_path / "bad2.toml").write_text(text + "\n[extra]\na = 1\n")
    with pytest.raises(ConfigError, match="unknown section"):
        load_gains(tmp_path / "bad2.toml")
    (tmp_path / "bad3.toml").write_text(text.replace("z_p = ", "z_p = -", 1))
    with pytest.raises(ConfigError) as err:
        load_gains(tmp_path / "bad3.toml")
    assert err.value.field == "position.z_p"
    (tmp_path / "bad4.toml").write_text(text.replace("[rates]", "[rates]\nouter_hz = true\n#", 1))
    with pytest.raises(ConfigError):
        load_gains(tmp_path / "bad4.toml")
    with pytest.raises(ConfigError):
        load_gains(tmp_path / "missing.toml")
    (tmp_path / "broken.toml").write_text("[rates\n")
    with pytest.raises(ConfigError, match="TOML"):
        load_gains(tmp_path / "broken.toml")


def test_shipped_gains_file_says_how_it_was_made():
    from controllers.gains import GAINS_TOML

    head = GAINS_TOML.read_text().splitlines()[:4]
    assert any(line.startswith("# Produced by: urbansim tune --optimize") for line in head)


# -- guard ------------------------------------------------------------------------------------

def test_guard_clips_counts_and_warns_once():
    city = City("block", (60.0, 60.0), (Building(((20.0, 20.0), (30.0, 20.0), (30.0, 30.0), (20.0, 30.0)), 12.0),
                                         Building(((40.0, 40.0), (50.0, 42.0), (44.0, 50.0)), 8.0)))
    guard = TargetGuard(MissionSpec(city=city, edge_margin=1.0, clearance=2.0))
    targets = np.array([[30.0, 10.0, 4.0],    # fine
                        [-5.0, 70.0, 4.0],    # outside the map
                        [25.0, 25.0, 4.0],    # inside the box below its roof
                        [25.0, 25.0, 15.0],   # above the box roof + clearance: fine
                        [45.0, 44.0, 5.0],    # inside the triangle
                        [41.0, 48.0, 5.0]])   # inside the triangle's bounding box only: fine
    with pytest.warns(RuntimeWarning) as record:
        out, moved = guard.apply(targets)
    assert moved.tolist() == [False, True, True, False, True, False]
    assert out[1].tolist() == [1.0, 59.0, 4.0]
    assert out[2].tolist() == [25.0, 25.0, 14.0]
    assert out[4].tolist() == [45.0, 44.0, 10.0]
    assert np.array_equal(out[[0, 3, 5]], targets[[0, 3, 5]])
    messages = [str(w.message) for w in record]
    assert len(messages) == 3 and any("drone 1" in m and "-5.0" in m for m in messages)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the second clip of the same drones is counted, not warned
        guard.apply(targets)
    assert guard.clipped.tolist() == [0, 2, 2, 0, 2, 0]
    assert guard.clipped_by["building"].tolist() == [0, 0, 2, 0, 2, 0]
    assert "drone 2: 2" in guard.report()


def test_controller_applies_guard_and_holds_non_finite_targets():
    city = City("block", (60.0, 60.0), (Building(((20.0, 20.0), (30.0, 20.0), (30.0, 30.0), (20.0, 30.0)), 12.0),))
    world = build_world(MissionSpec(city=city, sensing=SensingSpec(altitude=4.0)), WorldConfig(n_agents=3))
    ctrl = CascadeController(guard=TargetGuard(world.spec))
    ctrl.reset(world.vehicle, world.timestep, world.qpos, world.qvel)
    pos = world.positions.copy()
    targets = pos.copy()
    targets[0] = (25.0, 25.0, 4.0)
    targets[1, 0] = np.nan
    with pytest.warns(RuntimeWarning) as record:
        ctrl.set_targets(Targets(position=targets, velocity=np.ones((3, 3)), acceleration=np.ones((3, 3))))
    held = [w for w in record if "not finite" in str(w.message)]
    assert len(held) == 1 and held[0].filename == __file__  # it points at the code that set the targets
    where = re.search(r"holding at \[(.*)\] m", str(held[0].message)).group(1).split(", ")
    assert max(len(v.split(".")[1]) for v in where) == 3  # where it is held, to the millimetre
    np.testing.assert_allclose([float(v) for v in where], pos[1], rtol=0, atol=5e-4)
    assert any("drone 0" in str(w.message) for w in record)
    s = ctrl.state
    for i in (0, 1):  # moved, or held: at rest there, no feed-forward
        assert (s["target_vel"][i] == 0).all() and (s["target_acc"][i] == 0).all()
    assert s["target_pos"][0, 2] == pytest.approx(14.0) and np.array_equal(s["target_pos"][1], pos[1])
    assert (s["target_vel"][2] == 1).all() and (s["target_acc"][2] == 1).all()
    assert ctrl.nonfinite_targets.tolist() == [0, 1, 0]
    assert ctrl.guard.clipped.tolist() == [1, 0, 0]
    with pytest.raises(ValueError):
        ctrl.set_targets(Targets(position=np.zeros((2, 3))))


# -- faults -----------------------------------------------------------------------------------

def test_nan_state_of_one_drone_leaves_the_others_untouched():
    world = _world(4)
    ctrl = CascadeController()
    ctrl.reset(world.vehicle, world.timestep, world.qpos, world.qvel)
    rng = np.random.default_rng(3)
    qpos = world.qpos.copy()
    qpos[:, :3] += rng.normal(0, 0.5, (4, 3))
    qvel = rng.normal(0, 0.5, (4, 6))
    clean = CascadeController()
    clean.reset(world.vehicle, world.timestep, world.qpos, world.qvel)
    expected = clean.step(0, qpos, qvel).copy()
    bad_pos, bad_vel = qpos.copy(), qvel.copy()
    bad_vel[2, 4] = np.nan
    bad_pos[2, 0] = np.inf
    out = ctrl.step(0, bad_pos, bad_vel)
    assert np.isnan(out[2]).all()
    ok = [0, 1, 3]
    assert np.array_equal(out[ok], expected[ok])
    assert np.array_equal(ctrl.state[ok], clean.state[ok])


def test_a_nan_in_any_one_entry_of_a_drones_state_stops_that_drone_alone():
    # drone k has a NaN in the k-th of its 13 state entries (7 of qpos, 6 of qvel), drone 13 none
    n = 14
    world = _world(n)
    ctrl = CascadeController()
    ctrl.reset(world.vehicle, world.timestep, world.qpos, world.qvel)
    ctrl.set_targets(Targets(position=world.positions + (1.0, -1.0, 0.5)))
    before = ctrl.state.copy()
    qpos, qvel = world.qpos.copy(), world.qvel.copy()
    for k in range(13):
        (qpos if k < 7 else qvel)[k, k if k < 7 else k - 7] = np.nan
    out = ctrl.step(0, qpos, qvel)
    assert np.isnan(out[:13]).all() and np.isfinite(out[13]).all()
    assert np.array_equal(ctrl.state[:13], before[:13])          # loop state left as it was
    assert not np.array_equal(ctrl.state[13], before[13])


def test_failed_drone_falls_others_fly_on():
    world = _world(3)
    ctrl = CascadeController()
    ctrl.reset(world.vehicle, world.timestep, world.qpos, world.qvel)
    start = world.positions.copy()
    k = _fly(world, ctrl, 50)
    ctrl.state["vel_int"][1, 2] = np.nan  # its loop state is poisoned: commands NaN from here on
    k = _fly(world, ctrl, int(2.0 / world.timestep), k)
    assert world.rotors.failed.tolist() == [False, True, False]
    assert world.positions[1, 2] < start[1, 2] - 5.0  # rotors cut: it fell
    ok = [0, 2]
    assert np.abs(world.positions[ok] - start[ok]).max() < 0.01
    assert np.isfinite(world.qpos).all()


# -- multi-drone, commands, simulation loop ---------------------------------------------------

def test_ten_drones_track_their_own_steps_independently():
    n = 10
    world = _world(n, altitude=15.0)
    ctrl = CascadeController()
    ctrl.reset(world.vehicle, world.timestep, world.qpos, world.qvel)
    start = world.positions.copy()
    rng = np.random.default_rng(11)
    steps = rng.uniform(-3.0, 3.0, (n, 3))
    steps[:, 2] = rng.uniform(-2.0, 3.0, n)
    ctrl.set_targets(Targets(position=start + steps))
    dt = world.timestep
    traj = np.empty((int(5.0 / dt), n, 3))
    for k in range(traj.shape[0]):
        world.rotors.apply(ctrl.step(k, world.qpos, world.qvel))
        mujoco.mj_step(world.model, world.data)
        traj[k] = world.positions
    assert np.linalg.norm(world.positions - (start + steps), axis=1).max() < 0.05
    # each drone flies as it would alone: drone 4 against a one-drone world
    solo = _world(1, altitude=15.0)
    solo.qpos[0, :3] = start[4]
    mujoco.mj_forward(solo.model, solo.data)
    one = CascadeController()
    one.reset(solo.vehicle, solo.timestep, solo.qpos, solo.qvel)
    one.set_targets(Targets(position=(start[4] + steps[4])[None]))
    for k in range(traj.shape[0]):
        solo.rotors.apply(one.step(k, solo.qpos, solo.qvel))
        mujoco.mj_step(solo.model, solo.data)
    assert np.abs(solo.positions[0] - traj[-1, 4]).max() < 1e-6


def test_hover_and_land_commands():
    world = _world(2, altitude=4.0)
    ctrl = CascadeController()
    ctrl.reset(world.vehicle, world.timestep, world.qpos, world.qvel)
    start = world.positions.copy()
    ctrl.set_targets(Targets(position=start + (3.0, 0.0, 0.0)))
    k = _fly(world, ctrl, 150)  # 0.6 s under way
    ctrl.hover(np.array([True, False]))
    held = world.positions[0].copy()
    k = _fly(world, ctrl, int(3.0 / world.timestep), k)
    assert ctrl.modes == ["hover", "track"]
    assert np.linalg.norm(world.positions[0] - held) < 1.0  # brakes from speed, comes back
    assert np.linalg.norm(world.positions[0] - ctrl.state["hold_pos"][0]) < 0.05
    assert np.linalg.norm(world.positions[1] - (start[1] + (3.0, 0.0, 0.0))) < 0.05
    ctrl.land()
    below = world.positions[:, :2].copy()  # each comes down where land() found it, hovering or not
    np.testing.assert_array_equal(ctrl.state["hold_pos"][:, :2], below)
    z = []
    for j in range(int(9.0 / world.timestep)):
        world.rotors.apply(ctrl.step(k, world.qpos, world.qvel))
        mujoco.mj_step(world.model, world.data)
        k += 1
        z.append(world.positions[:, 2].copy())
        if j == 250:
            ctrl.land()  # again, on the way down: the point below is kept, not taken anew
            np.testing.assert_array_equal(ctrl.state["hold_pos"][:, :2], below)
    assert np.abs(world.positions[:, :2] - below).max() < 0.2
    z = np.array(z)
    descent = -np.diff(z, axis=0) / world.timestep
    assert descent[z[1:, 0] > 0.5].max() <= ctrl.gains.land_speed * 1.1
    assert ctrl.modes == ["off", "off"]
    assert (ctrl.step(k, world.qpos, world.qvel) == 0).all()
    assert (world.positions[:, 2] < 0.2).all() and not world.rotors.failed.any()
    ctrl.track(np.array([0]))
    assert ctrl.modes == ["track", "off"]


class _StepPlanner:
    """Asks every drone to go 2 m east, at 10 Hz, as a planner would."""

    def reset(self, spec, start_positions, rng):
        self.goal = start_positions + (2.0, 0.0, 0.0)

    def plan(self, t, positions, velocities):
        return Targets(position=self.goal.copy())


def test_flies_in_the_simulation_loop():
    world = _world(3)
    sim = Simulation(world, _StepPlanner(), CascadeController(guard=TargetGuard(world.spec)),
                     rng=np.random.default_rng(0))
    sim.reset()
    goal = world.positions + (2.0, 0.0, 0.0)
    sim.run(40)  # 4 s
    assert np.linalg.norm(world.positions - goal, axis=1).max() < 0.05
    assert not sim.failures


# -- limits, damping and windup in behaviour (independent of controllers.reference) ------------

def _tilt_deg(quat):
    """Angle between body z and world z, from (w, x, y, z) quaternions."""
    q = np.atleast_2d(quat)
    return np.degrees(np.arccos(np.clip(1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1.0, 1.0)))


def test_tilt_and_body_rates_stay_within_their_limits_when_demanded_beyond_them():
    # a feed-forward of 2.5 g asks for ~68 deg of tilt; reversing it asks the attitude to
    # swing through 60 deg at once, a rate setpoint far past the limit
    g = load_gains()
    world = _world(1, altitude=20.0, city=City("open", (200.0, 200.0), ()))
    ctrl = CascadeController(g)
    ctrl.reset(world.vehicle, world.timestep, world.qpos, world.qvel)
    diag = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    tilt, rates, k = [], [], 0
    for sign in (1.0, -1.0, 1.0):
        for j in range(int(1.0 / world.timestep)):
            if j % 25 == 0:  # a planner at 10 Hz, re-anchored where the drone is
                ctrl.set_targets(Targets(position=world.positions.copy(), acceleration=(sign * 25.0 * diag)[None]))
            world.rotors.apply(ctrl.step(k, world.qpos, world.qvel))
            mujoco.mj_step(world.model, world.data)
            k += 1
            tilt.append(_tilt_deg(world.qpos[0, 3:7])[0])
            rates.append(np.abs(world.qvel[0, 3:6]))
    tilt, rates = np.array(tilt), np.degrees(np.array(rates))
    roll_pitch_limit = g.max_roll_rate_deg
    assert tilt.max() >= g.max_tilt_deg - 1.0                  # the manoeuvre does reach the limit...
    assert tilt.max() <= g.max_tilt_deg + 2.0                  # ...and the tilt limit holds it there
    assert rates[:, :2].max() >= 0.9 * roll_pitch_limit        # the rate limit is reached...
    assert rates[:, :2].max() <= 1.15 * roll_pitch_limit       # ...and held, up to the rate loop's overshoot


def _lateral_move(gains, distance=20.0, seconds=12.0):
    """A drone sent `distance` m along x to a held point: (position error, x integrator) per step."""
    world = _world(1)
    ctrl = CascadeController(gains)
    ctrl.reset(world.vehicle, world.timestep, world.qpos, world.qvel)
    goal = world.positions[0] + [distance, 0.0, 0.0]
    ctrl.set_targets(Targets(position=goal[None]))
    err, vi = [], []
    for k in range(int(seconds / world.timestep)):
        world.rotors.apply(ctrl.step(k, world.qpos, world.qvel))
        mujoco.mj_step(world.model, world.data)
        err.append(np.linalg.norm(world.positions[0] - goal))
        vi.append(ctrl.state["vel_int"][0, 0])
    return np.array(err), np.array(vi)


def test_horizontal_integrator_is_strong_only_near_a_held_setpoint():
    from controllers.tuning import PUSH_START, RECOVERY_BAND, fly, measure

    g = load_gains()
    assert g.xy_vel_i > 5 * g.xy_vel_i_track                  # the shipped schedule is a real one
    strong = g.replace(xy_vel_i_speed=30.0, xy_vel_i_error=30.0)
    weak = g.replace(xy_vel_i_speed=0.0)
    # cruising 20 m at 3 m/s: the drag along the leg winds the integrator up at the tracking
    # gain only, less than half as far as the hold gain would; at the hold the strong gain
    # takes the rest of the lag up, which the tracking gain alone leaves
    err, vi = _lateral_move(g)
    err_strong, vi_strong = _lateral_move(strong)
    err_weak, _ = _lateral_move(weak)
    assert np.abs(vi).max() < 0.6 * np.abs(vi_strong).max()
    assert err[-1] < 0.01 and err_weak[-1] > 0.02
    # a 3 N push on a held drone is removed by the hold gain; the tracking gain alone does not
    assert measure(fly("push", g)).recovery_time <= 5.0
    weak_push = measure(fly("push", weak))
    assert weak_push.recovery_time > 5.0 and weak_push.peak_offset > RECOVERY_BAND and PUSH_START > 0


def test_held_drone_winds_up_no_more_than_the_saturation_allows_and_overshoots_little():
    # held in place for 15 s with its target 10 m away (a snagged line), then let go: the
    # velocity integrator must stop at the tilt saturation, not run to its clamp, or the
    # released drone flies far past its target
    world = _world(1, altitude=20.0, city=City("open", (200.0, 200.0), ()))
    ctrl = CascadeController()
    ctrl.reset(world.vehicle, world.timestep, world.qpos, world.qvel)
    start = world.positions[0].copy()
    step = np.array([8.0, 6.0, 0.0])
    goal = start + step
    ctrl.set_targets(Targets(position=goal[None]))
    k = 0
    for _ in range(int(15.0 / world.timestep)):
        world.rotors.apply(ctrl.step(k, world.qpos, world.qvel))
        mujoco.mj_step(world.model, world.data)
        k += 1
        world.qpos[0, :3] = start
        world.qvel[0, :3] = 0.0
    assert np.linalg.norm(ctrl.state["vel_int"][0, :2]) > 0.1  # it did wind up
    along = []
    for _ in range(int(12.0 / world.timestep)):
        world.rotors.apply(ctrl.step(k, world.qpos, world.qvel))
        mujoco.mj_step(world.model, world.data)
        k += 1
        along.append((world.positions[0] - start) @ step / np.linalg.norm(step))
    overshoot = max(along) - np.linalg.norm(step)
    assert overshoot < 0.3
    assert np.linalg.norm(world.positions[0] - goal) < 0.15  # and it unwinds onto the target


def _thrust_vector(ctrl):
    q = ctrl.state["q_sp"][0]
    w, x, y, z = q
    body_z = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
    return ctrl.state["thrust_sp"][0] * body_z


def test_derivative_terms_oppose_the_measured_acceleration():
    # D on the measurement damps: of two otherwise equal drones, the one whose velocity
    # (body rate) has just risen along an axis is asked for less force (torque) along it
    gains = ControllerGains(xy_vel_d=0.2, z_vel_d=0.2, rollrate_d=0.05, pitchrate_d=0.05, yawrate_d=0.05)
    world = _world(1)
    alloc = world.vehicle.allocation_matrix()

    def outer(vel_prev):
        ctrl = CascadeController(gains)
        ctrl.reset(world.vehicle, world.timestep, world.qpos, world.qvel)
        ctrl.state["vel_prev"][0] = vel_prev
        ctrl.step(0, world.qpos, world.qvel)
        return _thrust_vector(ctrl)

    def inner(rate_prev):
        ctrl = CascadeController(gains)
        ctrl.reset(world.vehicle, world.timestep, world.qpos, world.qvel)
        ctrl.state["rate_prev"][0] = rate_prev
        return alloc @ ctrl.step_attitude(0, world.qpos, world.qvel)[0]

    still = outer(np.zeros(3))
    for axis in range(3):
        rising = np.zeros(3)
        rising[axis] = -0.05  # measured now 0: the velocity rose by 0.05 m/s since the last update
        assert outer(rising)[axis] < still[axis] - 1e-6, axis
    still = inner(np.zeros(3))
    for axis in range(3):
        rising = np.zeros(3)
        rising[axis] = -0.05
        assert inner(rising)[1 + axis] < still[1 + axis] - 1e-9, axis


def test_a_non_finite_velocity_acceleration_or_yaw_holds_that_drone_alone():
    world = build_world(MissionSpec(city=City("open", (60.0, 60.0), ()), sensing=SensingSpec(altitude=4.0)),
                        WorldConfig(n_agents=5))
    ctrl = CascadeController()
    ctrl.reset(world.vehicle, world.timestep, world.qpos, world.qvel)
    held_yaw = ctrl.state["target_yaw"].copy()
    pos = world.positions.copy()
    goals = pos + [5.0, 0.0, 0.0]
    vel, acc, yaw = np.ones((5, 3)), np.zeros((5, 3)), np.full(5, 0.7)
    vel[1, 2] = np.inf
    acc[2, 0] = np.nan
    yaw[3] = np.nan
    with pytest.warns(RuntimeWarning):
        ctrl.set_targets(Targets(position=goals, velocity=vel, acceleration=acc, yaw=yaw))
    s = ctrl.state
    assert ctrl.nonfinite_targets.tolist() == [0, 1, 1, 1, 0]
    for i in (1, 2, 3):   # held where it is, at rest, its yaw target unchanged
        assert np.array_equal(s["target_pos"][i], pos[i]) and (s["target_vel"][i] == 0).all()
        assert (s["target_acc"][i] == 0).all() and s["target_yaw"][i] == held_yaw[i]
    for i in (0, 4):
        assert np.array_equal(s["target_pos"][i], goals[i]) and (s["target_vel"][i] == 1).all()
        assert s["target_yaw"][i] == 0.7
    ctrl.set_targets(Targets(position=goals, yaw=np.full(5, -0.3)))    # all finite: every yaw taken
    assert (s["target_yaw"] == -0.3).all() and ctrl.nonfinite_targets.tolist() == [0, 1, 1, 1, 0]
    with pytest.warns(RuntimeWarning):                                  # none finite: every drone held
        ctrl.set_targets(Targets(position=np.full((5, 3), np.nan), yaw=np.full(5, np.nan)))
    assert np.array_equal(s["target_pos"], pos) and (s["target_yaw"] == -0.3).all()
    assert ctrl.nonfinite_targets.tolist() == [1, 2, 2, 2, 1]


# -- the compiled flight and the kernels' indexing ----------------------------------------------

def _drift_world(n):
    return build_world(MissionSpec(city=City("open", (60.0, 60.0), ()), sensing=SensingSpec(altitude=6.0)),
                       WorldConfig(n_agents=n, seed=2))


def test_flying_compiled_steps_flies_the_python_loop_and_stops_at_a_contact():
    python, compiled = _drift_world(3), _drift_world(3)
    controllers = []
    for world in (python, compiled):
        ctrl = CascadeController()
        ctrl.reset(world.vehicle, world.timestep, world.qpos, world.qvel)
        ctrl.set_targets(Targets(position=world.positions + [[3.0, 0.0, 1.0], [0.0, -2.0, 0.0], [1.0, 1.0, -1.0]]))
        controllers.append(ctrl)
    first = 3  # not a multiple of the outer divisor: the step index must run on from it
    for k in range(first, first + 40):
        python.rotors.apply(controllers[0].step(k, python.qpos, python.qvel))
        mujoco.mj_step(python.model, python.data)
    stepper = PhysicsStepper(compiled)
    assert stepper.available
    assert controllers[1].fly(first, 40, compiled.qpos, compiled.qvel, stepper) == 40
    np.testing.assert_array_equal(compiled.data.qpos, python.data.qpos)
    np.testing.assert_array_equal(compiled.data.qvel, python.data.qvel)
    # one corner of drone 1 a hair into the ground: the first step leaves a single contact
    tilt = _axis_angle((1, -1, 0), 0.3)
    corners = np.array([(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * compiled.vehicle.half_size
    compiled.qpos[1, 3:] = tilt
    compiled.qpos[1, 2] = -(corners @ _matrix(tilt).T)[:, 2].min() - 0.002
    mujoco.mj_forward(compiled.model, compiled.data)
    assert compiled.data.ncon == 1
    assert controllers[1].fly(first + 40, 40, compiled.qpos, compiled.qvel, stepper) == 1


def kernel_commands_under_boundscheck():
    """Both kernels on four drones, their targets set without a yaw: one with its rotors cut,
    one with a NaN rate: the commands, as lists."""
    gains, vehicle = _unequal_axes()
    ctrl, qpos, qvel = _bound(4, gains, vehicle, [[0.0, 0.0, 5.0], [3.0, 0.0, 5.0], [6.0, 0.0, 5.0], [9.0, 0.0, 5.0]])
    ctrl.set_targets(Targets(position=qpos[:, :3] + (1.0, -1.0, 0.5)))
    ctrl.state["mode"][3] = c.MODE_OFF
    qvel[2, 5] = np.nan
    out = [ctrl.step(k, qpos, qvel).tolist() for k in range(2)]
    out.append(ctrl.step_attitude(2, qpos, qvel).tolist())
    return out


def test_the_kernels_stay_inside_their_arrays():
    checked = np.array(run_under_boundscheck("test_controller", "kernel_commands_under_boundscheck"),
                       dtype=float)
    np.testing.assert_array_equal(checked, np.array(kernel_commands_under_boundscheck(), dtype=float))
    assert np.isnan(checked[:, 2]).all() and np.isfinite(checked[:, :2]).all() and (checked[:, 3] == 0).all()
