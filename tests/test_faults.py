"""Injected faults: the run finishes, each fault is recorded on its drone, the others fly on.

Each test builds a small mission, injects one fault part-way (a NaN state, gains that
destabilise one drone, a drone fired into a building or into another drone, a world
MuJoCo resets for bad accelerations, a contact buffer too small), flies it to the end and
checks the record against what the injection must cause.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from eval.mission import MissionConfig, _fly, build_mission, run_mission
from urbansim import sim as sim_module

STEPS = 80   # 8 s
BASE = dict(city="short-sparse", agents=3, steps=STEPS, points=500, planner="rectangular")


def _build(**overrides):
    config = MissionConfig(**{**BASE, **overrides}).validate()
    return config, build_mission(config)


class _At:
    """An observer that calls `action(world)` once, after tick `tick`."""

    def __init__(self, tick: int, action) -> None:
        self.tick, self.action, self.world = tick, action, None

    def on_tick(self, state) -> None:
        if state.ticks == self.tick:
            self.action(self.world)


def _fly_with(config, mission, *observers):
    for o in observers:
        o.world = mission.world
        mission.simulation.observers.append(o)
    return _fly(mission, config, None, None, None, None)


def _failed(result) -> dict[int, dict]:
    return {f["agent"]: f for f in result.metrics["failures"]}


def _others_fine(result, bad: set[int]) -> None:
    m = result.metrics
    assert m["ticks"] == STEPS   # the run finished
    for i in range(result.config.agents):
        if i in bad:
            continue
        assert i not in _failed(result)
        assert math.isfinite(m["distance_flown"][i]) and m["distance_flown"][i] > 1.0, m["distance_flown"]
    assert m["coverage_percent"] > 0.0



class MotorCut:
    """The mission's own controller, except that one drone's rotors get nothing from physics
    step `from_step` on (a motor failure)."""

    def __init__(self, normal, drone: int, from_step: int):
        self.normal, self.drone, self.from_step = normal, drone, from_step

    def reset(self, *args):
        self.normal.reset(*args)

    def set_targets(self, targets):
        self.normal.set_targets(targets)

    def step(self, k, qpos, qvel):
        command = self.normal.step(k, qpos, qvel)
        if k >= self.from_step:
            command = command.copy()
            command[self.drone] = 0.0
        return command


def test_nan_state_mid_run_fails_that_drone_alone():
    config, mission = _build()

    def poison(world):
        world.qpos[1, 0] = np.nan
    result = _fly_with(config, mission, _At(20, poison))
    failed = _failed(result)
    assert set(failed) == {1} and "not finite" in failed[1]["reason"]
    assert failed[1]["time"] == pytest.approx(2.1)   # found in the next tick's first physics step
    assert result.metrics["failed_agents"] == result.metrics["failures"]
    _others_fine(result, {1})


def test_gains_that_destabilise_one_drone_fail_it_with_a_cause():
    from controllers import CascadeController, load_gains

    config, mission = _build()
    sim = mission.simulation
    normal = sim.controller
    gains = load_gains(None)
    wild = CascadeController(gains=dataclasses.replace(
        gains, **{f.name: 1e5 for f in dataclasses.fields(gains) if f.name.endswith("_p")}), guard=mission.guard)

    class OneWild:
        def reset(self, *args):
            normal.reset(*args)
            wild.reset(*args)

        def set_targets(self, targets):
            normal.set_targets(targets)
            wild.set_targets(targets)

        def step(self, k, qpos, qvel):
            command = normal.step(k, qpos, qvel).copy()
            command[2] = wild.step(k, qpos, qvel)[2]
            return command

    sim.controller = OneWild()
    result = _fly_with(config, mission)
    failed = _failed(result)
    assert set(failed) == {2}, failed
    # its own cause, from the list of ways a drone goes down or diverges
    assert any(word in failed[2]["reason"] for word in ("tumbling", "ground", "building", "diverged", "left the world"))
    assert 0.0 < failed[2]["time"] < STEPS * config.tick
    _others_fine(result, {2})


def _aim(world, i: int, start: np.ndarray, velocity: np.ndarray) -> None:
    world.qpos[i, :3] = start
    world.qpos[i, 3:7] = (1.0, 0.0, 0.0, 0.0)
    world.qvel[i] = 0.0
    world.qvel[i, :3] = velocity


def _clear_approach(city, length: float = 5.0, width: float = 1.6):
    """(building, start xy, unit direction, distance to its wall): a straight run of open
    air `length` m long and `width` m wide that ends square on some building's wall."""
    from shapely.geometry import LineString

    others = {id(b): b.polygon for b in city.buildings}
    for b in sorted(city.buildings, key=lambda b: -b.height):
        c = b.polygon.centroid
        for d in ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)):
            d = np.array(d)
            far = np.array([c.x, c.y]) - d * (length + 100.0)
            hit = LineString([far, (c.x, c.y)]).intersection(b.polygon.exterior)
            wall = min((np.array(p.coords[0]) for p in getattr(hit, "geoms", [hit])),
                       key=lambda p: np.linalg.norm(p - far))
            start = wall - d * length
            corridor = LineString([start, wall - d * 0.01]).buffer(width / 2, cap_style="flat")
            inside = 5.0 < start[0] < city.extent[0] - 5 and 5.0 < start[1] < city.extent[1] - 5
            if inside and not any(corridor.intersects(p) for k, p in others.items() if k != id(b)) \
                    and not corridor.intersects(b.polygon.buffer(-0.01)):
                return b, start, d, float(np.linalg.norm(wall - start))
    raise AssertionError("no clear approach in this city")


def test_a_drone_fired_into_a_building_at_full_speed_is_recorded_on_that_drone():
    config, mission = _build()
    building, start_xy, direction, distance = _clear_approach(mission.world.city)
    z = min(0.5 * building.height, config.altitude)
    speed = 12.0   # m/s, the controller's top speed or more
    gap = distance - 0.5   # the hull is 1 m wide: its face is 0.5 m ahead of its centre
    fired_at = 30 * config.tick
    result = _fly_with(config, mission, _At(30, lambda w: _aim(w, 0, np.array([*start_xy, z]),
                                                                np.array([*(speed * direction), 0.0]))))
    m = result.metrics
    assert m["building_contacts_by_agent"][0] >= 1 and m["building_contacts_by_agent"][1:] == [0, 0]
    # drag and the controller only slow it: the wall is reached no sooner than gap / speed
    first = m["first_building_contact_time"]
    assert fired_at + gap / speed - 0.01 <= first <= fired_at + 3 * gap / speed, (first, fired_at + gap / speed)
    failed = _failed(result)
    assert set(failed) <= {0}
    if failed:   # a crash that ends on the ground or against the wall is a failure with its cause
        assert failed[0]["time"] >= first and any(w in failed[0]["reason"] for w in ("ground", "building", "tumbling"))
    _others_fine(result, {0})


def test_two_drones_flown_into_each_other_record_one_contact_on_both():
    config, mission = _build()
    z = config.altitude
    city = mission.world.city
    # a free stretch of sky: above the tallest roof, over the map's middle
    z = city.tallest + 10.0
    cx, cy = 0.5 * city.extent[0], 0.5 * city.extent[1]
    speed, gap = 8.0, 6.0   # centres 6 m apart, hulls 1 m wide: 5 m to close at 16 m/s

    def collide(world):
        _aim(world, 0, np.array([cx - gap / 2, cy, z]), np.array([speed, 0.0, 0.0]))
        _aim(world, 1, np.array([cx + gap / 2, cy, z]), np.array([-speed, 0.0, 0.0]))
    fired_at = 30 * config.tick
    result = _fly_with(config, mission, _At(30, collide))
    m = result.metrics
    assert m["agent_contacts"] >= 1
    assert m["agent_contacts_by_agent"][0] >= 1 and m["agent_contacts_by_agent"][1] >= 1
    assert m["agent_contacts_by_agent"][2] == 0
    first = m["first_agent_contact_time"]
    assert fired_at + (gap - 1.0) / (2 * speed) - 0.01 <= first <= fired_at + 2 * (gap - 1.0) / (2 * speed)
    assert set(_failed(result)) <= {0, 1}
    _others_fine(result, {0, 1})


def test_mujoco_resetting_the_world_for_bad_accelerations_fails_one_drone(tmp_path, monkeypatch):
    import eval.mission as mission_module

    monkeypatch.chdir(tmp_path)   # where MuJoCo's default handler would write MUJOCO_LOG.TXT
    built = {}

    def build(config, observers=(), profile=False):
        mission = real_build(config, observers, profile)
        rotors = mission.world.rotors
        apply = rotors.apply
        count = {"k": 0}

        def apply_then_break(command):
            apply(command)
            count["k"] += 1
            if count["k"] == 25 * 20 + 3:   # mid-tick, in tick 21: a force no physics can take, on drone 1
                mission.world.xfrc[1, 2] = 1e20
        rotors.apply = apply_then_break
        # the fault goes in between the rotors and MuJoCo: a hook only the Python loop has
        mission.simulation.compiled_steps = False
        built["mission"] = mission
        return mission
    real_build = mission_module.build_mission
    monkeypatch.setattr(mission_module, "build_mission", build)
    config = MissionConfig(**BASE).validate()
    out = tmp_path / "run"
    result = run_mission(config, out_dir=out)
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["mujoco_warnings"]["counts"].get("badqacc", 0) >= 1
    assert any("QACC" in t for t in doc["mujoco_warnings"]["texts"])
    failed = _failed(result)
    assert set(failed) == {1} and "qacc" in failed[1]["reason"]
    assert failed[1]["time"] == pytest.approx(2.1)
    _others_fine(result, {1})
    # the world was put back: the others are where they flew, not at MuJoCo's reset pose
    world = built["mission"].world
    assert np.isfinite(world.qpos).all()
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists() and not (Path.cwd() / "MUJOCO_LOG.TXT").exists()


def test_a_full_contact_buffer_warning_reaches_metrics_json_and_fails_no_drone(tmp_path, monkeypatch):
    """MuJoCo raises mjWARN_CONTACTFULL when the arena has no room for more contacts and
    drops the rest. In this model a smaller arena runs out of stack first (a FatalError, the
    next test), so the warning is raised here as MuJoCo does: its counter, mid-step."""
    import eval.mission as mission_module
    import mujoco

    def build(config, observers=(), profile=False):
        mission = real_build(config, observers, profile)
        rotors, data = mission.world.rotors, mission.world.data
        apply = rotors.apply
        count = {"k": 0}

        def apply_then_warn(command):
            apply(command)
            count["k"] += 1
            if count["k"] in (25 * 30 + 1, 25 * 30 + 2):
                stat = data.warning[int(mujoco.mjtWarning.mjWARN_CONTACTFULL)]
                stat.number += 1
                stat.lastinfo = 99
        rotors.apply = apply_then_warn
        # the fault goes in between the rotors and MuJoCo: a hook only the Python loop has
        mission.simulation.compiled_steps = False
        return mission
    real_build = mission_module.build_mission
    monkeypatch.setattr(mission_module, "build_mission", build)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "run"
    result = run_mission(MissionConfig(**BASE).validate(), out_dir=out)
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["mujoco_warnings"]["counts"] == {"contactfull": 2}
    assert result.metrics["failures"] == []
    _others_fine(result, set())
    assert os.listdir(tmp_path) == ["run"]   # no MUJOCO_LOG.TXT


def test_an_arena_too_small_for_the_contacts_is_one_line_and_no_result(tmp_path, monkeypatch, capsys):
    """Drones piled into one spot in a world whose arena (<size memory>) holds no more than a
    few contacts: MuJoCo's fatal error (mj_stackAlloc out of memory) ends the run with one
    line and exit 1, and nothing is written."""
    import eval.mission as mission_module
    import urbansim.world as world_module
    from eval.cli import main

    real_spec = world_module.build_mjspec

    def small_arena(*args, **kwargs):
        spec = real_spec(*args, **kwargs)
        spec.memory = 10000   # enough to fly apart, not for a pile-up's contacts
        return spec
    real_build = mission_module.build_mission

    def build(config, observers=(), profile=False):
        mission = real_build(config, observers, profile)
        city = mission.world.city
        z = city.tallest + 10.0
        cx, cy = 0.5 * city.extent[0], 0.5 * city.extent[1]

        def pile(world):
            for i in range(3):
                _aim(world, i, np.array([cx + 0.3 * i, cy, z + 0.1 * i]), np.zeros(3))
        at = _At(20, pile)
        at.world = mission.world
        mission.simulation.observers.append(at)
        return mission
    monkeypatch.setattr(world_module, "build_mjspec", small_arena)
    monkeypatch.setattr(mission_module, "build_mission", build)
    monkeypatch.chdir(tmp_path)
    code = main(["run", "--city", "short-sparse", "--agents", "3", "--steps", "40", "--points", "300",
                 "--planner", "rectangular", "--quiet", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("urbansim: error: MuJoCo stopped the simulation") and "memory" in lines[0]
    assert os.listdir(tmp_path) == []


def test_a_drone_that_ends_lying_on_the_ground_counts_as_failed():
    config, mission = _build()
    sim = mission.simulation
    normal = sim.controller
    cut_from = (STEPS - 25) * mission.spec.steps_per_tick   # 2.5 s before the end: it falls, lands,
    # and lies there for less than GROUNDED_TIME: only the end-of-mission check can catch it

    sim.controller = MotorCut(normal, 0, cut_from)
    result = _fly_with(config, mission)
    failed = _failed(result)
    assert set(failed) == {0} and "ground" in failed[0]["reason"] and "end" in failed[0]["reason"], failed
    # it fell from the sensing altitude: landed no sooner than free fall allows
    fall = math.sqrt(2 * (config.altitude - 0.2) / 9.81)
    assert (STEPS - 25) * config.tick + fall - 0.1 <= failed[0]["time"] <= STEPS * config.tick
    assert result.metrics["ground_contacts"] >= 1
    _others_fine(result, {0})


def test_a_drone_down_for_long_fails_mid_run_and_its_rotors_stay_cut():
    config, mission = _build()
    sim = mission.simulation
    normal = sim.controller
    cut = 10 * mission.spec.steps_per_tick   # its motors die at 1 s

    sim.controller = MotorCut(normal, 1, cut)   # it falls and lies on the ground
    result = _fly_with(config, mission)
    failed = _failed(result)
    assert set(failed) == {1} and "on the ground" in failed[1]["reason"] and "end" not in failed[1]["reason"]
    # down (its onset) after the fall from the sensing altitude; failed GROUNDED_TIME later
    fall = math.sqrt(2 * (config.altitude - 0.2) / 9.81)
    assert 1.0 + fall - 0.1 <= failed[1]["time"] < STEPS * config.tick - sim_module.GROUNDED_TIME
    assert mission.world.rotors.failed[1] and mission.world.positions[1, 2] < 1.0
    _others_fine(result, {1})


def test_a_drone_put_down_just_before_the_last_tick_fails_in_it():
    config, mission = _build()
    # after tick STEPS - 1, drone 0 is set down 0.3 m up, at rest: only the last tick sees it down
    drop = _At(STEPS - 1, lambda w: _aim(w, 0, np.array([*w.qpos[0, :2], 0.3]), np.zeros(3)))
    result = _fly_with(config, mission, drop)
    failed = _failed(result)
    assert set(failed) == {0} and "end of the mission" in failed[0]["reason"], failed
    assert failed[0]["time"] == pytest.approx(STEPS * config.tick)
    _others_fine(result, {0})
