"""The stepping loop: planner -> controller -> rotors -> physics -> sensing -> observers.

`Simulation.step()` advances exactly one planner tick and returns its `TickState`, so the
loop can be driven from outside (a dm_env task, a notebook) as well as by `run()`. The
loop knows the planner, controller and sensor only through `urbansim.protocols`.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass
from typing import Callable, Sequence

import mujoco
import numpy as np

from urbansim.actuation import (FAULT_COMMAND, FAULT_OUTSIDE, FAULT_SPEED, FAULT_STATE,
                                MAX_SPEED)
from urbansim.clearance import ContactGate
from urbansim.protocols import (ContactEvent, FailureEvent, FlightController, GroundSensor, Planner, TickObserver,
                                TickState)
from urbansim.world import World

FAULT_REASONS = {
    FAULT_STATE: "state not finite or out of range",
    FAULT_COMMAND: "controller command not finite",
    FAULT_OUTSIDE: "left the world",
    FAULT_SPEED: f"diverged: speed above {MAX_SPEED} m/s",
}


@dataclass
class StageTimes:
    """Wall seconds spent per stage of the loop (filled only when profiling)."""

    planner: float = 0.0
    control: float = 0.0
    physics: float = 0.0
    sensing: float = 0.0
    observers: float = 0.0
    other: float = 0.0
    ticks: int = 0

    def as_dict(self) -> dict[str, float]:
        return {"planner": self.planner, "control": self.control, "physics": self.physics,
                "sensing": self.sensing, "metrics": self.observers, "other": self.other}


class ContactMonitor:
    """Counts contact *events*: a pair counts once when it starts touching."""

    def __init__(self, world: World) -> None:
        model = world.model
        # geom id -> drone index / building index, -1 where it is neither
        self.drone_of_geom = np.full(model.ngeom, -1, dtype=np.int64)
        self.drone_of_geom[world.drone_geom_ids] = np.arange(world.n_agents)
        self.building_of_geom = np.full(model.ngeom, -1, dtype=np.int64)
        self.building_of_geom[world.building_geom_ids] = np.arange(len(world.building_geom_ids))
        self.ground = world.ground_geom_id
        self._active: set[tuple[int, int]] = set()

    def reset(self) -> None:
        self._active = set()

    def update(self, data: mujoco.MjData, time: float, out: list[ContactEvent]) -> None:
        if data.ncon == 0:
            self._active = set()
            return
        geoms = data.contact.geom
        pairs = {(int(min(a, b)), int(max(a, b))) for a, b in geoms}
        for a, b in pairs - self._active:
            da, db = self.drone_of_geom[a], self.drone_of_geom[b]
            if da < 0 and db < 0:
                continue
            if da >= 0 and db >= 0:
                out.append(ContactEvent(time, int(da), "agent", int(db)))
                continue
            agent, other = (da, b) if da >= 0 else (db, a)
            if other == self.ground:
                out.append(ContactEvent(time, int(agent), "ground", -1))
            else:
                out.append(ContactEvent(time, int(agent), "building", int(self.building_of_geom[other])))
        self._active = pairs


class SimulationDiverged(RuntimeError):
    """MuJoCo's physics blew up and reset mjData: every drone's state is lost."""


def data_reset_count(data: mujoco.MjData) -> int:
    """How many times MuJoCo has reset `data` after non-finite positions, velocities or accelerations."""
    return sum(data.warning[w].number for w in _RESET_WARNINGS)


_RESET_WARNINGS = (int(mujoco.mjtWarning.mjWARN_BADQACC), int(mujoco.mjtWarning.mjWARN_BADQVEL),
                   int(mujoco.mjtWarning.mjWARN_BADQPOS))


class Simulation:
    """One mission in one world, steppable a tick at a time."""

    def __init__(self, world: World, planner: Planner, controller: FlightController,
                 rng: np.random.Generator, sensor: GroundSensor | None = None,
                 observers: Sequence[TickObserver] = (), profile: bool = False,
                 contact_gate: bool = True) -> None:
        self.world = world
        self.planner = planner
        self.controller = controller
        self.sensor = sensor
        # the tick and the physics step are the mission spec's, like every shared quantity
        self.tick = world.spec.tick  # s
        self.substeps = world.spec.steps_per_tick
        self.observers = list(observers)
        self._resets = 0
        self._reported = np.zeros(world.n_agents, dtype=bool)
        self.rng = rng
        self.contacts = ContactMonitor(world)
        # drones that cannot touch anything this tick skip the collision pass; the flight is
        # bit-identical without the gate (urbansim.clearance)
        self.gate = (ContactGate(world.model, world.city, world.drone_body_ids, world.drone_geom_ids, self.tick,
                                 world.vehicle.thrust_to_weight, world.spec.disturbance)
                     if contact_gate else None)
        self.failures: list[FailureEvent] = []
        self.ticks = 0  # completed
        self.step_index = 0
        self._started = False
        # per-stage wall times, for benchmarks; costs two clock reads per physics step
        self.times: StageTimes | None = StageTimes() if profile else None

    @property
    def time(self) -> float:
        return self.ticks * self.tick

    def reset(self) -> None:
        w = self.world
        w.reset()
        if self.gate is not None:
            self.gate.reset(w.config.contacts)
        self.contacts.reset()
        self.failures = []
        self.ticks = 0  # completed
        self.step_index = 0
        self._resets = data_reset_count(w.data)
        self._reported = np.zeros(w.n_agents, dtype=bool)
        # the controller flies on the estimate where estimation noise is on; all else sees the truth
        self.controller.reset(w.vehicle, w.timestep, w.control_qpos, w.control_qvel)
        self.planner.reset(w.spec, w.positions.copy(), self.rng)
        self._started = True

    def step(self) -> TickState:
        """Advance one tick: plan, fly `substeps` physics steps, check faults, sense."""
        if not self._started:
            self.reset()
        w = self.world
        times = self.times
        clock = _time.perf_counter
        t0 = clock() if times is not None else 0.0
        targets = self.planner.plan(self.time, w.positions.copy(), w.velocities.copy())
        self.controller.set_targets(targets)
        if self.gate is not None:
            self.gate.update(w.positions, w.velocities)
        contacts: list[ContactEvent] = []
        if times is None:
            self._fly_tick(contacts)
        else:
            t1 = clock()
            times.planner += t1 - t0
            self._fly_tick_timed(contacts, times)
            t0 = clock()
        self.ticks += 1
        if data_reset_count(w.data) != self._resets:
            raise SimulationDiverged(
                f"MuJoCo found non-finite accelerations and reset the world at t = {self.time:.3f} s; "
                f"the mission cannot continue (last tick's targets: {targets.position.round(2).tolist()})")
        new_failures = self._check_faults()
        active = ~w.rotors.failed
        if times is not None:
            t1 = clock()
            times.other += t1 - t0
            t0 = t1
        if self.sensor is not None:
            observing, seen = self.sensor.observe(w.positions, w.quaternions, active)
        else:
            observing, seen = np.zeros(w.n_agents, dtype=bool), None
        if times is not None:
            t1 = clock()
            times.sensing += t1 - t0
            t0 = t1
        state = TickState(
            ticks=self.ticks, time=self.time, positions=w.positions, quaternions=w.quaternions,
            velocities=w.velocities, targets=targets, observing=observing, seen=seen,
            rotor_thrust=w.rotors.thrust, impulse=w.rotors.impulse, failed=w.rotors.failed,
            new_contacts=contacts, new_failures=new_failures)
        for observer in self.observers:
            observer.on_tick(state)
        if times is not None:
            times.observers += clock() - t0
            times.ticks += 1
        return state

    def _fly_tick(self, contacts: list[ContactEvent]) -> None:
        """The hot path: `substeps` of controller, rotors and physics."""
        w = self.world
        model, data, qpos, qvel = w.model, w.data, w.control_qpos, w.control_qvel
        controller_step = self.controller.step
        apply = w.rotors.apply
        step = mujoco.mj_step
        base_time = self.time
        k0 = self.step_index
        for k in range(self.substeps):
            apply(controller_step(k0 + k, qpos, qvel))
            step(model, data)
            if data.ncon:
                self.contacts.update(data, base_time + (k + 1) * w.timestep, contacts)
        self.step_index = k0 + self.substeps

    def _fly_tick_timed(self, contacts: list[ContactEvent], times: StageTimes) -> None:
        """`_fly_tick` with the controller and physics timed apart.

        A copy rather than a flag in `_fly_tick`: the hot path stays free of clock reads
        and branches, and benchmarks pay for their own timers.
        """
        w = self.world
        model, data, qpos, qvel = w.model, w.data, w.control_qpos, w.control_qvel
        controller_step = self.controller.step
        apply = w.rotors.apply
        step = mujoco.mj_step
        clock = _time.perf_counter
        base_time = self.time
        k0 = self.step_index
        control = physics = 0.0
        for k in range(self.substeps):
            t0 = clock()
            apply(controller_step(k0 + k, qpos, qvel))
            t1 = clock()
            step(model, data)
            if data.ncon:
                self.contacts.update(data, base_time + (k + 1) * w.timestep, contacts)
            physics += clock() - t1
            control += t1 - t0
        times.control += control
        times.physics += physics
        self.step_index = k0 + self.substeps

    def run(self, n_ticks: int, progress: Callable[[int], None] | None = None) -> TickState | None:
        """Step `n_ticks` times; `progress(ticks_done)` is called after each tick."""
        state = None
        for _ in range(n_ticks):
            state = self.step()
            if progress is not None:
                progress(self.ticks)
        return state

    def _check_faults(self) -> list[FailureEvent]:
        """Report the drones the rotor kernel failed since the last tick."""
        w = self.world
        rotors = w.rotors
        newly = rotors.failed & ~self._reported
        if not newly.any():
            return []
        events = [FailureEvent(int(i), self.time, FAULT_REASONS[int(rotors.fault[i])]) for i in np.flatnonzero(newly)]
        for i in np.flatnonzero(newly & (rotors.fault == FAULT_STATE)):
            # a parked drone: out of every collision and held against gravity
            w.model.geom_contype[w.drone_geom_ids[i]] = 0
            w.model.geom_conaffinity[w.drone_geom_ids[i]] = 0
            if self.gate is not None:
                self.gate.release(np.arange(w.n_agents) == i)
            w.model.body_gravcomp[w.drone_body_ids[i]] = 1.0
            w.qvel[i] = 0.0
        self._reported |= newly
        self.failures.extend(events)
        return events
