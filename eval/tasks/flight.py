"""The flight task: drones in the tuner's empty city follow one of its manoeuvres.

The world is `controllers.tuning`'s (an empty 100 m x 100 m city, motor lag, thrust limits,
drag and ground contact on), with `agents` drones starting `SPACING` m apart along y, each
flying the manoeuvre's reference shifted by its own start. The same `Simulation` loop as a
mission steps it; the flag `command` says what an action is, per drone (one row each):

    thrust      (n, 4)  rotor thrust commands, N, in [0, max rotor thrust]; the motors lag them
    attitude    (n, 4)  roll, pitch (rad, within the gains' tilt limit), yaw (rad),
                        collective thrust (N, up to four rotors' limit): the cascade's inner loops fly it
    velocity    (n, 4)  vx, vy (m/s, within xy_vel_max), vz (m/s, -descent_rate to climb_rate), yaw (rad)
    position    (n, 4)  x, y, z (m, inside the world box), yaw (rad)
    trajectory  (n, 10) x, y, z, vx, vy, vz, ax, ay, az, yaw: position plus velocity (+-MAX_SPEED)
                        and acceleration (+-ACCEL_LIMIT) feed-forward, as a planner hands them over

An action holds for one control step (`control_timestep`, default: one physics step for
thrust, the 50 Hz outer-loop period for attitude, the 0.1 s planner tick otherwise).

Observations: time (s), position, velocity, quaternion, body_rates, rotor_thrust (n, 4) N
(the lagged thrusts the rotors make), and `reference` (n, 10): the manoeuvre's x, y, z,
vx, vy, vz, ax, ay, az, yaw at the start of the coming control step.

Reward: the tracking score, the mean over drones of
`dm_control.utils.rewards.tolerance(|p - p_ref|, bounds=(0, 0.1), margin=1, sigmoid="gaussian")`
at the end of the step: 1 within 0.1 m of the reference position, 0.1 at 1.1 m, toward 0 beyond.

The episode ends (discount 1) once the manoeuvre's duration is flown. With `record=True`
the task keeps every physics step, and `trace()` gives the tuner's `Trace` of it:
`fly_in_task` is `controllers.tuning.fly` flown through this interface, and
`urbansim tune --optimize --objective flight-task` searches gains on it.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from dm_control.rl import control
from dm_control.utils import rewards
from dm_env import specs

from controllers import CascadeController, ControllerGains, load_gains
from controllers.tuning import (Trace, build_tuning_world, make_trace, manoeuvre_reference, manoeuvre_start,
                                manoeuvre_steps)
from eval.tasks.base import (ActionPlanner, SimulationPhysics, UrbanTask, action_layout, state_observation,
                             state_specs, step_limit_reached)
from urbansim import defaults
from urbansim.actuation import MAX_SPEED
from urbansim.errors import ConfigError
from urbansim.protocols import Targets
from urbansim.sim import Simulation
from urbansim.vehicle import VehicleParams

COMMANDS = ("thrust", "attitude", "velocity", "position", "trajectory")
CASCADE_COMMANDS = ("velocity", "position", "trajectory")  # flown by the whole cascade
SPACING = 3.0        # m between two drones' starts, along y
MAX_FLIGHT_AGENTS = 10
ACCEL_LIMIT = 30.0   # m/s^2, feed-forward acceleration bound of the trajectory command
TRACK_BOUND = 0.1    # m, tracking score 1 inside this
TRACK_MARGIN = 1.0   # m, beyond the bound the score falls to 0.1 over this


class CommandController:
    """The flight task's `FlightController`: the cascade (or part of it, or none) flies the command.

    thrust: the commanded thrusts pass straight to the rotors; attitude: the cascade's inner
    loops toward the commanded attitude and collective; otherwise the whole cascade toward
    the targets the task's planner hands over. With `record_steps` it records every
    physics step's state (after the step) and command, as `controllers.tuning.fly` does.
    """

    def __init__(self, cascade: CascadeController, command: str, record_steps: int = 0) -> None:
        self.cascade = cascade
        self.command = command
        self.record_steps = record_steps
        self.thrust = np.zeros((0, 4))

    def reset(self, vehicle: VehicleParams, timestep: float, qpos: np.ndarray, qvel: np.ndarray) -> None:
        self.cascade.reset(vehicle, timestep, qpos, qvel)
        n = qpos.shape[0]
        self.thrust = np.full((n, 4), vehicle.hover_rotor_thrust)
        m = self.record_steps
        self.pos, self.quat = np.zeros((m, n, 3)), np.zeros((m, n, 4))
        self.vel, self.cmd = np.zeros((m, n, 3)), np.zeros((m, n, 4))

    def set_targets(self, targets: Targets) -> None:
        if self.command in CASCADE_COMMANDS:
            self.cascade.set_targets(targets)

    def step(self, step_index: int, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        if self.command == "thrust":
            out = self.thrust
        elif self.command == "attitude":
            out = self.cascade.step_attitude(step_index, qpos, qvel)
        else:
            out = self.cascade.step(step_index, qpos, qvel)
        if self.record_steps:
            self.record(step_index, qpos, qvel)
            if step_index < self.record_steps:
                self.cmd[step_index] = out
        return out

    def record(self, steps_done: int, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Keep the state after physics step `steps_done - 1` (the state now)."""
        k = steps_done - 1
        if 0 <= k < self.record_steps:
            self.pos[k] = qpos[:, :3]
            self.quat[k] = qpos[:, 3:7]
            self.vel[k] = qvel[:, :3]


def _quaternion_rpy(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(n, 4) (w, x, y, z) of ZYX Euler angles: yaw about z, then pitch about y, then roll about x."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.column_stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


class FlightTask(UrbanTask):
    """dm_control Task of the flight task; see the module docstring for its interface."""

    def __init__(self, simulation: Simulation, controller: CommandController, command: str, manoeuvre: str,
                 steps: int) -> None:
        super().__init__()
        self.simulation = simulation
        self.controller = controller
        self.command = command
        self.manoeuvre = manoeuvre
        self.steps = steps  # physics steps of the manoeuvre
        world = simulation.world
        n = world.n_agents
        self.substeps = simulation.substeps
        self.ticks = -(-steps // self.substeps)
        start, self.start_quaternion = manoeuvre_start(manoeuvre)
        self.offsets = np.column_stack([np.zeros(n), SPACING * np.arange(n), np.zeros(n)])
        self.start = start
        dt = world.timestep
        # sampled as `tuning.fly` samples it (one array over the tick starts), plus the end
        ref = manoeuvre_reference(manoeuvre, start, np.arange(0, steps, self.substeps) * dt)
        last = manoeuvre_reference(manoeuvre, start, np.array([self.ticks * self.substeps]) * dt)
        self.reference_table = np.vstack([np.column_stack([ref[0], ref[1], ref[2], ref[3]]),
                                          np.column_stack([last[0], last[1], last[2], last[3]])])
        self.planner = ActionPlanner()
        simulation.planner = self.planner
        self.ground_contact = False
        l1, l2 = world.city.extent
        box = [("x", 0.0, l1), ("y", 0.0, l2), ("z", 0.0, world.ceiling)]
        g = controller.cascade.gains
        vehicle = world.vehicle
        yaw = ("yaw", -math.pi, math.pi)
        if command == "thrust":
            cols = [(f"rotor{r}", 0.0, vehicle.max_rotor_thrust) for r in range(4)]
        elif command == "attitude":
            tilt = math.radians(g.max_tilt_deg)
            cols = [("roll", -tilt, tilt), ("pitch", -tilt, tilt), yaw, ("thrust", 0.0, 4 * vehicle.max_rotor_thrust)]
        elif command == "velocity":
            cols = [("vx", -g.xy_vel_max, g.xy_vel_max), ("vy", -g.xy_vel_max, g.xy_vel_max),
                    ("vz", -g.descent_rate, g.climb_rate), yaw]
        elif command == "position":
            cols = [*box, yaw]
        else:
            cols = [*box, *((f"v{a}", -MAX_SPEED, MAX_SPEED) for a in "xyz"),
                    *((f"a{a}", -ACCEL_LIMIT, ACCEL_LIMIT) for a in "xyz"), yaw]
        self.layout = action_layout(n, cols)

    # -- episode ------------------------------------------------------------------------------
    def initialize_episode(self, physics: SimulationPhysics) -> None:
        sim = self.simulation
        w = sim.world
        # the manoeuvre's start pose, then the controller and planner bound to it, as `fly` does
        w.qpos[:, :3] = self.start + self.offsets
        w.qpos[:, 3:7] = self.start_quaternion
        mujoco.mj_forward(w.model, w.data)
        sim.controller.reset(w.vehicle, w.timestep, w.qpos, w.qvel)
        sim.planner.reset(w.spec, w.positions.copy(), sim.rng)
        self.ground_contact = False

    def apply_action(self, action: np.ndarray, physics: SimulationPhysics) -> None:
        c = self.command
        if c == "thrust":
            self.controller.thrust[:] = action
        elif c == "attitude":
            state = self.controller.cascade.state
            state["q_sp"] = _quaternion_rpy(action[:, 0], action[:, 1], action[:, 2])
            state["thrust_sp"] = action[:, 3]
        elif c == "velocity":
            self.planner.targets = Targets(position=self.simulation.world.positions.copy(), velocity=action[:, :3],
                                           yaw=action[:, 3])
        elif c == "position":
            self.planner.targets = Targets(position=action[:, :3], yaw=action[:, 3])
        else:
            self.planner.targets = Targets(position=action[:, :3], velocity=action[:, 3:6],
                                           acceleration=action[:, 6:9], yaw=action[:, 9])

    def after_step(self, physics: SimulationPhysics) -> None:
        state = physics.tick_state
        if state is not None and any(e.other == "ground" for e in state.new_contacts):
            self.ground_contact = True
        if self.controller.record_steps:
            w = self.simulation.world
            self.controller.record(self.simulation.step_index, w.qpos, w.qvel)

    # -- observations and reward --------------------------------------------------------------
    def reference(self) -> np.ndarray:
        """(n, 10) the manoeuvre's reference at the start of the coming control step."""
        row = self.reference_table[min(self.simulation.ticks, self.ticks)]
        out = np.tile(row, (len(self.offsets), 1))
        out[:, :3] += self.offsets
        return out

    def observation_spec(self, physics: SimulationPhysics) -> dict[str, specs.Array]:
        n = self.simulation.world.n_agents
        out = state_specs(n)
        out["rotor_thrust"] = specs.BoundedArray((n, 4), np.float64, 0.0,
                                                 self.simulation.world.vehicle.max_rotor_thrust, name="rotor_thrust")
        out["reference"] = specs.Array((n, 10), np.float64, name="reference")
        return out

    def get_observation(self, physics: SimulationPhysics) -> dict[str, np.ndarray]:
        obs = state_observation(physics)
        obs["rotor_thrust"] = np.array(self.simulation.world.rotors.thrust, dtype=np.float64)
        obs["reference"] = self.reference()
        return obs

    def get_reward(self, physics: SimulationPhysics) -> float:
        error = np.linalg.norm(self.simulation.world.positions - self.reference()[:, :3], axis=1)
        score = rewards.tolerance(error, bounds=(0.0, TRACK_BOUND), margin=TRACK_MARGIN, sigmoid="gaussian")
        return float(np.mean(score))

    def get_termination(self, physics: SimulationPhysics) -> float | None:
        return step_limit_reached(physics, self.ticks)

    def trace(self, drone: int = 0) -> Trace:
        """The tuner's record of the manoeuvre flown by `drone` (needs `record=True`)."""
        c = self.controller
        if not c.record_steps:
            raise RuntimeError("load the flight task with record=True to keep a trace")
        w = self.simulation.world
        return make_trace(self.manoeuvre, w.timestep, c.pos[:, drone].copy(), c.quat[:, drone].copy(),
                          c.vel[:, drone].copy(), c.cmd[:, drone].copy(), self.start + self.offsets[drone],
                          w.vehicle.max_rotor_thrust, self.ground_contact)


def flight(command: str = "position", manoeuvre: str = "hover", agents: int = 1,
           gains: ControllerGains | str | None = None, motor_lag_factor: float = 1.0,
           duration: float | None = None, control_timestep: float | None = None,
           record: bool = False) -> control.Environment:
    """The flight environment (see the module docstring); `gains` a ControllerGains, a TOML path
    or None for the shipped gains; `duration` s (default: the manoeuvre's own)."""
    from controllers.tuning import check_manoeuvre

    if command not in COMMANDS:
        raise ConfigError("command", f"must be one of {', '.join(COMMANDS)}, got {command!r}")
    check_manoeuvre(manoeuvre)
    if not (isinstance(agents, (int, np.integer)) and not isinstance(agents, bool) and 1 <= agents <= MAX_FLIGHT_AGENTS):
        raise ConfigError("agents", f"must be a whole number from 1 to {MAX_FLIGHT_AGENTS}, got {agents!r}")
    if not (isinstance(motor_lag_factor, (int, float)) and 0.1 <= motor_lag_factor <= 10.0):
        raise ConfigError("motor_lag_factor", f"must be 0.1 to 10, got {motor_lag_factor!r}")
    g = gains.validate() if isinstance(gains, ControllerGains) else load_gains(gains)
    if control_timestep is None:
        control_timestep = {"thrust": defaults.PHYSICS_TIMESTEP, "attitude": 0.02}.get(command, defaults.TICK)
    world = build_tuning_world(float(motor_lag_factor), int(agents), float(control_timestep))
    if duration is None:
        steps = manoeuvre_steps(manoeuvre, world.timestep)
    else:
        if not (isinstance(duration, (int, float)) and 0.0 < duration <= 3600.0):
            raise ConfigError("duration", f"must be above 0 and at most 3600 s, got {duration!r}")
        steps = max(1, int(round(duration / world.timestep)))
    controller = CommandController(CascadeController(g), command, record_steps=steps if record else 0)
    simulation = Simulation(world, ActionPlanner(), controller, rng=np.random.default_rng(0))
    task = FlightTask(simulation, controller, command, manoeuvre, steps)
    return control.Environment(SimulationPhysics.of(simulation), task, n_sub_steps=simulation.substeps)


_TUNING_ENVS: dict[tuple[str, float], control.Environment] = {}


def fly_in_task(name: str, gains: ControllerGains, motor_lag_factor: float = 1.0) -> Trace:
    """`controllers.tuning.fly` through the flight task: a scripted policy hands the task's own
    reference back as the trajectory command every tick; the task records the flight."""
    key = (name, float(motor_lag_factor))
    env = _TUNING_ENVS.get(key)
    if env is None:
        env = _TUNING_ENVS[key] = flight(command="trajectory", manoeuvre=name, motor_lag_factor=motor_lag_factor,
                                         gains=gains, record=True)
    env.task.controller.cascade.gains = gains.validate()
    timestep = env.reset()
    while not timestep.last():
        timestep = env.step(timestep.observation["reference"])
    return env.task.trace()
