"""Standard manoeuvres on the real MuJoCo model, their metrics, requirements and a gain search.

Every manoeuvre flies one drone, headless, in an empty 100 m x 100 m city with motor lag,
rotor thrust limits, drag and ground contact on, driven the way `urbansim.sim` drives a
mission: targets once per 0.1 s planner tick (trajectories as position, velocity and
acceleration samples), then `rotors.apply(controller.step(k, qpos, qvel)); mj_step` per
physics step:

    hover          10 s hold at 20 m
    lateral_step   5 m step in x at 20 m, 8 s
    climb          5 m step up from 20 m, 8 s
    yaw_step       90 deg heading step, 6 s
    circle         5 m radius at 3 m/s, position + velocity + acceleration reference, 2 laps
    figure_eight   lemniscate 10 m x 5 m, 3 m/s peak, same feed-forward, 2 laps
    tilt_recovery  released at rest, 45 deg roll, 5 m up: hold the release point, 5 s

and, added to those, the limits and the disturbances (flown by `fly` alone, whatever the
flyer):

    climb_ramp        velocity reference 5 m/s up (twice the shipped climb rate) for 3 s, then hold
    descent_ramp      velocity reference 3 m/s down (twice the shipped descent rate) for 3 s, then hold
    turbulence_hover  30 s hold in moderate Dryden turbulence (level at the 4 m sensing altitude)
    push              10 s hold with a constant 3 N push along x from t = 1 s
    gust              10 s hold through a 1-cosine gust of 4 m/s peak over 2 s (drag 3 N at its peak)
    noisy_step        the 5 m lateral step flown on the noisy GNSS/IMU state estimate

Metrics per manoeuvre (`ManoeuvreMetrics`): 10-90 % rise time, overshoot %, 2 % settling
time, steady-state error (mean over the last second), RMS tracking error (after the first
lap for trajectories), peak tilt, rotor saturation (share of steps with a rotor command at
0 or at its limit, and the peak command over the limit), command roughness, peak speed.

`optimize` searches a few gains with bounded Nelder-Mead on `cost` (defined there), which
also flies a robustness check with the motors twice as slow as the model's.
"""

from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Callable, Sequence

import mujoco
import numpy as np

from controllers.cascade import CascadeController
from controllers.gains import ControllerGains
from urbansim.protocols import Targets

BASE_MANOEUVRES = ("hover", "lateral_step", "climb", "yaw_step", "circle", "figure_eight", "tilt_recovery")
LIMIT_MANOEUVRES = ("climb_ramp", "descent_ramp")
DISTURBANCE_MANOEUVRES = ("turbulence_hover", "push", "gust", "noisy_step")
MANOEUVRES = BASE_MANOEUVRES + LIMIT_MANOEUVRES + DISTURBANCE_MANOEUVRES
RAMP_UP = 5.0            # m/s, climb_ramp reference speed
RAMP_DOWN = 3.0          # m/s, descent_ramp reference speed
RAMP_TIME = 3.0          # s, how long the ramps' reference moves
PUSH = 3.0               # N, the push
PUSH_START = 1.0         # s
GUST_START = 1.0         # s
RECOVERY_BAND = 0.05     # m, "recovered": the position error stays within this
ALTITUDE = 20.0          # m, start altitude of every manoeuvre but tilt_recovery
TILT_ALTITUDE = 5.0      # m, release altitude of tilt_recovery
TILT_DEG = 45.0          # deg, initial roll of tilt_recovery
STEP = 5.0               # m, lateral and climb step size
YAW_STEP = math.pi / 2   # rad
RADIUS = 5.0             # m, circle
SPEED = 3.0              # m/s, circle and figure-eight peak speed
EIGHT_A = 5.0            # m, figure-eight half length (the width is half of it)
LEVEL_DEG = 2.0          # deg, "level" for tilt_recovery
START_XY = (50.0, 50.0)  # m
DURATIONS = {"hover": 10.0, "lateral_step": 8.0, "climb": 8.0, "yaw_step": 6.0,
             "circle": 2 * 2 * math.pi * RADIUS / SPEED,
             "figure_eight": 2 * 2 * math.pi * EIGHT_A * math.sqrt(2) / SPEED,
             "tilt_recovery": 5.0, "climb_ramp": 8.0, "descent_ramp": 8.0, "turbulence_hover": 30.0,
             "push": 10.0, "gust": 10.0, "noisy_step": 8.0}


@dataclass
class Trace:
    """What one manoeuvre recorded, one row per physics step (after the step)."""

    name: str
    t: np.ndarray            # (m,) s
    pos: np.ndarray          # (m, 3) m
    ref: np.ndarray          # (m, 3) m, the reference position at that time
    yaw: np.ndarray          # (m,) rad, unwrapped
    ref_yaw: np.ndarray      # (m,) rad
    tilt: np.ndarray         # (m,) deg, angle of body z from vertical
    vel: np.ndarray          # (m, 3) m/s, world frame
    command: np.ndarray      # (m, 4) N, rotor commands
    max_rotor: float         # N, the rotor limit
    ground_contact: bool     # any contact with the ground
    lap: float = 0.0         # s, first lap length (trajectories), 0 otherwise
    start: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass
class ManoeuvreMetrics:
    """Step-response and tracking numbers of one manoeuvre (SI; tilt in deg)."""

    name: str
    rise_time: float = math.nan          # s, 10 % -> 90 % of the step
    overshoot_pct: float = math.nan      # % of the step size
    settling_time: float = math.nan      # s, last exit from the 2 % band (inf: never settled)
    inside_0p1_time: float = math.nan    # s, last time the position error was above 0.1 m
    steady_state_error: float = math.nan  # m (rad for yaw_step), mean over the last 1 s
    rms_error: float = math.nan          # m, RMS position error (after the first lap for trajectories)
    position_std: float = math.nan       # m, sqrt of the summed per-axis variances (hover)
    peak_tilt_deg: float = math.nan      # deg
    saturation_fraction: float = math.nan  # share of steps with a rotor at 0 or at its limit
    peak_command_ratio: float = math.nan   # max rotor command / rotor limit
    command_roughness: float = math.nan    # RMS step-to-step change of the rotor commands / limit
    min_altitude: float = math.nan       # m, lowest body height
    level_time: float = math.nan         # s, last time the tilt was above LEVEL_DEG
    final_tilt_deg: float = math.nan     # deg, at the end
    final_speed: float = math.nan        # m/s, at the end
    peak_speed: float = math.nan         # m/s, along the step (horizontal or vertical)
    peak_climb: float = math.nan         # m/s, fastest flown climb
    peak_descent: float = math.nan       # m/s, fastest flown descent
    flown_tilt_deg: float = math.nan     # deg, peak tilt of the flight (tilt_recovery: once back within half its release tilt)
    spread_rms: float = math.nan         # m, RMS position error (disturbed holds)
    spread_p95: float = math.nan         # m, its 95th percentile
    peak_offset: float = math.nan        # m, largest position error (push, gust)
    recovery_time: float = math.nan      # s, from the disturbance's start until the error stays within RECOVERY_BAND
    ground_contact: bool = False

    def summary(self) -> str:
        parts = []
        for key, label, unit in (("rise_time", "rise", "s"), ("overshoot_pct", "overshoot", "%"),
                                 ("settling_time", "settle2%", "s"), ("inside_0p1_time", "in0.1m", "s"),
                                 ("steady_state_error", "sse", ""), ("rms_error", "rms", "m"),
                                 ("position_std", "std", "m"), ("peak_tilt_deg", "tilt", "deg"),
                                 ("saturation_fraction", "sat", ""), ("peak_command_ratio", "cmd/max", ""),
                                 ("command_roughness", "rough", ""),
                                 ("peak_speed", "vmax", "m/s"), ("min_altitude", "min_z", "m"),
                                 ("level_time", "level", "s"), ("spread_rms", "spread", "m"),
                                 ("spread_p95", "p95", "m"), ("peak_offset", "offset", "m"),
                                 ("recovery_time", "recover", "s"), ("peak_climb", "up", "m/s"),
                                 ("peak_descent", "down", "m/s")):
            v = getattr(self, key)
            if isinstance(v, float) and math.isnan(v):
                continue
            parts.append(f"{label} {v:.3g}{unit}")
        return ", ".join(parts)


@dataclass(frozen=True)
class Requirement:
    """One performance requirement and how a run did against it."""

    name: str
    value: float
    limit: float
    unit: str
    passed: bool

    def line(self) -> str:
        verdict = "PASS" if self.passed else "FAIL"
        return f"{verdict}  {self.name}: {self.value:.4g} {self.unit} (limit {self.limit:g} {self.unit})"


def at_most(name: str, value: float, limit: float, unit: str) -> Requirement:
    """A requirement that `value` stays at or under `limit`."""
    return Requirement(name, value, limit, unit, value <= limit)


@dataclass
class Evaluation:
    gains: ControllerGains
    traces: dict[str, Trace]
    metrics: dict[str, ManoeuvreMetrics]
    requirements: list[Requirement]
    robustness: list[Requirement] = field(default_factory=list)  # same checks, slower motors
    robust_metrics: dict[str, ManoeuvreMetrics] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return all(r.passed for r in self.requirements)


# -- flying -------------------------------------------------------------------------------

def manoeuvre_disturbance(name: str):
    """The `urbansim.disturbance.DisturbanceSpec` manoeuvre `name` flies in (None: still air)."""
    from urbansim import defaults
    from urbansim.disturbance import DisturbanceSpec

    if name == "turbulence_hover":
        # the level of the mission's sensing altitude, not of the 20 m the manoeuvre flies at
        return DisturbanceSpec(turbulence="moderate", turbulence_height=defaults.SENSING_ALTITUDE)
    if name == "gust":
        # random gusts practically never (the one gust is scheduled at GUST_START)
        return DisturbanceSpec(gusts=True, gust_speed=4.0, gust_duration=2.0, gust_interval=1e5)
    if name == "noisy_step":
        return DisturbanceSpec(estimation_noise=True)
    return None


@lru_cache(maxsize=8)
def tuning_world(motor_lag_factor: float = 1.0, disturbance=None):
    """One drone in an empty city: drag, motor lag, thrust limits, contacts on (cached).

    `motor_lag_factor` != 1 builds the same drone with its motor time constant scaled, for
    the robustness check (the controller does not know the motor lag, so this is a model
    error it must tolerate). `disturbance` (a `DisturbanceSpec`) puts it in wind or on a
    noisy estimate.
    """
    return build_tuning_world(motor_lag_factor, disturbance=disturbance)


def build_tuning_world(motor_lag_factor: float = 1.0, n_agents: int = 1, tick: float | None = None,
                       disturbance=None):
    """A new world like `tuning_world`'s (an empty 100 m x 100 m city, sensing altitude
    ALTITUDE) with `n_agents` drones and a planner tick of `tick` s (default: the mission
    default)."""
    from urbansim import defaults
    from urbansim.city import City
    from urbansim.disturbance import DisturbanceSpec
    from urbansim.spec import MissionSpec, SensingSpec
    from urbansim.vehicle import QUADROTOR_XML
    from urbansim.world import WorldConfig, build_world

    tick = defaults.TICK if tick is None else tick
    disturbance = DisturbanceSpec() if disturbance is None else disturbance

    def open_world(vehicle_xml: str) -> MissionSpec:
        # the manoeuvres start hovering at ALTITUDE: that is this open world's sensing altitude
        return MissionSpec(city=City("open", (100.0, 100.0), ()), sensing=SensingSpec(altitude=ALTITUDE),
                           tick=tick, vehicle_xml=vehicle_xml, disturbance=disturbance)

    config = WorldConfig(n_agents=n_agents, seed=0)
    xml = str(QUADROTOR_XML)
    if motor_lag_factor != 1.0:
        import tempfile

        vehicle = mujoco.MjSpec.from_file(xml)
        numeric = vehicle.numeric("motor_time_constant")
        numeric.data = [float(numeric.data[0]) * motor_lag_factor]
        with tempfile.TemporaryDirectory(prefix="urbansim-tune-") as tmp:
            path = Path(tmp) / f"quadrotor_lag{motor_lag_factor:g}.xml"
            path.write_text(vehicle.to_xml())
            return build_world(open_world(str(path)), config, keep_spec=False)
    return build_world(open_world(xml), config, keep_spec=False)


def _reference(name: str, start: np.ndarray) -> Callable[[np.ndarray], tuple[np.ndarray, ...]] | None:
    """(position, velocity, acceleration) (m, 3) of the manoeuvre's trajectory at times (m,),
    or None for a fixed target."""
    if name in LIMIT_MANOEUVRES:
        speed = RAMP_UP if name == "climb_ramp" else -RAMP_DOWN

        def ramp(t: np.ndarray) -> tuple[np.ndarray, ...]:
            moving = t < RAMP_TIME
            z = np.zeros_like(t)
            up = speed * np.minimum(t, RAMP_TIME)
            return (start + np.column_stack([z, z, up]), np.column_stack([z, z, np.where(moving, speed, 0.0)]),
                    np.column_stack([z, z, z]))
        return ramp
    if name == "circle":
        w = SPEED / RADIUS
        centre = start - (RADIUS, 0.0, 0.0)

        def circle(t: np.ndarray) -> tuple[np.ndarray, ...]:
            c, s, z = np.cos(w * t), np.sin(w * t), np.zeros_like(t)
            return (centre + RADIUS * np.column_stack([c, s, z]), RADIUS * w * np.column_stack([-s, c, z]),
                    -RADIUS * w * w * np.column_stack([c, s, z]))
        return circle
    if name == "figure_eight":
        a = EIGHT_A
        w = SPEED / (a * math.sqrt(2.0))

        def eight(t: np.ndarray) -> tuple[np.ndarray, ...]:
            s1, c1, s2, c2, z = np.sin(w * t), np.cos(w * t), np.sin(2 * w * t), np.cos(2 * w * t), np.zeros_like(t)
            return (start + a * np.column_stack([s1, 0.5 * s2, z]), a * w * np.column_stack([c1, c2, z]),
                    -a * w * w * np.column_stack([s1, 2 * s2, z]))
        return eight
    return None


def _fixed_target(name: str, start: np.ndarray, yaw0: float) -> tuple[np.ndarray, float]:
    if name in ("lateral_step", "noisy_step"):
        return start + (STEP, 0.0, 0.0), yaw0
    if name == "climb":
        return start + (0.0, 0.0, STEP), yaw0
    if name == "yaw_step":
        return start.copy(), yaw0 + YAW_STEP
    return start.copy(), yaw0


def check_manoeuvre(name: str) -> str:
    """`name` if it is a manoeuvre; a ConfigError naming the known ones otherwise."""
    if name not in MANOEUVRES:
        from urbansim.errors import ConfigError
        raise ConfigError("manoeuvres", f"unknown manoeuvre {name!r}; known: {', '.join(MANOEUVRES)}")
    return name


def manoeuvre_start(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Where manoeuvre `name` starts: body position (3,) m and quaternion (4,) (w, x, y, z), at rest."""
    check_manoeuvre(name)
    if name == "tilt_recovery":
        half = math.radians(TILT_DEG) / 2
        return np.array([*START_XY, TILT_ALTITUDE]), np.array([math.cos(half), math.sin(half), 0.0, 0.0])
    return np.array([*START_XY, ALTITUDE]), np.array([1.0, 0.0, 0.0, 0.0])


def manoeuvre_reference(name: str, start: np.ndarray,
                        times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The reference of manoeuvre `name` flown from `start` (3,) at `times` (m,) s after its start:
    position, velocity, acceleration (m, 3) and yaw (m,), the targets `fly` hands the controller."""
    check_manoeuvre(name)
    times = np.asarray(times, dtype=float)
    traj = _reference(name, np.asarray(start, dtype=float))
    if traj is None:
        target, target_yaw = _fixed_target(name, np.asarray(start, dtype=float), 0.0)
        zeros = np.zeros((len(times), 3))
        return np.broadcast_to(target, (len(times), 3)).copy(), zeros, zeros.copy(), np.full(len(times), target_yaw)
    p, v, a = traj(times)
    return p, v, a, np.zeros(len(times))


def manoeuvre_steps(name: str, timestep: float) -> int:
    """Physics steps of `timestep` s in manoeuvre `name`."""
    return int(round(DURATIONS[check_manoeuvre(name)] / timestep))


def make_trace(name: str, timestep: float, pos: np.ndarray, quat: np.ndarray, vel: np.ndarray,
               command: np.ndarray, start: np.ndarray, max_rotor: float, ground_contact: bool) -> Trace:
    """The `Trace` of manoeuvre `name` from its per-physics-step records (after each step):
    positions (m, 3), quaternions (m, 4), velocities (m, 3) and rotor commands (m, 4)."""
    steps = len(pos)
    t = (np.arange(steps) + 1) * timestep
    if _reference(name, start) is None:
        target, target_yaw = _fixed_target(name, start, 0.0)
        ref = np.broadcast_to(target, (steps, 3))
    else:
        target_yaw = 0.0
        ref = _reference(name, start)(t)[0]  # type: ignore[misc]
    w, x, y, z = quat.T
    yaw = np.unwrap(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    tilt = np.degrees(np.arccos(np.clip(1 - 2 * (x * x + y * y), -1.0, 1.0)))
    lap = 0.0
    if name == "circle":
        lap = 2 * math.pi * RADIUS / SPEED
    elif name == "figure_eight":
        lap = 2 * math.pi * EIGHT_A * math.sqrt(2) / SPEED
    if name in LIMIT_MANOEUVRES:
        target_yaw = 0.0
    return Trace(name=name, t=t, pos=pos, ref=ref, yaw=yaw, ref_yaw=np.full(steps, target_yaw),
                 tilt=tilt, vel=vel, command=command, max_rotor=max_rotor, ground_contact=ground_contact,
                 lap=lap, start=start)


def fly(name: str, gains: ControllerGains, motor_lag_factor: float = 1.0) -> Trace:
    """Fly one manoeuvre with `gains` and record it (on a drone with scaled motor lag if asked)."""
    world = tuning_world(motor_lag_factor, manoeuvre_disturbance(name))
    model, data = world.model, world.data
    air = world.rotors.air
    if name == "gust" and air is not None and not air._scheduled:
        air.schedule_gust(GUST_START, 0.0)  # toward +x
    world.reset()
    start, quat0 = manoeuvre_start(name)
    world.qpos[0, 3:7] = quat0
    world.qpos[0, :3] = start
    mujoco.mj_forward(model, data)
    if air is not None:
        air.reset(world.qpos, world.qvel)  # the estimate starts at the moved start pose
    yaw0 = 0.0
    controller = CascadeController(gains)
    # on the estimate where the manoeuvre has estimation noise; recorded on the truth
    cq, cv = world.control_qpos, world.control_qvel
    controller.reset(world.vehicle, world.timestep, cq, cv)
    dt = world.timestep
    substeps = world.spec.steps_per_tick  # physics steps per planner tick
    steps = manoeuvre_steps(name, dt)
    traj = _reference(name, start)
    pos = np.empty((steps, 3))
    quat = np.empty((steps, 4))
    vel = np.empty((steps, 3))
    cmd = np.empty((steps, 4))
    target, target_yaw = _fixed_target(name, start, yaw0)
    if traj is None:
        controller.set_targets(Targets(position=target[None], yaw=np.array([target_yaw])))
    else:
        # sampled at the planner tick, as in a mission; recorded after every physics step
        tick_times = np.arange(0, steps, substeps) * dt
        tick_p, tick_v, tick_a = traj(tick_times)
    qpos, qvel = world.qpos, world.qvel
    apply = world.rotors.apply
    step = controller.step
    mj_step = mujoco.mj_step
    ground = world.ground_geom_id
    contact = False
    xfrc = world.xfrc
    push_from = int(round(PUSH_START / dt)) if name == "push" else steps
    for k in range(steps):
        if traj is not None and k % substeps == 0:
            j = k // substeps
            controller.set_targets(Targets(position=tick_p[j:j + 1], velocity=tick_v[j:j + 1],
                                           acceleration=tick_a[j:j + 1], yaw=np.array([yaw0])))
        c = step(k, cq, cv)
        cmd[k] = c[0]
        apply(c)
        if k >= push_from:
            xfrc[0, 0] += PUSH  # after apply, which writes the wrench afresh each step
        mj_step(model, data)
        if data.ncon and not contact:
            contact = bool(np.any(data.contact.geom == ground))
        pos[k] = qpos[0, :3]
        quat[k] = qpos[0, 3:7]
        vel[k] = qvel[0, :3]
    return make_trace(name, dt, pos, quat, vel, cmd, start, world.vehicle.max_rotor_thrust, contact)


# -- metrics ------------------------------------------------------------------------------

def _last_exit(t: np.ndarray, outside: np.ndarray) -> float:
    """Time after which `outside` stays False (0 if never outside, inf if outside at the end)."""
    idx = np.flatnonzero(outside)
    if idx.size == 0:
        return 0.0
    if idx[-1] == len(t) - 1:
        return math.inf
    return float(t[idx[-1]])


def _step_numbers(t: np.ndarray, y: np.ndarray, size: float) -> tuple[float, float, float]:
    """(rise 10-90 %, overshoot %, 2 % settling) of response y toward `size`."""
    frac = y / size
    above10 = np.flatnonzero(frac >= 0.1)
    above90 = np.flatnonzero(frac >= 0.9)
    rise = float(t[above90[0]] - t[above10[0]]) if above10.size and above90.size else math.inf
    overshoot = max(0.0, float(frac.max()) - 1.0) * 100.0
    settle = _last_exit(t, np.abs(frac - 1.0) > 0.02)
    return rise, overshoot, settle


def measure(trace: Trace) -> ManoeuvreMetrics:
    """The metrics of one recorded manoeuvre."""
    t = trace.t
    m = ManoeuvreMetrics(trace.name, ground_contact=trace.ground_contact)
    err = np.linalg.norm(trace.pos - trace.ref, axis=1)
    last = t > t[-1] - 1.0
    m.peak_tilt_deg = float(trace.tilt.max())
    limit = trace.max_rotor
    at_limit = (trace.command >= limit * (1 - 1e-6)) | (trace.command <= limit * 1e-6)
    m.saturation_fraction = float(at_limit.any(axis=1).mean())
    m.peak_command_ratio = float(trace.command.max() / limit)
    m.command_roughness = float(np.sqrt(np.mean(np.diff(trace.command, axis=0) ** 2)) / limit)
    m.min_altitude = float(trace.pos[:, 2].min())
    m.peak_climb = float(max(trace.vel[:, 2].max(), 0.0))
    m.peak_descent = float(max(-trace.vel[:, 2].min(), 0.0))
    m.flown_tilt_deg = m.peak_tilt_deg
    if trace.name == "tilt_recovery":
        back = np.flatnonzero(trace.tilt <= TILT_DEG / 2)
        m.flown_tilt_deg = float(trace.tilt[back[0]:].max()) if back.size else m.peak_tilt_deg
    if trace.name in ("lateral_step", "climb", "noisy_step"):
        axis = 2 if trace.name == "climb" else 0
        y = trace.pos[:, axis] - trace.start[axis]
        m.rise_time, m.overshoot_pct, m.settling_time = _step_numbers(t, y, STEP)
        m.inside_0p1_time = _last_exit(t, err > 0.1)
        m.steady_state_error = float(err[last].mean())
        m.rms_error = float(np.sqrt(np.mean(err ** 2)))
        m.peak_speed = float(np.linalg.norm(trace.vel[:, :2], axis=1).max() if axis == 0
                             else np.abs(trace.vel[:, 2]).max())
    elif trace.name == "yaw_step":
        y = trace.yaw - trace.yaw[0]
        m.rise_time, m.overshoot_pct, m.settling_time = _step_numbers(t, y, YAW_STEP)
        m.steady_state_error = float(np.abs(y[last] - YAW_STEP).mean())
        m.rms_error = float(np.sqrt(np.mean(err ** 2)))
    elif trace.name in ("circle", "figure_eight"):
        after = t > trace.lap
        m.rms_error = float(np.sqrt(np.mean(err[after] ** 2)))
        m.steady_state_error = float(err[last].mean())
    elif trace.name == "hover":
        m.position_std = float(np.sqrt(trace.pos.var(axis=0).sum()))
        m.rms_error = float(np.sqrt(np.mean(err ** 2)))
        m.steady_state_error = float(err[last].mean())
    elif trace.name == "turbulence_hover":
        settled = t > 2.0
        m.spread_rms = float(np.sqrt(np.mean(err[settled] ** 2)))
        m.spread_p95 = float(np.percentile(err[settled], 95))
        m.position_std = float(np.sqrt(trace.pos[settled].var(axis=0).sum()))
        m.rms_error = m.spread_rms
    elif trace.name in ("push", "gust"):
        onset = PUSH_START if trace.name == "push" else GUST_START
        m.peak_offset = float(err.max())
        m.recovery_time = max(0.0, _last_exit(t, err > RECOVERY_BAND) - onset)
        m.steady_state_error = float(err[last].mean())
        m.rms_error = float(np.sqrt(np.mean(err ** 2)))
    elif trace.name in LIMIT_MANOEUVRES:
        m.rms_error = float(np.sqrt(np.mean(err ** 2)))
        m.steady_state_error = float(err[last].mean())
    elif trace.name == "tilt_recovery":
        m.level_time = _last_exit(t, trace.tilt > LEVEL_DEG)
        m.final_tilt_deg = float(trace.tilt[-1])
        m.final_speed = float(np.linalg.norm(trace.vel[-1]))
        m.steady_state_error = float(err[last].mean())
        m.rms_error = float(np.sqrt(np.mean(err ** 2)))
    return m


def requirements(metrics: dict[str, ManoeuvreMetrics], gains: ControllerGains | None = None) -> list[Requirement]:
    """The required performance, for the manoeuvres that were flown; with `gains`, also the
    flight limits as flown (every manoeuvre: climb and descent within 5 % of their rates,
    tilt within 1 deg of its limit)."""
    out: list[Requirement] = []
    for name, label in (("lateral_step", "5 m lateral step"), ("climb", "5 m climb"),
                        ("noisy_step", "5 m lateral step on the noisy estimate")):
        if name in metrics:
            m = metrics[name]
            out.append(at_most(f"{label} overshoot", m.overshoot_pct, 10.0, "%"))
            out.append(at_most(f"{label} inside 0.1 m after", m.inside_0p1_time, 4.0, "s"))
    if "circle" in metrics:
        m = metrics["circle"]
        out.append(at_most("circle r=5 m at 3 m/s RMS error after lap 1", m.rms_error, 0.25, "m"))
    if "hover" in metrics:
        m = metrics["hover"]
        out.append(at_most("hover 10 s position std", m.position_std, 0.02, "m"))
    if "turbulence_hover" in metrics:
        m = metrics["turbulence_hover"]
        out.append(at_most("hover in moderate turbulence: position spread RMS", m.spread_rms, 0.10, "m"))
    if "push" in metrics:
        m = metrics["push"]
        out.append(at_most(f"3 N push: back within {RECOVERY_BAND:g} m after", m.recovery_time, 5.0, "s"))
    if "tilt_recovery" in metrics:
        m = metrics["tilt_recovery"]
        out.append(Requirement("45 deg tilt at 5 m: ground contacts", float(m.ground_contact), 0.0, "",
                               not m.ground_contact))
        out.append(at_most("45 deg tilt at 5 m: tilt at 5 s", m.final_tilt_deg, LEVEL_DEG, "deg"))
        out.append(at_most("45 deg tilt at 5 m: speed at 5 s", m.final_speed, 0.1, "m/s"))
    if gains is not None and metrics:
        climb = max(m.peak_climb for m in metrics.values())
        # the tilted release falls before the controller has it level: a fall, not a descent it flies
        flown = [m for m in metrics.values() if m.name != "tilt_recovery"]
        descent = max((m.peak_descent for m in flown), default=0.0)
        tilt = max(m.flown_tilt_deg for m in metrics.values())
        out.append(at_most("flown climb speed, all manoeuvres", climb, 1.05 * gains.climb_rate, "m/s"))
        if flown:
            out.append(at_most("flown descent speed, all manoeuvres", descent, 1.05 * gains.descent_rate, "m/s"))
        out.append(at_most("flown tilt, all manoeuvres", tilt, gains.max_tilt_deg + 1.0, "deg"))
    return out


ROBUSTNESS_LAG = 2.0  # motor time constant multiple of the robustness check
ROBUSTNESS_MANOEUVRES = ("lateral_step", "circle", "tilt_recovery")


#: flies one manoeuvre: (name, gains, motor_lag_factor) -> Trace; `fly` is the default
Flyer = Callable[[str, ControllerGains, float], Trace]


def evaluate(gains: ControllerGains, names: Sequence[str] = MANOEUVRES, robustness: bool = False,
             flyer: Flyer | None = None) -> Evaluation:
    """Fly `names`, measure them, check the requirements.

    With `robustness`, also fly ROBUSTNESS_MANOEUVRES on a drone whose motors are
    ROBUSTNESS_LAG times slower and check the same requirements there (`.robustness`).
    `flyer` flies each manoeuvre (default `fly`; `eval.tasks.fly_in_task` flies it through
    the flight task's dm_env interface instead).
    """
    given = fly if flyer is None else flyer

    def flyer(name: str, g: ControllerGains, lag: float) -> Trace:
        # the limit and disturbance manoeuvres need the tuner's own loop (wind, push, estimate)
        return given(name, g, lag) if name in BASE_MANOEUVRES else fly(name, g, lag)

    traces = {name: flyer(name, gains, 1.0) for name in names}
    metrics = {name: measure(tr) for name, tr in traces.items()}
    robust: list[Requirement] = []
    slow: dict[str, ManoeuvreMetrics] = {}
    if robustness:
        slow = {name: measure(flyer(name, gains, ROBUSTNESS_LAG)) for name in ROBUSTNESS_MANOEUVRES}
        robust = [Requirement(f"{r.name} (motor lag x{ROBUSTNESS_LAG:g})", r.value, r.limit, r.unit, r.passed)
                  for r in requirements(slow)]
    return Evaluation(gains, traces, metrics, requirements(metrics, gains), robust, slow)


# -- cost and search ----------------------------------------------------------------------

# the manoeuvres the search flies (the figure eight is left out: long, and the circle
# already exercises the same feed-forward path)
OPTIMIZE_MANOEUVRES = ("hover", "lateral_step", "climb", "yaw_step", "circle", "tilt_recovery",
                       "climb_ramp", "descent_ramp", "turbulence_hover", "push", "gust")

# (field, low, high): the searched gains, each in log space between its bounds; roll and
# pitch share their gains (the vehicle is symmetric)
SEARCH_SPACE: tuple[tuple[str, float, float], ...] = (
    ("xy_p", 0.5, 6.0),
    ("xy_acc", 1.0, 5.5),
    ("xy_vel_p", 0.5, 10.0),
    ("xy_vel_i", 0.01, 6.0),
    ("z_p", 0.5, 6.0),
    ("z_acc", 1.0, 8.0),
    ("z_vel_p", 1.0, 12.0),
    ("z_vel_i", 0.2, 10.0),
    ("xy_jerk", 5.0, 200.0),
    ("z_jerk", 5.0, 200.0),
    ("roll_p", 2.0, 12.0),
    ("rollrate_p", 4.0, 30.0),
    ("rollrate_d", 0.005, 0.3),
    ("yaw_p", 0.5, 8.0),
)
_SHARED = {"roll_p": ("pitch_p",), "rollrate_p": ("pitchrate_p",), "rollrate_d": ("pitchrate_d",)}


def cost(evaluation: Evaluation) -> float:
    """The scalar the search minimises; lower is better, about 1 per manoeuvre when good.

    J = sum over the 5 m steps (lateral, climb) of  t_0.1m / 4 s + overshoot / 10 %
            + 10 * (peak speed / its limit - 1, if above: u_max, climb_rate)
        + circle RMS error after lap 1 / 0.25 m
        + 0.5 * yaw-step 2 % settling time / 6 s
        + 0.3 * tilt-recovery time to level / 5 s
        + 0.1 * hover std / 0.02 m
        + hover spread in moderate turbulence / 0.10 m
        + 3 N push recovery time / 5 s  + 0.5 * gust recovery time / 5 s
        + 10 * (flown climb, descent speed / its rate - 1, if above) over all manoeuvres
        + 0.5 * mean rotor saturation share
        + 30 * mean command roughness (RMS step-to-step rotor command change / limit;
          keeps the inner loops from buying speed with gains that kick the rotors), over
          the nominal manoeuvres and, again, over the robustness ones
        + 10 + 10 * (value / limit - 1)  for every failed requirement, and the same for
          every failed robustness check (motor lag x2), when those were flown
    (an infinite time counts as the manoeuvre's duration).
    """
    m = evaluation.metrics

    def finite(v: float, cap: float) -> float:
        return cap if not math.isfinite(v) else v

    j = 0.0
    for name in ("lateral_step", "climb"):
        if name in m:
            j += finite(m[name].inside_0p1_time, DURATIONS[name]) / 4.0 + m[name].overshoot_pct / 10.0
            limit = evaluation.gains.u_max if name == "lateral_step" else evaluation.gains.climb_rate
            j += 10.0 * max(0.0, m[name].peak_speed / limit - 1.0)
    if "circle" in m:
        j += m["circle"].rms_error / 0.25
    if "yaw_step" in m:
        j += 0.5 * finite(m["yaw_step"].settling_time, DURATIONS["yaw_step"]) / DURATIONS["yaw_step"]
    if "tilt_recovery" in m:
        j += 0.3 * finite(m["tilt_recovery"].level_time, DURATIONS["tilt_recovery"]) / 5.0
    if "hover" in m:
        j += 0.1 * m["hover"].position_std / 0.02
    if "turbulence_hover" in m:
        j += m["turbulence_hover"].spread_rms / 0.10
    if "push" in m:
        j += finite(m["push"].recovery_time, DURATIONS["push"]) / 5.0
    if "gust" in m:
        j += 0.5 * finite(m["gust"].recovery_time, DURATIONS["gust"]) / 5.0
    if m:
        g = evaluation.gains
        j += 10.0 * max(0.0, max(x.peak_climb for x in m.values()) / g.climb_rate - 1.0)
        flown = [x.peak_descent for x in m.values() if x.name != "tilt_recovery"]
        if flown:
            j += 10.0 * max(0.0, max(flown) / g.descent_rate - 1.0)
    if m:
        j += 0.5 * float(np.mean([x.saturation_fraction for x in m.values()]))
        j += 30.0 * float(np.mean([x.command_roughness for x in m.values()]))
    if evaluation.robust_metrics:
        j += 30.0 * float(np.mean([x.command_roughness for x in evaluation.robust_metrics.values()]))
    for r in [*evaluation.requirements, *evaluation.robustness]:
        if not r.passed:
            excess = (r.value / r.limit - 1.0) if r.limit > 0 and math.isfinite(r.value) else 1.0
            j += 10.0 + 10.0 * min(max(excess, 0.0), 10.0)
    return float(j) if math.isfinite(j) else 1e6


def _to_unit(gains: ControllerGains) -> np.ndarray:
    u = []
    for name, lo, hi in SEARCH_SPACE:
        v = min(max(getattr(gains, name), lo), hi)
        u.append((math.log(v) - math.log(lo)) / (math.log(hi) - math.log(lo)))
    return np.array(u)


def _from_unit(base: ControllerGains, u: np.ndarray) -> ControllerGains:
    values: dict[str, float] = {}
    for (name, lo, hi), x in zip(SEARCH_SPACE, np.clip(u, 0.0, 1.0)):
        v = float(math.exp(math.log(lo) + x * (math.log(hi) - math.log(lo))))
        v = float(f"{v:.4g}")  # what the TOML will say is what was evaluated
        values[name] = v
        for other in _SHARED.get(name, ()):
            values[other] = v
    return base.replace(**values)


@dataclass
class SearchResult:
    gains: ControllerGains
    cost: float
    start_cost: float
    evaluations: int
    evaluation: Evaluation


def optimize(start: ControllerGains, iterations: int = 200,
             progress: Callable[[str], None] | None = print, flyer: Flyer | None = None) -> SearchResult:
    """Bounded Nelder-Mead over SEARCH_SPACE (log-scaled to [0, 1]) minimising `cost`.

    `iterations` caps the number of cost evaluations (each flies OPTIMIZE_MANOEUVRES,
    about 60 s simulated). One progress line per evaluation. `flyer` flies each manoeuvre
    (see `evaluate`).
    """
    from scipy.optimize import minimize

    best: dict[str, object] = {"cost": math.inf, "gains": start, "eval": None}
    count = [0]

    def objective(u: np.ndarray) -> float:
        gains = _from_unit(start, u)
        ev = evaluate(gains, OPTIMIZE_MANOEUVRES, robustness=True, flyer=flyer)
        j = cost(ev)
        count[0] += 1
        if j < best["cost"]:  # type: ignore[operator]
            best.update(cost=j, gains=gains, eval=ev)
        if progress is not None:
            m = ev.metrics
            progress(f"eval {count[0]:4d}/{iterations}  cost {j:8.4f}  best {best['cost']:8.4f}  "
                     f"lateral {m['lateral_step'].inside_0p1_time:.2f} s/{m['lateral_step'].overshoot_pct:.1f} %  "
                     f"climb {m['climb'].inside_0p1_time:.2f} s/{m['climb'].overshoot_pct:.1f} %  "
                     f"circle {m['circle'].rms_error:.3f} m  "
                     f"{'all pass' if ev.passed else 'FAIL'}"
                     f"{'' if all(r.passed for r in ev.robustness) else ', not robust'}")
        return j

    u0 = _to_unit(start)
    start_cost = objective(u0)
    d = len(u0)
    simplex = np.empty((d + 1, d))
    simplex[0] = u0
    for k in range(d):
        v = u0.copy()
        v[k] = v[k] + 0.12 if v[k] + 0.12 <= 1.0 else v[k] - 0.12
        simplex[k + 1] = v
    if iterations > 1:
        minimize(objective, u0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * d,
                 options={"maxfev": iterations - 1, "initial_simplex": simplex, "xatol": 1e-3, "fatol": 1e-4})
    ev = best["eval"] if best["eval"] is not None else evaluate(start, OPTIMIZE_MANOEUVRES, robustness=True,
                                                                flyer=flyer)
    return SearchResult(gains=best["gains"], cost=float(best["cost"]), start_cost=start_cost,  # type: ignore[arg-type]
                        evaluations=count[0], evaluation=ev)  # type: ignore[arg-type]


# -- plots --------------------------------------------------------------------------------

def plot(evaluation: Evaluation, out_dir: str | Path) -> list[Path]:
    """One PNG per manoeuvre (response against reference, tilt, rotor commands)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, tr in evaluation.traces.items():
        fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=False)
        ax = axes[0]
        if name in ("circle", "figure_eight"):
            ax.plot(tr.ref[:, 0], tr.ref[:, 1], "k--", lw=1, label="reference")
            ax.plot(tr.pos[:, 0], tr.pos[:, 1], lw=1.2, label="flown")
            ax.set_xlabel("x (m)")
            ax.set_ylabel("y (m)")
            ax.set_aspect("equal", adjustable="datalim")
        elif name == "yaw_step":
            ax.plot(tr.t, np.degrees(tr.ref_yaw - tr.yaw[0]), "k--", lw=1, label="reference")
            ax.plot(tr.t, np.degrees(tr.yaw - tr.yaw[0]), lw=1.2, label="yaw")
            ax.set_ylabel("yaw change (deg)")
        else:
            for k, axis in enumerate("xyz"):
                ax.plot(tr.t, tr.pos[:, k] - tr.start[k], lw=1.2, label=f"{axis} flown")
                ax.plot(tr.t, tr.ref[:, k] - tr.start[k], "--", lw=0.8, label=f"{axis} reference")
            ax.set_ylabel("offset from start (m)")
        ax.legend(loc="best", fontsize=7)
        ax.set_title(textwrap.fill(f"{name}: {evaluation.metrics[name].summary()}", 110), fontsize=8)
        err = np.linalg.norm(tr.pos - tr.ref, axis=1)
        axes[1].plot(tr.t, err, lw=1, label="position error (m)")
        axes[1].plot(tr.t, tr.tilt / 10.0, lw=1, label="tilt (10 deg)")
        axes[1].legend(loc="best", fontsize=7)
        axes[1].set_ylabel("error / tilt")
        axes[2].plot(tr.t, tr.command / tr.max_rotor, lw=0.8)
        axes[2].set_ylabel("rotor command / limit")
        axes[2].set_xlabel("time (s)")
        axes[2].set_ylim(-0.05, 1.05)
        fig.tight_layout()
        path = out / f"{name}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)
    return written
