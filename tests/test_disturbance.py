"""The air and the estimator (urbansim.disturbance) through the rotor kernel: wind through
the drag, Dryden statistics, gusts, ground effect, downwash, estimation noise, seeding and
the mission's one owner of the settings."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from urbansim.actuation import AIR_DENSITY, FAULT_STUCK
from urbansim.city import City
from urbansim.disturbance import (BLOCK, DRYDEN_MIN_SPEED, FOOT, FRAME, KNOT, P_FACTOR, DisturbanceSpec, EstimationNoise,
                                  climb_thrust_ratio, downwash_inflow, dryden_autocorrelation, dryden_filter,
                                  dryden_parameters, ground_effect_ratio, gust_profile, induced_velocity)
from urbansim.errors import ConfigError
from urbansim.spec import MissionSpec, SensingSpec
from urbansim.world import WorldConfig, build_world

OPEN = City("open", (200.0, 200.0), ())


def _world(n=1, altitude=10.0, seed=0, **disturbance):
    spec = MissionSpec(city=OPEN, sensing=SensingSpec(altitude=altitude), disturbance=DisturbanceSpec(**disturbance))
    return build_world(spec, WorldConfig(n_agents=n, seed=seed, start_separation=3.0))


def _hold(world, thrust):
    """Rotors at `thrust` N each, settled (no motor lag tail)."""
    world.rotors.reset(thrust)
    return np.full((world.n_agents, 4), thrust)


def _record_wind(world, steps):
    command = _hold(world, world.vehicle.hover_rotor_thrust)
    out = np.empty((steps, world.n_agents, 3))
    for k in range(steps):  # no mj_step: the drones stay where they are, at rest
        world.rotors.apply(command)
        out[k] = world.wind
    return out


def test_off_by_default_and_the_mission_owns_the_settings():
    from eval.cli import build_parser
    from eval.mission import MissionConfig, mission_spec
    from controllers import load_gains

    assert not DisturbanceSpec().active
    w = _world()
    assert w.rotors.air is None and w.control_qpos is w.qpos and (w.wind == 0).all()
    config = MissionConfig(wind_speed=3.0, wind_direction_deg=90.0, turbulence="light", estimation_noise=True)
    spec = mission_spec(config, OPEN, load_gains())
    d = spec.disturbance
    assert (d.wind_speed, d.wind_direction_deg, d.turbulence, d.estimation_noise) == (3.0, 90.0, "light", True)
    assert not d.downwash and not d.ground_effect and not d.gusts
    with pytest.raises(ConfigError) as err:
        MissionConfig(turbulence="gale").validate()
    assert err.value.field == "turbulence"
    args = build_parser().parse_args(["run", "--wind-speed", "4", "--turbulence", "moderate", "--gusts",
                                      "--estimation-noise", "--downwash", "--ground-effect"])
    assert (args.wind_speed, args.turbulence, args.gusts, args.downwash) == (4.0, "moderate", True, True)


def test_mean_wind_blows_through_the_hull_drag():
    # at rest in a 4 m/s wind toward +y the hull feels F = 0.5 rho Cd A v^2 on its side face
    w = _world(wind_speed=4.0, wind_direction_deg=90.0)
    v = w.vehicle
    command = _hold(w, v.hover_rotor_thrust)
    w.rotors.apply(command)
    np.testing.assert_allclose(w.wind[0], (0.0, 4.0, 0.0), atol=1e-12)
    side = v.face_areas[1]
    assert w.xfrc[0, 1] == pytest.approx(0.5 * AIR_DENSITY * v.drag_coefficient * side * 16.0, rel=1e-9)
    assert w.xfrc[0, 0] == pytest.approx(0.0, abs=1e-9)
    # flying with the wind at its speed there is no drag at all
    w.qvel[0, :3] = (0.0, 4.0, 0.0)
    w.rotors.apply(command)
    assert abs(w.xfrc[0, 1]) < 1e-9


def test_dryden_parameters_follow_mil_f_8785c():
    su, sv, sw, lu, lv, lw = dryden_parameters("moderate", 1000 * FOOT)
    # the low-altitude form meets the isotropic medium-altitude one at 1000 ft
    assert su == pytest.approx(sw, rel=1e-9) and lu == pytest.approx(lw, rel=1e-9) == 1000 * FOOT
    assert sw == pytest.approx(0.1 * 30 * KNOT)
    for level, knots in (("light", 15), ("moderate", 30), ("severe", 45)):
        assert dryden_parameters(level, 50.0)[2] == pytest.approx(0.1 * knots * KNOT)
    assert dryden_parameters("moderate", 0.5) == dryden_parameters("moderate", 10 * FOOT)  # held below 10 ft
    su4, _, sw4, lu4, _, lw4 = dryden_parameters("moderate", 4.0)
    assert su4 > sw4 and lu4 > lw4 == pytest.approx(4.0)  # near the ground: horizontal gusts stronger, longer
    assert dryden_parameters("none", 4.0)[:3] == (0.0, 0.0, 0.0)


def test_kernel_turbulence_has_the_dryden_variance_and_correlation():
    wind = 5.0
    w = _world(n=60, altitude=4.0, turbulence="moderate", wind_speed=wind, wind_direction_deg=0.0)
    air = w.rotors.air
    su, sv, sw, lu, lv, lw = air.dryden
    speed = max(wind, DRYDEN_MIN_SPEED)
    assert air.convection == speed
    steps = 30000
    gusts = _record_wind(w, steps) - (wind, 0.0, 0.0)  # u along x here
    for axis, k, sigma, length in (("u", 0, su, lu), ("v", 1, sv, lv), ("w", 2, sw, lw)):
        series = gusts[:, :, k]
        assert abs(series.mean()) < 0.15 * sigma
        assert series.var() == pytest.approx(sigma ** 2, rel=0.15)
        lag_s = length / speed
        lag = int(round(lag_s / w.timestep))
        measured = float(np.mean(series[:-lag] * series[lag:]))  # a zero-mean process: no mean removed
        expected = float(dryden_autocorrelation(axis, np.array([lag_s]), sigma, length, speed)[0])
        assert measured == pytest.approx(expected, abs=0.06 * sigma ** 2), axis
    # each drone flies through its own realisation
    assert abs(np.corrcoef(gusts[:, 0, 2], gusts[:, 1, 2])[0, 1]) < 0.2


def test_gust_has_the_one_minus_cosine_shape():
    w = _world(gusts=True, gust_speed=4.0, gust_duration=2.0, gust_interval=1e5)
    air = w.rotors.air
    air.schedule_gust(1.0, math.pi / 2)
    w.reset()
    seen = _record_wind(w, int(4.0 / w.timestep))[:, 0]
    k = np.arange(len(seen))
    t = (k // FRAME * FRAME + 1) * w.timestep  # taken at the end of each frame's first step, held
    np.testing.assert_allclose(seen[:, 1], gust_profile(t, 1.0, 4.0, 2.0), atol=1e-9)
    assert seen[:, 1].max() == pytest.approx(4.0, abs=1e-2) and np.abs(seen[:, 0]).max() < 1e-9
    assert t[np.argmax(seen[:, 1])] == pytest.approx(2.0, abs=FRAME * w.timestep)


def test_ground_effect_follows_cheeseman_bennett():
    assert float(ground_effect_ratio(0.2, 0.2)) == pytest.approx(16.0 / 15.0)  # z = R
    assert float(ground_effect_ratio(1e6, 0.2)) == pytest.approx(1.0)
    assert float(ground_effect_ratio(0.0, 0.2)) == pytest.approx(4.0 / 3.0)  # held at z = R / 2
    w = _world(ground_effect=True, altitude=4.0)
    v = w.vehicle
    c = v.hover_rotor_thrust
    command = _hold(w, c)
    for body_z in (0.2, 0.4, 0.8, 2.0, 10.0):
        w.qpos[0, 2] = body_z
        w.rotors.reset(c)  # the factors are renewed at a frame's first step
        w.rotors.apply(command)
        hub = body_z + v.rotor_height
        expected = 4 * c / (1.0 - (v.rotor_radius / (4.0 * max(hub, 0.5 * v.rotor_radius))) ** 2)
        assert w.xfrc[0, 2] == pytest.approx(expected, rel=1e-9), body_z
    # off: the same drone near the ground gets its commanded thrust
    w2 = _world(estimation_noise=True)
    command = _hold(w2, c)
    w2.qpos[0, 2] = 0.3
    w2.rotors.apply(command)
    assert w2.xfrc[0, 2] == pytest.approx(4 * c, rel=1e-12)


def test_climb_thrust_ratio_solves_momentum_theory():
    x = np.array([0.0, 0.3, 1.0, 2.0, 5.0])
    t = climb_thrust_ratio(x)
    # the rotor keeps its still-air power T_c v_h: T (x/2 + sqrt(x^2/4 + T)) = 1 in hover units
    np.testing.assert_allclose(t * (x / 2 + np.sqrt(x ** 2 / 4 + t)), 1.0, rtol=1e-9)
    assert t[0] == 1.0 and (np.diff(t) < 0).all()


def test_downwash_cuts_the_lower_drones_thrust_inside_the_cone():
    w = _world(n=2, downwash=True)
    v = w.vehicle
    c = v.hover_rotor_thrust
    command = _hold(w, c)
    w.qpos[0, :3] = (100.0, 100.0, 10.0)  # lower
    for dz, off in ((1.0, 0.0), (3.0, 0.5), (8.0, 1.0), (20.0, 0.0), (2.0, 3.0), (-2.0, 0.0)):
        w.qpos[1, :3] = (100.0 + off, 100.0, 10.0 + dz)
        w.rotors.reset(c)  # the factors are renewed at a frame's first step
        w.rotors.apply(command)
        inflow = downwash_inflow(dz, off, 4 * c, v.rotor_area, AIR_DENSITY, v.rotor_span)
        ratio = float(climb_thrust_ratio(inflow / induced_velocity(4 * c, v.rotor_area, AIR_DENSITY)))
        assert w.xfrc[0, 2] == pytest.approx(4 * c * ratio, rel=1e-9), (dz, off)
        if dz > 0:
            assert w.xfrc[1, 2] == pytest.approx(4 * c, rel=1e-12)  # the upper drone is unaffected
        inside = dz > 0 and off <= v.rotor_span + dz * 0.188
        assert (ratio < 0.99) == inside, (dz, off)
    # directly below at one metre the wake takes most of the thrust: the core speed is 2 v_h
    assert downwash_inflow(1.0, 0.0, 4 * c, v.rotor_area, AIR_DENSITY, v.rotor_span) == pytest.approx(
        2 * induced_velocity(4 * c, v.rotor_area, AIR_DENSITY))


def test_estimate_noise_has_its_documented_sigmas_and_sensing_keeps_the_truth():
    noise = EstimationNoise()
    w = _world(n=30, estimation_noise=True)
    command = _hold(w, w.vehicle.hover_rotor_thrust)
    steps = 2000
    dp = np.empty((steps, 30, 3))
    da = np.empty((steps, 30, 3))
    dr = np.empty((steps, 30, 3))
    for k in range(steps):
        w.rotors.apply(command)
        dp[k] = w.control_qpos[:, :3] - w.qpos[:, :3]
        q, e = w.qpos[:, 3:7], w.control_qpos[:, 3:7]
        # body-frame rotation vector of conj(q) e, small angles
        da[k] = 2 * (q[:, :1] * e[:, 1:] - e[:, :1] * q[:, 1:] - np.cross(q[:, 1:], e[:, 1:]))
        dr[k] = w.control_qvel[:, 3:] - w.qvel[:, 3:]
    assert w.control_qpos is not w.qpos
    # successive differences remove the slow bias: sqrt(2) sigma of the white noise, drawn
    # at 50 Hz (held between)
    for series, sigma in ((dp[::FRAME], noise.position), (da[::FRAME], math.radians(noise.attitude_deg)),
                          (dr[::FRAME], math.radians(noise.rate_deg))):
        assert np.diff(series, axis=0).std() == pytest.approx(math.sqrt(2) * sigma, rel=0.05)
    for series in (dp, da, dr):
        held = np.diff(series, axis=0)
        assert (held[(np.arange(len(held)) + 1) % FRAME != 0] == 0).all()  # held within a frame
    # the bias walks: 8 s of drift at position_walk m/sqrt(s) per axis
    bias = w.rotors.air.persistent[:, 6:9]
    assert bias.std() == pytest.approx(noise.position_walk * math.sqrt(steps * w.timestep), rel=0.35)
    # the truth is untouched by the estimate
    assert (w.qpos[:, 3] == 1.0).all()


def test_mission_senses_and_scores_the_truth_while_the_controller_flies_the_estimate():
    from eval.mission import MissionConfig, build_mission

    mission = build_mission(MissionConfig(city="short-sparse", agents=3, steps=5, points=200, estimation_noise=True,
                                          turbulence="light"))
    sim = mission.simulation
    sim.reset()
    for _ in range(3):
        state = sim.step()
    w = mission.world
    assert np.shares_memory(state.positions, w.qpos)
    assert sim.controller._qpos is w.control_qpos and not np.shares_memory(w.control_qpos, w.qpos)
    gap = np.abs(w.control_qpos[:, :3] - w.qpos[:, :3])
    assert 0 < gap.max() < 0.2


def test_seeded_reproducible_and_reset_repeats_the_air():
    a = _record_wind(_world(n=2, seed=3, turbulence="light", gusts=True, gust_interval=1.0), 600)
    b = _record_wind(_world(n=2, seed=3, turbulence="light", gusts=True, gust_interval=1.0), 600)
    c = _record_wind(_world(n=2, seed=4, turbulence="light", gusts=True, gust_interval=1.0), 600)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.1
    w = _world(n=2, seed=3, turbulence="light", gusts=True, gust_interval=1.0)
    _record_wind(w, 300)
    w.reset()
    np.testing.assert_array_equal(_record_wind(w, 600), a)


def test_the_wind_is_the_same_with_the_estimate_noisy_or_exact():
    # over several noise blocks (250 steps each), with gusts drawn at random
    air = dict(seed=3, turbulence="light", gusts=True, gust_interval=1.0, wind_speed=2.0)
    exact = _record_wind(_world(n=2, **air), 900)
    noisy_world = _world(n=2, estimation_noise=True, **air)
    noisy = _record_wind(noisy_world, 900)
    np.testing.assert_array_equal(exact, noisy)
    assert np.abs(noisy_world.control_qpos[:, :3] - noisy_world.qpos[:, :3]).max() > 0.0   # the estimate is noisy


class _PlainAir:
    """The air kernel's frame and estimate, one drone at a time, from the formulas of
    urbansim.disturbance and MuJoCo's quaternion product: what `test_the_air_kernel_...`
    holds the kernel to. It reads the noise the model drew (turbulence, estimate, bias
    increments, gusts) and keeps its own filter states and biases."""

    def __init__(self, world):
        air = world.rotors.air
        spec = air.spec
        self.air, self.spec, self.n = air, spec, world.n_agents
        heading = math.radians(spec.wind_direction_deg)
        self.mean = spec.wind_speed * np.array([math.cos(heading), math.sin(heading), 0.0])
        self.u_axis = np.array([math.cos(heading), math.sin(heading), 0.0])
        self.v_axis = np.array([-math.sin(heading), math.cos(heading), 0.0])
        su, sv, sw, lu, lv, lw = dryden_parameters(spec.turbulence, world.spec.altitude)
        speed = max(spec.wind_speed, DRYDEN_MIN_SPEED)
        self.filters = [dryden_filter(axis, s, length, speed, FRAME * world.timestep)
                        for axis, s, length in (("u", su, lu), ("v", sv, lv), ("w", sw, lw))]
        self.x1 = air.persistent[:, 0:3].copy()   # the filters' warm start, drawn at reset
        self.x2 = air.persistent[:, 3:6].copy()
        self.bias = np.zeros((self.n, 12))
        noise = spec.noise
        self.sigma = np.repeat([noise.position, noise.velocity, math.radians(noise.attitude_deg),
                                math.radians(noise.rate_deg)], 3)
        v = world.vehicle
        self.vehicle = v
        self.rotor_xyz = [np.array([x, y, v.rotor_height]) for x, y in v.rotor_positions]
        self.wind = np.zeros((self.n, 3))
        self.error = np.zeros((self.n, 12))
        self.turn = np.tile([1.0, 0.0, 0.0, 0.0], (self.n, 1))
        self.factor = np.ones((self.n, 4))

    def frame(self, frame, qpos, thrust, failed):
        air = self.air
        for i in np.flatnonzero(~failed):
            turbulence = np.zeros(3)
            for k, (a, b, c1, c2) in enumerate(self.filters):
                x1 = a * self.x1[i, k] + b * air.turbulence_noise[frame, i, k]
                x2 = a * self.x2[i, k] + (1.0 - a) * self.x1[i, k]
                self.x1[i, k], self.x2[i, k] = x1, x2
                turbulence[k] = c1 * x1 + c2 * x2
            self.wind[i] = (self.mean + turbulence[0] * self.u_axis + turbulence[1] * self.v_axis
                            + (0.0, 0.0, turbulence[2]) + air.gust[frame])
            self.bias[i] += air.walk[i] / (BLOCK // FRAME)
            drawn = self.bias[i] + self.sigma * air.estimate_noise[frame, i]
            self.error[i] = drawn
            turn = np.concatenate([[1.0], 0.5 * drawn[6:9]])
            self.turn[i] = turn / np.linalg.norm(turn)
            inflow = 0.0
            for j in np.flatnonzero(~failed):
                dz = qpos[j, 2] - qpos[i, 2]
                r = math.hypot(qpos[j, 0] - qpos[i, 0], qpos[j, 1] - qpos[i, 1])
                if j != i:
                    inflow = max(inflow, downwash_inflow(dz, r, thrust[j].sum(), self.vehicle.rotor_area,
                                                         AIR_DENSITY, self.vehicle.rotor_span))
            wash = 1.0
            if inflow > 0.0:
                own = induced_velocity(thrust[i].sum(), self.vehicle.rotor_area, AIR_DENSITY)
                wash = float(climb_thrust_ratio(inflow / own))
            rot = np.empty(9)
            mujoco.mju_quat2Mat(rot, qpos[i, 3:7] / np.linalg.norm(qpos[i, 3:7]))
            hubs = [qpos[i, 2] + (rot.reshape(3, 3) @ p)[2] for p in self.rotor_xyz]
            self.factor[i] = wash * ground_effect_ratio(np.array(hubs), self.vehicle.rotor_radius)

    def estimate(self, qpos, qvel, failed):
        est_qpos, est_qvel = qpos.copy(), qvel.copy()
        for i in np.flatnonzero(~failed):
            est_qpos[i, :3] += self.error[i, 0:3]
            est_qvel[i, :3] += self.error[i, 3:6]
            est_qvel[i, 3:] += self.error[i, 9:12]
            mujoco.mju_mulQuat(est_qpos[i, 3:7], qpos[i, 3:7], self.turn[i])
        return est_qpos, est_qvel


def test_the_air_kernel_equals_a_plain_per_drone_reference_frame_by_frame():
    # every part of the air on at once: mean wind off the axes, Dryden turbulence, a gust of
    # its own heading, the noisy estimate, downwash in a stack of three and ground effect
    # under two tilted drones near the ground; two drones fail on the way and their air is held
    w = _world(n=9, seed=5, wind_speed=6.0, wind_direction_deg=30.0, turbulence="moderate",
               gust_duration=0.2, estimation_noise=True, downwash=True, ground_effect=True)
    air = w.rotors.air
    air.schedule_gust(0.0, heading=2.0)
    w.reset()
    rng = np.random.default_rng(2)
    # 0 high and far off, before the stack in drone order, its rotors barely turning over 6
    # (a wake of 1e-3 of 6's own induced speed); 1, 2, 3 a stack under 7; 4 and 5 tilted near
    # the ground; 6 is 1.5 m off 0's axis, inside its cone, 8 as far off it along y, outside
    w.qpos[:, :3] = [(90.0, 50.0, 20.0), (50.0, 50.0, 10.0), (50.3, 50.0, 8.5), (50.2, 50.1, 6.0),
                     (70.0, 50.0, 0.6), (80.0, 50.0, 0.9), (91.5, 50.0, 12.0), (50.1, 50.0, 14.0),
                     (90.0, 56.0, 12.0)]
    q = rng.normal(size=(9, 4))
    w.qpos[:, 3:7] = 1.2 * q / np.linalg.norm(q, axis=1, keepdims=True)
    w.qpos[[1, 2, 3, 7], 3:7] = (1.0, 0.0, 0.0, 0.0)
    w.qpos[4:6, 3:7] = (0.98, 0.15, -0.1, 0.05)   # a small tilt: one rotor nearer the ground
    plain = _PlainAir(w)
    w.rotors.thrust[:] = rng.uniform(2.0, w.vehicle.max_rotor_thrust, size=(9, 4))
    w.rotors.thrust[0] = 1e-6
    failed = np.zeros(9, dtype=bool)
    steps = 4 * FRAME + 2
    winds, wakes = [], []
    for step in range(steps):
        w.qvel[:] = rng.uniform(-5.0, 5.0, size=(9, 6))
        before = w.rotors.thrust.copy()
        command = rng.uniform(0.0, w.vehicle.max_rotor_thrust, size=(9, 4))
        command[0] = 1e-6
        if step == 2 * FRAME + 1:
            command[5, 0] = np.nan
            failed[5] = True
        if step == 3 * FRAME:   # failed by the loop between steps (down, stuck): its wake goes at once
            w.rotors.fault[7] = FAULT_STUCK
            failed[7] = True
        if step % FRAME == 0:
            plain.frame(step // FRAME, w.qpos, before, failed)
        w.rotors.apply(command)
        assert w.rotors.failed.tolist() == failed.tolist()
        np.testing.assert_allclose(w.wind, plain.wind, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(air.persistent[:, P_FACTOR:P_FACTOR + 4], plain.factor, rtol=1e-12)
        est_qpos, est_qvel = plain.estimate(w.qpos, w.qvel, failed)
        np.testing.assert_allclose(w.control_qpos, est_qpos, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(w.control_qvel, est_qvel, rtol=1e-12, atol=1e-14)
        winds.append(w.wind.copy())
        wakes.append(plain.factor[1, 0])
    # the case exercises what it means to
    winds = np.asarray(winds)
    assert (np.abs(winds[:, :, 2]) > 0).all() and np.ptp(winds[::FRAME, 0], axis=0).min() > 0.01
    assert (plain.factor[2:4] < 0.99).all() and (plain.factor[4:6] > 1.001).all()
    assert wakes[3 * FRAME - 1] < 0.99 and 1.0 < wakes[-1] < 1.0001   # 7 failed above it: its wake went
    assert 0.999 < plain.factor[6, 0] < 1.0   # the weak wake
    assert (plain.factor[8] > 1.0).all()   # ground effect alone: 0's wake misses it
    assert plain.factor[4].max() - plain.factor[4].min() > 1e-3   # the tilt shows per rotor
    assert np.abs(plain.error).min() > 0 and np.abs(plain.turn[:, 1:]).min() > 0


def test_the_wind_ahead_is_read_from_the_drawn_noise_and_met_as_read():
    # what the contact gate is told of the coming wind: now, the largest, the summed jumps
    w = _world(n=3, seed=6, wind_speed=4.0, wind_direction_deg=-50.0, turbulence="severe",
               gusts=True, gust_interval=0.3, gust_duration=0.3)
    w.rotors.air.schedule_gust(0.0, heading=1.0)   # blowing over the whole window, across the mean
    w.reset()
    command = _hold(w, w.vehicle.hover_rotor_thrust)
    w.rotors.apply(command)
    w.rotors.apply(np.where(np.arange(3)[:, None] == 2, np.nan, command))   # drone 2 fails
    steps = 3 * FRAME + 4
    ahead = w.rotors.wind_ahead(steps).copy()
    now = w.wind.copy()
    met = []
    for _ in range(steps):
        w.rotors.apply(command)
        met.append(w.wind.copy())
    met = np.asarray(met)
    np.testing.assert_array_equal(ahead[:, :3], now)
    assert ahead.shape == (3, 6)
    # the cursor stood at step 2 of the block: the steps read are 2 to 20, the frames
    # renewed at steps 5, 10, 15 and 20 (met[k] is the wind after step 2 + k)
    frames = met[[FRAME - 2 + FRAME * k for k in range(4)]]
    seq = np.concatenate([now[None], frames])
    jumps = np.linalg.norm(np.diff(seq, axis=0), axis=2).sum(axis=0)
    largest = np.linalg.norm(seq, axis=2).max(axis=0)
    flying = [0, 1]
    np.testing.assert_allclose(ahead[flying, 4], jumps[flying], rtol=1e-12)
    np.testing.assert_allclose(ahead[flying, 5], largest[flying], rtol=1e-12)
    np.testing.assert_allclose(ahead[flying, 3], (np.linalg.norm(now, axis=1) + largest + jumps)[flying], rtol=1e-12)
    assert (jumps[flying] > 0.01).all()
    # a failed drone's wind is held: no jumps, its one wind twice
    assert (met[:, 2] == now[2]).all() and ahead[2, 4] == 0.0
    assert ahead[2, 5] == pytest.approx(np.linalg.norm(now[2])) and ahead[2, 3] == pytest.approx(2 * ahead[2, 5])


def test_ground_effect_alone_leaves_the_wake_out():
    w = _world(n=2, ground_effect=True)
    w.qpos[:, :3] = [(50.0, 50.0, 0.3), (50.0, 50.0, 3.0)]   # one right over the other
    w.rotors.apply(_hold(w, w.vehicle.hover_rotor_thrust))
    hubs = w.qpos[:, 2] + w.vehicle.rotor_height
    expected = ground_effect_ratio(hubs, w.vehicle.rotor_radius)
    np.testing.assert_allclose(w.rotors.air.persistent[:, P_FACTOR:P_FACTOR + 4], expected[:, None] * np.ones(4),
                               rtol=1e-12)
    assert expected[0] > 1.01


def test_the_wind_is_read_ahead_up_to_the_end_of_the_drawn_block_and_no_further():
    w = _world(n=2, wind_speed=3.0, turbulence="light")
    command = _hold(w, w.vehicle.hover_rotor_thrust)
    for _ in range(7):
        w.rotors.apply(command)
    assert w.rotors.wind_ahead(BLOCK - 7) is not None
    assert w.rotors.wind_ahead(BLOCK - 7 + 1) is None
    for _ in range(BLOCK - 7):
        w.rotors.apply(command)
    assert w.rotors.wind_ahead(5) is not None   # the block is spent: the next one is drawn to read on
    # in steady wind the wind ahead is the wind now, with no jumps
    steady = _world(n=2, wind_speed=3.0, wind_direction_deg=40.0)
    steady.rotors.apply(_hold(steady, steady.vehicle.hover_rotor_thrust))
    ahead = steady.rotors.wind_ahead(12)
    np.testing.assert_allclose(ahead[:, :3], [[3.0 * math.cos(math.radians(40.0)), 3.0 * math.sin(math.radians(40.0)), 0.0]] * 2,
                               rtol=1e-12)
    np.testing.assert_allclose(ahead[:, 3:], [[6.0, 0.0, 3.0]] * 2, rtol=1e-12)


def test_a_stopped_drone_under_a_wake_and_drones_side_by_side_keep_finite_factors():
    # with contacts off, drones can pass through each other: level ones 0.5 m apart feel no
    # wake (and the step does not divide by their zero height difference); a drone whose
    # rotors are stopped under a wake loses nearly all its thrust, not the step
    spec = MissionSpec(city=OPEN, sensing=SensingSpec(altitude=10.0), disturbance=DisturbanceSpec(downwash=True))
    w = build_world(spec, WorldConfig(n_agents=4, contacts=False))
    w.qpos[:, :3] = [(50.0, 50.0, 10.0), (50.5, 50.0, 10.0), (80.0, 50.0, 12.0), (80.0, 50.0, 10.0)]
    command = _hold(w, w.vehicle.hover_rotor_thrust)
    w.rotors.thrust[3] = 0.0
    command[3] = 0.0
    w.rotors.apply(command)
    factor = w.rotors.air.persistent[:, P_FACTOR:P_FACTOR + 4]
    assert (factor[:3] == 1.0).all()
    assert np.isfinite(factor[3]).all() and (0.0 < factor[3]).all() and (factor[3] < 0.05).all()
