"""What every urbansim dm-control task shares: a Physics that steps the Simulation, exact action checks.

`SimulationPhysics` is a `dm_control.mujoco.Physics` over the very `MjModel` and `MjData`
a `urbansim.world.World` compiled, so named indexing (`physics.named.data.xpos["drone0/quadrotor"]`)
reads the live mission. Its `step` is one `Simulation.step()`: one tick of the same loop
`urbansim run` flies (planner -> controller -> rotors -> physics -> sensing -> observers),
never a copy of it. A task's action reaches that loop through the loop's own contracts: an
`ActionPlanner` hands the action's targets to the controller as a planner would, or a
command controller (eval/tasks/flight.py) turns it into rotor thrusts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import mujoco
import numpy as np
from dm_control import mujoco as dm_mujoco
from dm_control.mujoco import wrapper
from dm_control.rl import control
from dm_env import specs

from urbansim.errors import ConfigError
from urbansim.protocols import Targets, TickState
from urbansim.sim import Simulation
from urbansim.spec import MissionSpec


class SimulationPhysics(dm_mujoco.Physics):
    """A dm_control Physics over a Simulation's world; `step` advances the Simulation one tick.

    `tick_state` is the `TickState` of the last tick (None right after a reset).
    """

    simulation: Simulation
    tick_state: TickState | None

    @classmethod
    def of(cls, simulation: Simulation) -> "SimulationPhysics":
        """The physics of `simulation`'s world: the same MjModel and MjData, not copies."""
        physics = cls(wrapper.MjData(simulation.world.data))
        physics.simulation = simulation
        physics.tick_state = None
        return physics

    def reset(self, keyframe_id: int | None = None) -> None:
        """Back to the mission's start: the world, controller and planner reset by the Simulation."""
        if keyframe_id is not None:
            raise ValueError("urbansim worlds have no keyframes: a reset goes back to the mission's start")
        self.simulation.reset()
        self.tick_state = None

    def step(self, nstep: int = 1) -> None:
        """One tick of the Simulation (`nstep` must be its physics steps per tick)."""
        if nstep != self.simulation.substeps:
            raise ValueError(f"this physics advances whole ticks of {self.simulation.substeps} physics steps, "
                             f"asked for {nstep}")
        self.tick_state = self.simulation.step()
        # mj_step leaves the derived quantities (xpos, xquat, geom poses) one physics step
        # behind qpos; bring them level so named indexing and rendering show the state now.
        # Nothing the next step computes reads them, so the flight stays the same.
        mujoco.mj_kinematics(self.simulation.world.model, self.simulation.world.data)

    def copy(self, share_model: bool = False) -> "SimulationPhysics":
        raise NotImplementedError("a SimulationPhysics is bound to its Simulation's world and cannot be copied; "
                                  "load another environment instead")


@dataclass(frozen=True)
class ActionLayout:
    """An action array's spec and what its columns mean (every row, one per drone, alike)."""

    spec: specs.BoundedArray
    columns: tuple[str, ...]

    def describe(self) -> str:
        low, high = self.spec.minimum[0], self.spec.maximum[0]
        cols = ", ".join(f"{c} in [{lo:.6g}, {hi:.6g}]" for c, lo, hi in zip(self.columns, low, high))
        return (f"expected {self.spec.name} of shape {self.spec.shape}, dtype {self.spec.dtype}, "
                f"one row per drone: {cols}")

    def check(self, action: Any) -> np.ndarray:
        """`action` as a fresh float64 array; a ConfigError naming the spec if it does not fit it."""
        try:
            a = np.asarray(action)
        except Exception as exc:  # a ragged list, an object that is no array
            raise ConfigError("action", f"is not an array ({exc}); {self.describe()}") from None
        if a.shape != self.spec.shape:
            raise ConfigError("action", f"has shape {a.shape}; {self.describe()}")
        if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            raise ConfigError("action", f"has dtype {a.dtype}; {self.describe()}")
        a = a.astype(np.float64, copy=True)
        finite = np.isfinite(a)
        if not finite.all():
            i, j = np.argwhere(~finite)[0]
            raise ConfigError("action", f"[{i}, {j}] ({self.columns[j]}) is {a[i, j]}; {self.describe()}")
        outside = (a < self.spec.minimum) | (a > self.spec.maximum)
        if outside.any():
            i, j = np.argwhere(outside)[0]
            raise ConfigError("action", f"[{i}, {j}] ({self.columns[j]}) = {a[i, j]:.6g} is outside "
                                        f"[{self.spec.minimum[i, j]:.6g}, {self.spec.maximum[i, j]:.6g}]; "
                                        f"{self.describe()}")
        return a


def action_layout(n: int, columns: Sequence[tuple[str, float, float]], name: str = "action") -> ActionLayout:
    """A (n, k) float64 action, column j of every row within [low_j, high_j]."""
    low = np.array([c[1] for c in columns], dtype=np.float64)
    high = np.array([c[2] for c in columns], dtype=np.float64)
    spec = specs.BoundedArray((n, len(columns)), np.float64, np.tile(low, (n, 1)), np.tile(high, (n, 1)), name=name)
    return ActionLayout(spec, tuple(c[0] for c in columns))


class ActionPlanner:
    """The planner of a task's Simulation: the targets the last action asked for.

    Implements `urbansim.protocols.Planner`; until an action comes, each drone holds where it
    started.
    """

    def __init__(self) -> None:
        self.targets: Targets | None = None

    def reset(self, spec: MissionSpec, start_positions: np.ndarray, rng: np.random.Generator) -> None:
        self.targets = Targets(position=np.array(start_positions, dtype=float))

    def plan(self, t: float, positions: np.ndarray, velocities: np.ndarray) -> Targets:
        assert self.targets is not None, "ActionPlanner.reset must come first"
        return self.targets


class UrbanTask(control.Task):
    """The dm_control Task side both tasks share: checked actions and fixed observation specs."""

    layout: ActionLayout

    def action_spec(self, physics: SimulationPhysics) -> specs.BoundedArray:
        return self.layout.spec

    def before_step(self, action: Any, physics: SimulationPhysics) -> None:
        # checked before anything moves: a bad action leaves the episode where it was
        self.apply_action(self.layout.check(action), physics)

    def apply_action(self, action: np.ndarray, physics: SimulationPhysics) -> None:
        raise NotImplementedError


def state_specs(n: int) -> dict[str, specs.Array]:
    """Specs of the drone state observations every task gives."""
    return {
        "time": specs.Array((), np.float64, name="time"),
        "position": specs.Array((n, 3), np.float64, name="position"),
        "velocity": specs.Array((n, 3), np.float64, name="velocity"),
        "quaternion": specs.BoundedArray((n, 4), np.float64, -1.0, 1.0, name="quaternion"),
        "body_rates": specs.Array((n, 3), np.float64, name="body_rates"),
    }


def state_observation(physics: SimulationPhysics) -> dict[str, np.ndarray]:
    """Copies of the drone states: time (s, ticks x tick), position (m), velocity (m/s, world),
    quaternion (w, x, y, z), body rates (rad/s, body frame)."""
    sim = physics.simulation
    w = sim.world
    # MuJoCo normalises free-joint quaternions every step; the clip only absorbs rounding
    return {"time": np.float64(sim.time), "position": np.array(w.positions, dtype=np.float64),
            "velocity": np.array(w.velocities, dtype=np.float64),
            "quaternion": np.minimum(np.maximum(w.quaternions, -1.0), 1.0),
            "body_rates": np.array(w.body_rates, dtype=np.float64)}


def step_limit_reached(physics: SimulationPhysics, ticks: int) -> float | None:
    """The discount that ends an episode at `ticks` ticks (1.0: a time limit, not a failure)."""
    return 1.0 if physics.simulation.ticks >= ticks else None
