"""Random-waypoint coverage for urbansim: every drone flies to a point drawn uniformly over
the map, and draws the next one when it gets there.

The class is a *core*: urbansim wraps it in the layers its `Config` asks for (deriving
from `FlyoverConfig`: flyOverBuildings over tall buildings, like the paper's planners) and
the separation layer, and checks its targets every tick.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planners import FlyoverConfig
from urbansim.config import param
from urbansim.protocols import Targets
from urbansim.spec import MissionSpec


class RandomWaypoint:
    """Each drone flies to uniformly drawn map points, one after another."""

    @dataclass(frozen=True)
    class Config(FlyoverConfig):
        arrive_radius: float = param(1.0, "m", low=0.1, high=20.0,
                                     doc="a drone this close to its waypoint draws the next one")

    def __init__(self, config: "RandomWaypoint.Config") -> None:
        self.config = config

    def reset(self, spec: MissionSpec, start_positions: np.ndarray, rng: np.random.Generator) -> None:
        # everything the mission shares comes from the spec; all randomness from rng
        self.spec = spec
        self.rng = rng
        self.box = np.asarray(spec.map_box)
        self.goals = self._draw(len(start_positions))

    def _draw(self, count: int) -> np.ndarray:
        return self.rng.uniform(self.box[:2], self.box[2:], size=(count, 2))

    def plan(self, t: float, positions: np.ndarray, velocities: np.ndarray) -> Targets:
        arrived = np.linalg.norm(positions[:, :2] - self.goals, axis=1) < self.config.arrive_radius
        if arrived.any():
            self.goals[arrived] = self._draw(int(arrived.sum()))
        n = len(positions)
        target = np.column_stack([self.goals, np.full(n, self.spec.altitude)])
        return Targets(position=target, observing=np.ones(n, dtype=bool))
