"""The contracts the other packages implement; the simulation loop knows only these.

Per-agent state is always arrays with the agent on axis 0: (n, ...). Units SI, ENU world
frame, quaternions (w, x, y, z).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from urbansim.spec import MissionSpec
    from urbansim.vehicle import VehicleParams


# Flight modes a planner reports per drone in `Targets.mode` (index into this tuple), so
# the metrics can say where drone time goes. The first five are flyOverBuildings' states
# (planners/flyover.py), in its order.
MODES = (
    "free",        # flying the core method's targets in the sensing band
    "climbing",    # stopped below a roof it must cross, climbing in place
    "crossing",    # above the band, crossing a roof
    "descending",  # descending in place back to the band after a crossing
    "braking",     # stopping before a keep-out (flyOverBuildings) or a wall (avoidance guard)
    "holding",     # at rest on the goal the planner's law asks it to hold (static methods,
                   # a lawnmower drone early for its schedule)
    "roof",        # held over a roof because the static goal lies inside a footprint
    "raised",      # following a path or goal raised above the band (the repaired cycle)
)
FREE_MODE, CLIMBING_MODE, CROSSING_MODE, DESCENDING_MODE, BRAKING_MODE, HOLDING_MODE, ROOF_MODE, RAISED_MODE = range(8)


@dataclass
class Targets:
    """What each drone is asked to do until the next planner tick."""

    position: np.ndarray                  # (n, 3) m, world frame
    velocity: np.ndarray | None = None    # (n, 3) m/s feed-forward, None for zero
    acceleration: np.ndarray | None = None  # (n, 3) m/s^2 feed-forward, None for zero
    yaw: np.ndarray | None = None         # (n,) rad heading, None to hold the current one
    observing: np.ndarray | None = None   # (n,) bool, the planner means to observe; None: all
    mode: np.ndarray | None = None        # (n,) int64 index into MODES; None: not reported

    @property
    def n_agents(self) -> int:
        return int(self.position.shape[0])

    def copy(self) -> "Targets":
        def c(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a.copy()
        return Targets(self.position.copy(), c(self.velocity), c(self.acceleration), c(self.yaw),
                       c(self.observing), c(self.mode))


@dataclass(frozen=True)
class FailureEvent:
    agent: int
    time: float   # s
    reason: str


@dataclass(frozen=True)
class ContactEvent:
    """The start of a contact between a drone and something else."""

    time: float   # s
    agent: int
    other: str    # "building", "ground" or "agent"
    other_index: int  # building index, -1 for ground, or the other drone's index


@dataclass
class TickState:
    """Everything observers may want after one tick. Arrays are live: copy to keep."""

    ticks: int                     # ticks completed, 1 after the first step
    time: float                    # s, simulated time at the end of the tick
    positions: np.ndarray          # (n, 3) m
    quaternions: np.ndarray        # (n, 4) (w, x, y, z)
    velocities: np.ndarray         # (n, 3) m/s
    targets: Targets               # what the planner asked for this tick
    observing: np.ndarray          # (n,) bool, camera in its band and level enough
    seen: np.ndarray | None        # (m,) bool per sampled ground point, None without a sensor
    rotor_thrust: np.ndarray       # (n, 4) N
    impulse: np.ndarray            # (n,) N s, integral of total thrust since reset
    failed: np.ndarray             # (n,) bool
    new_contacts: list[ContactEvent]
    new_failures: list[FailureEvent]


@runtime_checkable
class Planner(Protocol):
    """A multi-agent coverage planner, closed loop on the drones' actual positions."""

    def reset(self, spec: "MissionSpec", start_positions: np.ndarray, rng: np.random.Generator) -> None:
        """Prepare for a new mission of n = len(start_positions) drones starting at the
        (n, 3) `start_positions` (m). Everything the mission shares (the city, tick,
        sensing altitude and footprint, the controller's limits) comes from `spec`; all
        randomness from `rng`."""

    def plan(self, t: float, positions: np.ndarray, velocities: np.ndarray) -> Targets:
        """Called once per planner tick with (n, 3) positions (m) and velocities (m/s)."""


@runtime_checkable
class FlightController(Protocol):
    """Turns targets into rotor thrust commands for the whole swarm at once."""

    def reset(self, vehicle: "VehicleParams", timestep: float, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Bind to n = qpos.shape[0] drones of `vehicle` at physics `timestep` s; clear all loop state.

        `qpos` (n, 7) and `qvel` (n, 6) are the world's live state views; the controller may
        keep them, e.g. to capture where a drone is when told to hover or land.
        """

    def set_targets(self, targets: Targets) -> None:
        """Take new targets; they hold until the next call."""

    def step(self, step_index: int, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """Called before every physics step with (n, 7) qpos and (n, 6) qvel views.

        Returns the (n, 4) rotor thrust commands in N. The controller runs each of its
        loops on its own schedule, decided from `step_index` (physics steps since reset).
        """


@runtime_checkable
class GroundSensor(Protocol):
    """Decides, each tick, which sampled ground points some observing drone sees."""

    def observe(self, positions: np.ndarray, quaternions: np.ndarray,
                active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Returns (observing (n,) bool, seen (m,) bool) for drones whose `active` is True."""


class TickObserver(Protocol):
    """Receives the state after every tick, streamed: it must copy what it keeps."""

    def on_tick(self, state: TickState) -> None: ...
