"""The dm-control tasks: conformance, exact specs, determinism, bad actions, physics, tuning and
coverage against `urbansim run`, and the examples driving them. Tiny worlds, few ticks."""

from __future__ import annotations

import importlib.util
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
from absl.testing import absltest
from dm_env import test_utils

from controllers import load_gains
from controllers.tuning import OPTIMIZE_MANOEUVRES, cost, evaluate, fly, optimize
from eval import tasks
from eval.mission import MissionConfig, run_mission
from urbansim.city import Building, City
from urbansim.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent
# the conformance checks step with the spec's minimum, a corner target the guard moves
pytestmark = pytest.mark.filterwarnings("ignore:drone .* moved to:RuntimeWarning")


def _tiny_city_file() -> str:
    """A 60 m x 60 m map with two buildings (one tall enough to be flown over), as a JSON file."""
    path = Path(tempfile.mkdtemp(prefix="urbansim-tasks-")) / "tiny.json"
    city = City("tiny", (60.0, 60.0),
                (Building(((20.0, 20.0), (32.0, 20.0), (32.0, 32.0), (20.0, 32.0)), 12.0),
                 Building(((40.0, 38.0), (48.0, 38.0), (48.0, 50.0), (40.0, 50.0)), 25.0)))
    path.write_text(city.to_json())
    return str(path)


TINY = dict(city=_tiny_city_file(), agents=3, steps=12, seed=2, points=600)


def _example(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{name}", ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _tilt_deg(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q.T
    return np.degrees(np.arccos(np.clip(1 - 2 * (x * x + y * y), -1.0, 1.0)))


# -- dm_env conformance ---------------------------------------------------------------------

class FlightThrustConformance(test_utils.EnvironmentTestMixin, absltest.TestCase):
    def make_object_under_test(self):
        return tasks.load("flight", command="thrust", duration=0.02)

    def make_action_sequence(self):
        hover = self.environment.task.simulation.world.vehicle.hover_rotor_thrust
        for _ in range(12):  # two and a bit episodes of 5 physics steps
            yield np.full((1, 4), hover)


class FlightTrajectoryConformance(test_utils.EnvironmentTestMixin, absltest.TestCase):
    def make_object_under_test(self):
        return tasks.load("flight", command="trajectory", manoeuvre="circle", agents=2, duration=0.3)

    def make_action_sequence(self):
        for _ in range(8):
            yield self.environment.task.reference()


class CoverageConformance(test_utils.EnvironmentTestMixin, absltest.TestCase):
    def make_object_under_test(self):
        return tasks.load("coverage", **{**TINY, "steps": 3})

    def make_action_sequence(self):
        for _ in range(8):
            yield self.environment.task.mission.world.start_positions.copy()


class CoverageReferenceConformance(test_utils.EnvironmentTestMixin, absltest.TestCase):
    def make_object_under_test(self):
        return tasks.load("coverage", action="reference", map_shape=(3, 5), **{**TINY, "steps": 3})

    def make_action_sequence(self):
        start = self.environment.task.mission.world.start_positions
        for _ in range(8):
            yield np.column_stack([start, np.zeros((len(start), 4))])


# -- registry, physics, specs ---------------------------------------------------------------

def test_registry_and_load():
    assert tasks.task_names() == ["flight", "coverage"]
    with pytest.raises(ConfigError, match="unknown task 'swim'.*coverage, flight"):
        tasks.load("swim")
    with pytest.raises(ConfigError, match="command"):
        tasks.load("flight", command="warp")
    with pytest.raises(ConfigError, match="planner"):
        tasks.load("coverage", planner="voronoi", **TINY)


def test_physics_is_the_worlds_own_with_named_indexing():
    env = tasks.load("coverage", **TINY)
    world = env.task.mission.world
    assert env.physics.data.ptr is world.data and env.physics.model.ptr is world.model
    env.reset()
    env.step(world.start_positions + (2.0, 0.0, 0.0))
    assert env.physics.time() == pytest.approx(env.task.mission.spec.tick)
    for i in range(world.n_agents):
        np.testing.assert_array_equal(env.physics.named.data.xpos[f"drone{i}/quadrotor"], world.positions[i])
    assert env.control_timestep() == pytest.approx(env.task.mission.spec.tick)


def test_action_specs_are_exact():
    env = tasks.load("flight", command="thrust", agents=2, duration=0.1)
    vehicle = env.task.simulation.world.vehicle
    spec = env.action_spec()
    assert spec.shape == (2, 4) and spec.dtype == np.float64
    np.testing.assert_array_equal(spec.minimum, 0.0)
    np.testing.assert_array_equal(spec.maximum, vehicle.max_rotor_thrust)
    gains = load_gains()
    spec = tasks.load("flight", command="attitude", duration=0.1).action_spec()
    assert spec.shape == (1, 4)
    tilt = math.radians(gains.max_tilt_deg)
    np.testing.assert_allclose(spec.maximum[0], [tilt, tilt, math.pi, 4 * vehicle.max_rotor_thrust])
    spec = tasks.load("flight", command="velocity", duration=0.1).action_spec()
    np.testing.assert_allclose(spec.minimum[0], [-gains.xy_vel_max, -gains.xy_vel_max, -gains.descent_rate, -math.pi])
    np.testing.assert_allclose(spec.maximum[0], [gains.xy_vel_max, gains.xy_vel_max, gains.climb_rate, math.pi])
    assert tasks.load("flight", command="trajectory", duration=0.1).action_spec().shape == (1, 10)
    env = tasks.load("coverage", map_shape=(4, 7), **TINY)
    world = env.task.mission.world
    spec = env.action_spec()
    assert spec.shape == (3, 3)
    np.testing.assert_array_equal(spec.maximum[0], [60.0, 60.0, world.ceiling])
    obs_spec = env.observation_spec()
    assert obs_spec["coverage_map"].shape == (3, 4, 7) and obs_spec["coverage_map"].dtype == np.float32
    ts = env.reset()
    for key, s in obs_spec.items():
        s.validate(ts.observation[key])
    assert tasks.load("coverage", action="reference", **TINY).action_spec().shape == (3, 7)


@pytest.mark.parametrize("bad, words", [
    (np.zeros((2, 3)), "has shape (2, 3)"),
    (np.full((3, 3), 20.0) + [[0, 0, 0], [0, 0, 0], [0, 100.0, 0]], "[2, 1] (y) = 120 is outside [0, 60]"),
    (np.where(np.eye(3, dtype=bool), np.nan, 20.0), "[0, 0] (x) is nan"),
    (np.ones((3, 3), dtype=bool), "has dtype bool"),
    ([[1, 2], [3]], "is not an array"),
])
def test_bad_actions_raise_naming_the_spec_and_leave_the_episode(bad, words):
    env = tasks.load("coverage", **TINY)
    env.reset()
    good = env.task.mission.world.start_positions.copy()
    env.step(good)
    sim = env.task.mission.simulation
    ticks, qpos = sim.ticks, sim.world.qpos.copy()
    with pytest.raises(ConfigError) as info:
        env.step(bad)
    message = str(info.value)
    assert words in message
    assert "expected action of shape (3, 3), dtype float64" in message and "x in [0, 60]" in message
    assert sim.ticks == ticks
    np.testing.assert_array_equal(sim.world.qpos, qpos)
    assert env.step(good).mid() and sim.ticks == ticks + 1


def test_same_seed_same_episode_and_reset_replays_it():
    def episode(env, rng):
        lows, highs = env.action_spec().minimum, env.action_spec().maximum
        ts = env.reset()
        start = ts.observation["position"].copy()
        out = [ts.observation]
        while not ts.last():
            ts = env.step(np.clip(start + rng.normal(0.0, 3.0, start.shape), lows, highs))
            out.append({**ts.observation, "reward": ts.reward})
        return out

    a = tasks.load("coverage", **{**TINY, "steps": 5})
    b = tasks.load("coverage", **{**TINY, "steps": 5})
    first = episode(a, np.random.default_rng(7))
    for other in (episode(b, np.random.default_rng(7)), episode(a, np.random.default_rng(7))):
        assert len(other) == len(first) == 6
        for x, y in zip(first, other):
            assert x.keys() == y.keys()
            for key in x:
                np.testing.assert_array_equal(x[key], y[key])
    c = tasks.load("coverage", **{**TINY, "steps": 5, "seed": 3})
    assert not np.array_equal(c.reset().observation["position"], first[0]["position"])


# -- flight physics --------------------------------------------------------------------------

def test_hover_thrust_keeps_the_drone_level_and_in_place():
    env = tasks.load("flight", command="thrust", duration=2.0)
    hover = env.task.simulation.world.vehicle.hover_rotor_thrust
    ts = env.reset()
    start = ts.observation["position"].copy()
    while not ts.last():
        ts = env.step(np.full((1, 4), hover))
    assert env.task.simulation.ticks == 500
    assert np.abs(ts.observation["position"] - start).max() < 1e-6
    assert np.abs(ts.observation["velocity"]).max() < 1e-6
    assert _tilt_deg(ts.observation["quaternion"]).max() < 1e-6
    np.testing.assert_allclose(ts.observation["rotor_thrust"], hover)


def test_more_thrust_climbs_as_the_motor_lag_says():
    """10 % above hover on every rotor: the climb the motor lag and the hull's drag allow."""
    env = tasks.load("flight", command="thrust", duration=1.0)
    world = env.task.simulation.world
    v = world.vehicle
    ts = env.reset()
    while not ts.last():
        ts = env.step(np.full((1, 4), 1.1 * v.hover_rotor_thrust))
    # m dv/dt = 4 T(t) - m g - (rho Cd A_top / 2) v |v|, T lagging from hover to 1.1 hover
    tau, k = v.motor_time_constant, 0.5 * 1.225 * v.drag_coefficient * v.face_areas[2]
    dt, vz = 1e-5, 0.0
    for i in range(int(round(1.0 / dt))):
        thrust = 4 * v.hover_rotor_thrust * (1.0 + 0.1 * (1.0 - math.exp(-(i + 0.5) * dt / tau)))
        vz += dt * (thrust - v.weight - k * vz * abs(vz)) / v.mass
    assert ts.observation["velocity"][0, 2] == pytest.approx(vz, rel=0.01)
    assert np.abs(ts.observation["velocity"][0, :2]).max() < 1e-6


def test_attitude_command_tilts_the_drone_and_it_accelerates_that_way():
    env = tasks.load("flight", command="attitude", duration=1.0)
    weight = env.task.simulation.world.vehicle.weight
    roll = math.radians(8.0)
    ts = env.reset()
    while not ts.last():
        ts = env.step(np.array([[roll, 0.0, 0.0, weight / math.cos(roll)]]))
    obs = ts.observation
    assert _tilt_deg(obs["quaternion"])[0] == pytest.approx(8.0, abs=0.5)
    # a positive roll turns body z toward -y: the drone speeds up along -y, holding its height
    assert obs["velocity"][0, 1] < -0.5 and abs(obs["velocity"][0, 0]) < 0.05
    assert abs(obs["velocity"][0, 2]) < 0.2


def test_velocity_and_position_commands_are_flown():
    env = tasks.load("flight", command="velocity", duration=4.0)
    ts = env.reset()
    while not ts.last():
        ts = env.step(np.array([[1.5, -1.0, 0.0, 0.0]]))
    np.testing.assert_allclose(ts.observation["velocity"][0], [1.5, -1.0, 0.0], atol=0.1)
    env = tasks.load("flight", command="position", duration=6.0, agents=2)
    ts = env.reset()
    goal = ts.observation["position"] + (3.0, 2.0, -1.0)
    while not ts.last():
        ts = env.step(np.column_stack([goal, np.zeros(2)]))
    np.testing.assert_allclose(ts.observation["position"], goal, atol=0.05)


def test_reward_is_the_documented_tracking_score():
    env = tasks.load("flight", command="position", duration=1.0, agents=2)
    env.reset()
    world = env.task.simulation.world
    ref = env.task.reference()[:, :3]
    world.qpos[0, :3] = ref[0] + (0.6, 0.0, 0.0)
    world.qpos[1, :3] = ref[1] + (0.0, 0.05, 0.0)
    # tolerance's gaussian with value 0.1 at the margin: 0.1 ** (((d - bound) / margin) ** 2)
    expected = (0.1 ** ((0.6 - 0.1) ** 2) + 1.0) / 2
    assert env.task.get_reward(env.physics) == pytest.approx(expected, rel=1e-9)


# -- tuning through the flight task -----------------------------------------------------------

def test_flight_task_flies_the_tuners_manoeuvres_exactly():
    gains = load_gains()
    for name in ("circle", "tilt_recovery"):
        a, b = fly(name, gains), tasks.fly_in_task(name, gains)
        for field in ("t", "pos", "ref", "yaw", "tilt", "vel", "command"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=f"{name}.{field}")
        assert a.ground_contact == b.ground_contact and a.lap == b.lap
    ev_a = evaluate(gains, OPTIMIZE_MANOEUVRES, robustness=True)
    ev_b = evaluate(gains, OPTIMIZE_MANOEUVRES, robustness=True, flyer=tasks.fly_in_task)
    assert cost(ev_a) == cost(ev_b)
    # a worse gain set costs more on both paths alike
    worse = gains.replace(xy_p=gains.xy_p * 0.3)
    j = cost(evaluate(worse, OPTIMIZE_MANOEUVRES, robustness=True, flyer=tasks.fly_in_task))
    assert j == cost(evaluate(worse, OPTIMIZE_MANOEUVRES, robustness=True)) and j > cost(ev_a)


def test_short_search_on_the_flight_task_reaches_the_tuners_gains():
    start = load_gains().replace(xy_p=1.0, z_p=1.0)
    a = optimize(start, iterations=4, progress=None)
    b = optimize(start, iterations=4, progress=None, flyer=tasks.fly_in_task)
    assert a.gains == b.gains and a.cost == b.cost and a.start_cost == b.start_cost
    assert b.cost <= b.start_cost


def test_tune_cli_takes_the_flight_task_objective(tmp_path, capsys):
    from eval import tune

    save = tmp_path / "g.toml"
    code = tune.main(["--optimize", "--objective", "flight-task", "--iterations", "1", "--manoeuvres", "hover",
                      "--no-plots", "--out", str(tmp_path), "--save", str(save)])
    assert code in (0, 1) and save.exists()
    assert "--objective flight-task" in save.read_text()


# -- coverage against urbansim run --------------------------------------------------------------

def test_coverage_task_with_each_planner_equals_urbansim_run():
    results = _example("coverage_planners").main(
        ["--city", TINY["city"], "--agents", "3", "--steps", "12", "--points", "600", "--seed", "2"])
    assert len(results) == 6
    for planner, r in results.items():
        ref = run_mission(MissionConfig(planner=planner, **TINY)).metrics
        # flight modes are the planner's own annotation of its targets, not part of the
        # trajectory an action carries: everything else must be equal
        annotations = ("mode_share", "mode_share_by_agent", "planner_report")
        assert {k: v for k, v in r["metrics"].items() if k not in annotations} == \
            {k: v for k, v in ref.items() if k not in annotations}, planner
        # the rewards add up to the free ground covered
        assert r["reward"] / r["area_per_point"] == pytest.approx(ref["points_covered"], abs=1e-6)
    assert any(r["metrics"]["points_covered"] > 0 for r in results.values())


def test_coverage_map_counts_the_seen_points_around_each_drone():
    env = tasks.load("coverage", map_shape=(5, 7), map_resolution=4.0, **{**TINY, "steps": 8})
    task = env.task
    ts = env.reset()
    while not ts.last():
        ts = env.step(task.mission.world.start_positions + (1.0, 1.0, 0.0))
    points = task.mission.metrics.points
    covered = task.mission.metrics.per_point()["visits"] > 0
    assert covered.any()
    res = 4.0
    for i, (x, y, _) in enumerate(ts.observation["position"]):
        cx, cy = math.floor(x / res), math.floor(y / res)
        for r in range(5):
            for c in range(7):
                x0, y0 = (cx + c - 3) * res, (cy + r - 2) * res
                inside = (points[:, 0] >= x0) & (points[:, 0] < x0 + res) & (points[:, 1] >= y0) & (points[:, 1] < y0 + res)
                want = covered[inside].mean() if inside.any() else -1.0
                assert ts.observation["coverage_map"][i, r, c] == pytest.approx(want, abs=1e-6)


# -- examples ---------------------------------------------------------------------------------

def test_flight_example_flies_every_command():
    scores = _example("flight_scripted").main(["--duration", "1.0", "--agents", "2"])
    assert set(scores) == set(tasks.COMMANDS)
    # hover: every policy holds the drones on the reference
    assert all(s > 0.99 for s in scores.values()), scores
    circle = _example("flight_scripted").main(["--manoeuvre", "circle", "--duration", "3.0",
                                               "--commands", "trajectory,velocity,thrust"])
    # on the circle, hover thrust stays behind; the policies that follow the reference score more
    assert circle["trajectory"] > 0.5
    assert circle["thrust"] < circle["velocity"] and circle["thrust"] < circle["trajectory"]


def test_viewer_example_imports():
    module = _example("view_task")
    assert callable(module.main)
    from dm_control import viewer
    assert callable(viewer.launch)
