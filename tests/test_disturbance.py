"""The air and the estimator (urbansim.disturbance) through the rotor kernel: wind through
the drag, Dryden statistics, gusts, ground effect, downwash, estimation noise, seeding and
the mission's one owner of the settings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from urbansim.actuation import AIR_DENSITY
from urbansim.city import City
from urbansim.disturbance import (DRYDEN_MIN_SPEED, FOOT, FRAME, KNOT, DisturbanceSpec, EstimationNoise, climb_thrust_ratio,
                                  downwash_inflow, dryden_autocorrelation, dryden_parameters, ground_effect_ratio,
                                  gust_profile, induced_velocity)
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
