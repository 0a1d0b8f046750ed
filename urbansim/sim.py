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
import numba
import numpy as np

from urbansim.actuation import (FAULT_COMMAND, FAULT_NONE, FAULT_GROUNDED, FAULT_OUTSIDE, FAULT_PHYSICS, FAULT_SPEED,
                                FAULT_STATE, FAULT_STUCK, FAULT_TUMBLING, MAX_SPEED)
from urbansim.clearance import ContactGate
from urbansim.stepping import PhysicsStepper
from urbansim.protocols import (ContactEvent, FailureEvent, FlightController, GroundSensor, Planner, TickObserver,
                                TickState)
from urbansim.world import World

FAULT_REASONS = {
    FAULT_STATE: "state not finite or out of range",
    FAULT_COMMAND: "controller command not finite",
    FAULT_OUTSIDE: "left the world",
    FAULT_SPEED: f"diverged: speed above {MAX_SPEED} m/s",
    FAULT_PHYSICS: "MuJoCo found its accelerations not finite (bad qacc)",
}

# A drone that is down: each condition held this long (s) fails it, and cuts its rotors.
# A drone still in one at the end of the mission fails too: it ends down.
GROUNDED_TIME = 2.0     # below GROUND_HEIGHT: lying there, or hopping along it (no flight goes so low)
STUCK_TIME = 3.0        # touching a building, slower than SETTLED_SPEED
TUMBLE_TIME = 0.5       # tilted past TUMBLE_TILT_DEG, or body rates above TUMBLE_RATE
SETTLED_SPEED = 0.5     # m/s
GROUND_HEIGHT = 1.0     # m, the hull's centre above the ground (it is 0.15 m lying flat)
TUMBLE_TILT_DEG = 90.0  # deg: the rotors push sideways or down
TUMBLE_RATE = 25.0      # rad/s, several times any rate the controller commands
DOWN_REASONS = {
    FAULT_GROUNDED: f"down on the ground (below {GROUND_HEIGHT:g} m)",
    FAULT_STUCK: "stuck against a building",
    FAULT_TUMBLING: "tumbling (upside down or spinning)",
}

_TUMBLE_UP_Z = float(np.cos(np.radians(TUMBLE_TILT_DEG)))   # the body z axis's world z at the tilt limit


@numba.njit(cache=True)
def _grounded_or_tumbling(qpos, qvel, fault, ground_height, tumble_up_z, tumble_rate2, now):  # pragma: no cover
    """now[0] (grounded: below `ground_height`) and now[2] (tumbling: the body z axis's world
    z below `tumble_up_z`, or body rates above sqrt(`tumble_rate2`)) for every drone that has
    not failed; now[1] cleared. Returns whether any drone is grounded or tumbling."""
    anything = False
    for i in range(qpos.shape[0]):
        ok = fault[i] == FAULT_NONE
        x = qpos[i, 4]
        y = qpos[i, 5]
        up_z = 1.0 - 2.0 * (x ** 2 + y ** 2)
        rates = qvel[i, 3] * qvel[i, 3] + qvel[i, 4] * qvel[i, 4] + qvel[i, 5] * qvel[i, 5]
        now[0, i] = ok and qpos[i, 2] < ground_height
        now[1, i] = False
        now[2, i] = ok and (up_z < tumble_up_z or rates > tumble_rate2)
        anything = anything or now[0, i] or now[2, i]
    return anything


WARNING_NAMES = {int(w): name.removeprefix("mjWARN_").lower()
                 for name, w in mujoco.mjtWarning.__members__.items() if name != "mjNWARNING"}
_WARNING_LOG: list[str] = []   # MuJoCo's warning texts, in order (the handler below)
MAX_WARNING_TEXTS = 50


def _on_mujoco_warning(text: str) -> None:
    if len(_WARNING_LOG) < 10 * MAX_WARNING_TEXTS:
        _WARNING_LOG.append(text)


def capture_mujoco_warnings() -> None:
    """Route MuJoCo's warning texts here (process-wide), so they reach metrics.json instead
    of a MUJOCO_LOG.TXT in the current folder. mju_setLogHandler is not in the Python
    bindings of MuJoCo 4.0; mju_user_warning, its predecessor, still replaces the default
    (print and log file) when set."""
    if mujoco.get_mju_user_warning() is not _on_mujoco_warning:
        mujoco.set_mju_user_warning(_on_mujoco_warning)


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
                 contact_gate: bool = True, compiled_steps: bool = True) -> None:
        self.world = world
        self.planner = planner
        self.controller = controller
        self.sensor = sensor
        # the tick and the physics step are the mission spec's, like every shared quantity
        self.tick = world.spec.tick  # s
        self.substeps = world.spec.steps_per_tick
        self.observers = list(observers)
        self._reported = np.zeros(world.n_agents, dtype=bool)
        self.rng = rng
        self.contacts = ContactMonitor(world)
        # drones that cannot touch anything this tick skip the collision pass; the flight is
        # bit-identical without the gate (urbansim.clearance)
        self.gate = (ContactGate(world.model, world.city, world.drone_body_ids, world.drone_geom_ids, self.tick,
                                 world.vehicle.thrust_to_weight, world.spec.disturbance, world.rotors.drag_per_mass)
                     if contact_gate else None)
        self.failures: list[FailureEvent] = []
        self.ticks = 0  # completed
        self.step_index = 0
        self._started = False
        n = world.n_agents
        self._down_since = np.full((3, n), np.nan)   # onset (s) of grounded / stuck / tumbling, per drone
        self._down_onsets = False                     # whether any onset is held in _down_since
        self._down = np.zeros((3, n), dtype=bool)     # this tick's down flags (reused)
        self._snap_qpos = np.empty((n, 7))
        self._snap_qvel = np.empty((n, 6))
        self.warnings: dict[str, int] = {}           # MuJoCo warning counts over the mission
        self.warning_texts: list[str] = []
        self._texts_seen = len(_WARNING_LOG)
        capture_mujoco_warnings()
        # per-stage wall times, for benchmarks; costs two clock reads per physics step
        self.times: StageTimes | None = StageTimes() if profile else None
        # a controller that can fly the physics steps from its own compiled kernel does so
        # (urbansim.stepping): the same flight, without three Python calls a step; in the
        # ticks where the contact gate shows the contacts cannot run MuJoCo's arena out
        self.physics = PhysicsStepper(world)
        self.compiled_steps = compiled_steps and self.physics.available
        self._compiled_fly = None   # the controller's, bound at reset (the controller may be swapped)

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
        self._reported = np.zeros(w.n_agents, dtype=bool)
        self._down_since[:] = np.nan
        self._down_onsets = False
        self.warnings = {}
        self.warning_texts = []
        self._texts_seen = len(_WARNING_LOG)
        # the controller flies on the estimate where estimation noise is on; all else sees the truth
        self.controller.reset(w.vehicle, w.timestep, w.control_qpos, w.control_qvel)
        self._compiled_fly = getattr(self.controller, "fly", None) if self.compiled_steps else None
        self.planner.reset(w.spec, w.positions.copy(), self.rng)
        self._started = True

    def step(self, last: bool = False) -> TickState:
        """Advance one tick: plan, fly `substeps` physics steps, check faults, sense.

        `last`: the mission ends with this tick, so a drone that is down at all (on the
        ground, against a wall, tumbling) fails in it, however briefly it has been down."""
        if not self._started:
            self.reset()
        w = self.world
        times = self.times
        clock = _time.perf_counter
        t0 = clock() if times is not None else 0.0
        targets = self.planner.plan(self.time, w.positions.copy(), w.velocities.copy())
        self.controller.set_targets(targets)
        if self.gate is not None:
            self.gate.update(w.positions, w.velocities, w.rotors.wind_ahead(self.substeps))
        contacts: list[ContactEvent] = []
        np.copyto(self._snap_qpos, w.qpos)   # where to come back to if MuJoCo resets the world
        np.copyto(self._snap_qvel, w.qvel)
        if times is None:
            if (self._compiled_fly is not None and self.gate is not None
                    and self.physics.fits(self.gate.possible_pairs())):
                self._fly_tick_compiled(contacts)
            else:
                self._fly_tick(contacts)
        else:
            t1 = clock()
            times.planner += t1 - t0
            self._fly_tick_timed(contacts, times)
            t0 = clock()
        self.ticks += 1
        physics_failures = self._read_warnings()
        new_failures = physics_failures + self._check_faults() + self._check_down(final=last)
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

    def _fly_tick_compiled(self, contacts: list[ContactEvent]) -> None:
        """`_fly_tick` with the controller's kernel stepping the physics itself; it hands
        back after a step that leaves contacts (read here, as `_fly_tick` does) and before
        one that needs the air's next block of noise (drawn here)."""
        w = self.world
        fly = self._compiled_fly
        physics = self.physics
        data = w.data
        qpos, qvel = w.control_qpos, w.control_qvel
        base_time = self.time
        k0 = self.step_index
        done = 0
        while done < self.substeps:
            flown = fly(k0 + done, self.substeps - done, qpos, qvel, physics)
            done += flown
            if flown and data.ncon:
                self.contacts.update(data, base_time + done * w.timestep, contacts)
            physics.prepare()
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
        """Step `n_ticks` times, the last of them ending the mission; `progress(ticks_done)`
        is called after each tick."""
        state = None
        for k in range(n_ticks):
            state = self.step(last=k == n_ticks - 1)
            if progress is not None:
                progress(self.ticks)
        return state

    def _read_warnings(self) -> list[FailureEvent]:
        if not self.world.data.warning.number.any() and len(_WARNING_LOG) == self._texts_seen:
            return []   # the common tick: nothing to move (one read of every counter)
        return self._move_warnings()

    def _move_warnings(self) -> list[FailureEvent]:
        """Move MuJoCo's warning counters into `self.warnings` (the counters are cleared, so
        each tick reads only its own), and undo a world reset MuJoCo made for bad physics.

        MuJoCo resets every drone when one drone's accelerations are not finite. The world is
        put back where it was at the start of this tick (the others lose this tick's motion),
        and the drone whose degree of freedom MuJoCo names is failed and parked.
        """
        w = self.world
        data = w.data
        bad_dof = -1
        for code, name in WARNING_NAMES.items():
            stat = data.warning[code]
            if stat.number:
                self.warnings[name] = self.warnings.get(name, 0) + int(stat.number)
                if code in _RESET_WARNINGS:
                    bad_dof = int(stat.lastinfo)
                stat.number = 0
        if len(_WARNING_LOG) > self._texts_seen:
            room = max(MAX_WARNING_TEXTS - len(self.warning_texts), 0)
            self.warning_texts += [f"t = {self.time:.3f} s: {t}" for t in _WARNING_LOG[self._texts_seen:][:room]]
            self._texts_seen = len(_WARNING_LOG)
        if bad_dof < 0:
            return []
        agent = bad_dof // 6
        if not 0 <= agent < w.n_agents:
            raise SimulationDiverged(
                f"MuJoCo found non-finite accelerations and reset the world at t = {self.time:.3f} s, "
                f"at degree of freedom {bad_dof}, which is no drone's")
        rotors = w.rotors
        if rotors.failed[agent]:   # a parked drone blows up again: the world itself is broken
            raise SimulationDiverged(
                f"MuJoCo found non-finite accelerations and reset the world at t = {self.time:.3f} s, "
                f"again at drone {agent}, which had already failed; the mission cannot continue")
        np.copyto(w.qpos, self._snap_qpos)
        np.copyto(w.qvel, self._snap_qvel)
        data.time = self.time
        rotors.fault[agent] = FAULT_PHYSICS
        events = [FailureEvent(agent, self.time, FAULT_REASONS[FAULT_PHYSICS])]
        self._reported[agent] = True
        self._park(agent)
        mujoco.mj_forward(w.model, data)
        self.failures.extend(events)
        return events

    def _park(self, i: int) -> None:
        """Out of every collision and held against gravity where nothing else flies."""
        w = self.world
        w.model.geom_contype[w.drone_geom_ids[i]] = 0
        w.model.geom_conaffinity[w.drone_geom_ids[i]] = 0
        if self.gate is not None:
            self.gate.release(np.arange(w.n_agents) == i)
        w.model.body_gravcomp[w.drone_body_ids[i]] = 1.0
        w.qpos[i, :3] = w.rotors.park[i]
        w.qpos[i, 3:7] = (1.0, 0.0, 0.0, 0.0)
        w.qvel[i] = 0.0

    def _down_now(self) -> tuple[np.ndarray, bool]:
        """(3, n) bool: each drone on the ground (below GROUND_HEIGHT), touching a building while
        settled, and tumbling, now; and whether any is."""
        w = self.world
        data = w.data
        now = self._down
        anything = _grounded_or_tumbling(w.qpos, w.qvel, w.rotors.fault, GROUND_HEIGHT, _TUMBLE_UP_Z,
                                         TUMBLE_RATE ** 2, now)
        if data.ncon:
            settled = np.linalg.norm(w.velocities, axis=1) < SETTLED_SPEED
            geoms = data.contact.geom
            monitor = self.contacts
            for a, b in ((geoms[:, 0], geoms[:, 1]), (geoms[:, 1], geoms[:, 0])):
                drone = monitor.drone_of_geom[a]
                now[1, drone[(drone >= 0) & (monitor.building_of_geom[b] >= 0)]] = True
            now[1] &= settled
            now[1] &= ~w.rotors.failed
            anything = anything or bool(now[1].any())
        return now, anything

    def _check_down(self, final: bool = False) -> list[FailureEvent]:
        """Fail the drones that have been down (grounded, stuck, tumbling) long enough; at
        the end (`final`), every drone that is down at all."""
        now, anything = self._down_now()
        since = self._down_since
        if not anything:   # the common tick: nobody down, no onset to keep
            if self._down_onsets:
                since[:] = np.nan
                self._down_onsets = False
            return []
        self._down_onsets = True
        since[~now] = np.nan
        since[now & np.isnan(since)] = self.time
        limits = np.array([[GROUNDED_TIME], [STUCK_TIME], [TUMBLE_TIME]])
        due = now if final else now & (self.time - since >= limits - 1e-9)
        if not due.any():
            return []
        w = self.world
        events = []
        for i in np.flatnonzero(due.any(axis=0)):
            kind = int(np.flatnonzero(due[:, i])[0])
            code = (FAULT_GROUNDED, FAULT_STUCK, FAULT_TUMBLING)[kind]
            onset = float(since[kind, i])
            w.rotors.fault[i] = code
            self._reported[i] = True
            events.append(FailureEvent(int(i), onset, f"{DOWN_REASONS[code]} since t = {onset:.2f} s"
                                                       + (" (at the end of the mission)" if final else "")))
        since[:, due.any(axis=0)] = np.nan
        self.failures.extend(events)
        return events

    def _check_faults(self) -> list[FailureEvent]:
        """Report the drones the rotor kernel failed since the last tick."""
        w = self.world
        rotors = w.rotors
        newly = rotors.failed & ~self._reported
        if not newly.any():
            return []
        events = [FailureEvent(int(i), self.time, FAULT_REASONS[int(rotors.fault[i])]) for i in np.flatnonzero(newly)]
        for i in np.flatnonzero(newly & (rotors.fault == FAULT_STATE)):
            # a parked drone (the kernel moved it): out of every collision, held against gravity
            w.model.geom_contype[w.drone_geom_ids[i]] = 0
            w.model.geom_conaffinity[w.drone_geom_ids[i]] = 0
            if self.gate is not None:
                self.gate.release(np.arange(w.n_agents) == i)
            w.model.body_gravcomp[w.drone_body_ids[i]] = 1.0
            w.qvel[i] = 0.0
        self._reported |= newly
        self.failures.extend(events)
        return events
