"""Planners that break the contract on purpose, named as bad_planners:NAME in the tests."""

import numpy as np

from urbansim.protocols import Targets

NOT_A_PLANNER = 42


class _Hold:
    def reset(self, spec, start_positions, rng):
        self.start = np.asarray(start_positions, dtype=float).copy()

    def plan(self, t, positions, velocities):
        return Targets(position=self.start.copy())


class Hold(_Hold):
    """Holds every drone at its start: honours the whole contract."""

    def __init__(self, config):
        self.config = config


class WrongShape(Hold):
    """Returns (n, 2) positions."""

    def plan(self, t, positions, velocities):
        return Targets(position=self.start[:, :2].copy())


class Raises(Hold):
    """Fails after a few ticks."""

    def plan(self, t, positions, velocities):
        if t > 0.25:
            raise RuntimeError("lost its map")
        return super().plan(t, positions, velocities)


class GlobalRandom(Hold):
    """Draws from numpy's global generator instead of the rng it was given."""

    def plan(self, t, positions, velocities):
        jitter = np.random.uniform(-0.1, 0.1, size=self.start.shape)
        return Targets(position=self.start + jitter * (0, 0, 0))


class NoPlan:
    """Has reset but no plan."""

    def __init__(self, config):
        pass

    def reset(self, spec, start_positions, rng):
        pass
