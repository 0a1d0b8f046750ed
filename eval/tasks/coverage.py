"""The coverage task: n drones in a city, each told its next target every tick.

The mission is `eval.mission.build_mission`'s, field for field (city, team, seed, camera,
metrics, controller, guard); only its planner is the agent: each tick's action is every
drone's next target, which the cascade flies for the tick, as it flies a planner's.

Action (flag `action`): "position", (n, 3) x, y, z in m inside the world box; or
"reference", (n, 7) x, y, z, vx, vy, vz, yaw: a planner's whole target (velocity feed-forward
in m/s within +-MAX_SPEED, heading in rad within [-pi, pi]).

Observations: time (s), position, velocity, quaternion, body_rates (as `urbansim.protocols`),
failed (n,) 0/1, and `coverage_map` (n, H, W) float32, H x W (flag `map_shape`) cells of
`map_resolution` m centred on the cell under each drone (row = y, column = x, increasing):
the share of the cell's sampled free-ground points seen so far, or -1 where the cell holds
no sampled point (a building, outside the map).

Reward: the free ground newly covered this tick, m^2: points seen for the first time x the
free area each sampled point stands for (free area / points). Summed over an episode it is
the covered share of the free area times that area.

The episode ends (discount 1) after `steps` ticks; `final_metrics()` is then what
`urbansim run` reports for the same mission and trajectory.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from dm_control.rl import control
from dm_env import specs

from eval.mission import Mission, MissionConfig, build_mission, final_metrics
from eval.tasks.base import (ActionPlanner, SimulationPhysics, UrbanTask, action_layout, state_observation,
                             state_specs, step_limit_reached)
from urbansim.actuation import MAX_SPEED
from urbansim.config import check_count
from urbansim.errors import ConfigError
from urbansim.protocols import Targets, TickState

ACTIONS = ("position", "reference")
DEFAULT_MAP_SHAPE = (9, 9)
DEFAULT_MAP_RESOLUTION = 5.0  # m per cell
NO_GROUND = -1.0  # coverage_map value of a cell with no sampled free-ground point


class CoverageTracker:
    """A tick observer: which sampled ground points were ever seen, counted per map cell."""

    def __init__(self, points: np.ndarray, extent: tuple[float, float], resolution: float,
                 shape: tuple[int, int]) -> None:
        self.resolution = float(resolution)
        self.half = (shape[0] // 2, shape[1] // 2)
        self.shape = shape
        ny = int(np.ceil(extent[1] / resolution))
        nx = int(np.ceil(extent[0] / resolution))
        self.grid_shape = (ny, nx)
        ix = np.clip((points[:, 0] // resolution).astype(np.int64), 0, nx - 1)
        iy = np.clip((points[:, 1] // resolution).astype(np.int64), 0, ny - 1)
        # padded by half a window on every side, so a window never leaves the array
        ph, pw = self.half
        self.cell = (iy + ph) * (nx + 2 * pw) + (ix + pw)
        padded = (ny + 2 * ph, nx + 2 * pw)
        self.padded_shape = padded
        self.count = np.bincount(self.cell, minlength=padded[0] * padded[1]).astype(np.float64)
        self._has = self.count > 0
        self.reset()

    def reset(self) -> None:
        self.covered = np.zeros(len(self.cell), dtype=bool)
        self.covered_per_cell = np.zeros_like(self.count)
        self.new_points = 0
        # the map itself, kept up to date cell by cell as points are first seen
        self.share = np.where(self._has, 0.0, NO_GROUND).astype(np.float32).reshape(self.padded_shape)
        self._windows = np.lib.stride_tricks.sliding_window_view(self.share, self.shape)

    def on_tick(self, state: TickState) -> None:
        if state.seen is None:
            self.new_points = 0
            return
        new = state.seen & ~self.covered
        idx = np.flatnonzero(new)
        self.new_points = len(idx)
        if len(idx):
            self.covered[idx] = True
            cells = self.cell[idx]
            np.add.at(self.covered_per_cell, cells, 1.0)
            cells = np.unique(cells)
            self.share.reshape(-1)[cells] = self.covered_per_cell[cells] / self.count[cells]

    def local_maps(self, positions: np.ndarray) -> np.ndarray:
        """(n, H, W) float32: covered share per cell around each drone, NO_GROUND where no point."""
        ny, nx = self.grid_shape
        # np.minimum / np.maximum: np.clip costs several microseconds a call here
        cell = np.minimum(np.maximum((positions[:, :2] // self.resolution).astype(np.int64), 0), (nx - 1, ny - 1))
        ix, iy = cell[:, 0], cell[:, 1]
        # the window of drone i starts half a window before its cell: in padded indices, at its cell
        return self._windows[iy, ix]


class CoverageTask(UrbanTask):
    """dm_control Task of the coverage mission; see the module docstring for its interface."""

    def __init__(self, mission: Mission, tracker: CoverageTracker, action: str = "position") -> None:
        super().__init__()
        if action not in ACTIONS:
            raise ConfigError("action", f"must be one of {', '.join(ACTIONS)}, got {action!r}")
        self.mission = mission
        self.tracker = tracker
        self.action = action
        self.steps = mission.config.steps
        world = mission.world
        n = world.n_agents
        l1, l2 = world.city.extent
        xyz = [("x", 0.0, l1), ("y", 0.0, l2), ("z", 0.0, world.ceiling)]
        if action == "reference":
            xyz += [(f"v{a}", -MAX_SPEED, MAX_SPEED) for a in "xyz"] + [("yaw", -np.pi, np.pi)]
        self.layout = action_layout(n, xyz)
        self.area_per_point = float(world.city.free_space.area) / len(mission.metrics.points)
        self._planner = ActionPlanner()
        mission.simulation.planner = self._planner
        # the rng `urbansim run` hands its planner, as it is before the mission: a scripted
        # policy's planner drawing from it flies the mission `urbansim run` flies
        self._rng_state = mission.simulation.rng.bit_generator.state

    @property
    def spec(self):
        return self.mission.spec

    def planner_rng(self) -> np.random.Generator:
        """A fresh copy of the random stream `urbansim run` gives this mission's planner."""
        rng = np.random.default_rng()
        rng.bit_generator.state = self._rng_state
        return rng

    def initialize_episode(self, physics: SimulationPhysics) -> None:
        self.mission.metrics.reset()
        self.tracker.reset()

    def apply_action(self, action: np.ndarray, physics: SimulationPhysics) -> None:
        if self.action == "position":
            self._planner.targets = Targets(position=action)
        else:
            self._planner.targets = Targets(position=action[:, :3], velocity=action[:, 3:6], yaw=action[:, 6])

    def action_from_targets(self, targets: Targets, quaternions: np.ndarray | None = None) -> np.ndarray:
        """The action that asks for a planner's `targets` (a missing yaw: the drones' current heading)."""
        if self.action == "position":
            return np.array(targets.position, dtype=np.float64)
        n = targets.n_agents
        out = np.zeros((n, 7))
        out[:, :3] = targets.position
        if targets.velocity is not None:
            out[:, 3:6] = targets.velocity
        if targets.yaw is not None:
            out[:, 6] = targets.yaw
        elif quaternions is not None:
            from controllers.cascade import yaw_of
            out[:, 6] = yaw_of(quaternions)
        return out

    def observation_spec(self, physics: SimulationPhysics) -> dict[str, specs.Array]:
        n = self.mission.world.n_agents
        h, w = self.tracker.shape
        out = state_specs(n)
        out["failed"] = specs.BoundedArray((n,), np.float64, 0.0, 1.0, name="failed")
        out["coverage_map"] = specs.BoundedArray((n, h, w), np.float32, NO_GROUND, 1.0, name="coverage_map")
        return out

    def get_observation(self, physics: SimulationPhysics) -> dict[str, np.ndarray]:
        obs = state_observation(physics)
        obs["failed"] = self.mission.world.rotors.failed.astype(np.float64)
        obs["coverage_map"] = self.tracker.local_maps(obs["position"])
        return obs

    def get_reward(self, physics: SimulationPhysics) -> float:
        return float(self.tracker.new_points * self.area_per_point)

    def get_termination(self, physics: SimulationPhysics) -> float | None:
        return step_limit_reached(physics, self.steps)

    def final_metrics(self) -> dict[str, Any]:
        """The mission's metrics so far, as `urbansim run` writes them into metrics.json.

        The agent is the planner here, and an action carries no flight mode: the mode
        shares stay empty and there is no planner report.
        """
        return final_metrics(self.mission, planner_report=False)


def coverage(action: str = "position", map_shape: tuple[int, int] = DEFAULT_MAP_SHAPE,
             map_resolution: float = DEFAULT_MAP_RESOLUTION, **mission: Any) -> control.Environment:
    """The coverage environment; `mission` are `MissionConfig` fields (city, agents, steps,
    seed, points, gains, ...; `planner` is not one: the agent plans)."""
    if "planner" in mission or "planner_options" in mission:
        raise ConfigError("planner", "the coverage task's agent is the planner; drive the task with "
                                     "eval.tasks.PlannerPolicy to fly a registered planner")
    if not isinstance(map_shape, (tuple, list)) or len(map_shape) != 2:
        raise ConfigError("map_shape", f"must be (rows, columns), got {map_shape!r}")
    h, w = (check_count("map_shape", v, 1, 201) for v in map_shape)
    if not (isinstance(map_resolution, (int, float)) and 0.1 <= map_resolution <= 100.0):
        raise ConfigError("map_resolution", f"must be 0.1 to 100 m per cell, got {map_resolution!r}")
    config = MissionConfig(**mission)
    built: list[CoverageTracker] = []

    class _Deferred:
        # the tracker needs the mission's sampled points, which exist only once it is built
        def on_tick(self, state: TickState) -> None:
            built[0].on_tick(state)

    m = build_mission(config, observers=[_Deferred()])
    built.append(CoverageTracker(m.metrics.points, m.world.city.extent, float(map_resolution), (h, w)))
    task = CoverageTask(m, built[0], action)
    physics = SimulationPhysics.of(m.simulation)
    return control.Environment(physics, task, n_sub_steps=m.simulation.substeps)


class PlannerPolicy:
    """A scripted coverage policy: a registered planner picks each drone's next target.

    It is reset with the mission's spec, start positions and the random stream
    `urbansim run` gives its planner, so with the task's action "reference" it flies the
    mission `urbansim run --planner NAME` flies.
    """

    def __init__(self, env: control.Environment, planner: str = "ergodic", **options: Any) -> None:
        from planners import make_planner

        task: CoverageTask = env.task
        self.task = task
        self.planner = make_planner(planner, separation=task.mission.config.separation, **options)
        self.planner.config.check_spec(task.spec)

    def __call__(self, timestep: Any) -> np.ndarray:
        obs = timestep.observation
        if timestep.first():
            self.planner.reset(self.task.spec, obs["position"].copy(), self.task.planner_rng())
        # the observation's arrays are fresh copies already: the planner may keep them
        targets = self.planner.plan(float(obs["time"]), obs["position"], obs["velocity"])
        return self.task.action_from_targets(targets, obs["quaternion"])
