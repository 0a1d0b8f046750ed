"""Multi-agent grid cover (paper Algorithm 6, "Rectangular"): n rectangles, one per drone.

The map is divided a priori into n equal-area rectangles as square as n allows, for any n
(primes included): r rows, the n drones spread over them with column counts differing by
at most one, each row as tall as its share of the drones (row j with c_j columns is
L2 c_j / n tall, so every rectangle has area L1 L2 / n). The row count is the one whose
worst rectangle is closest to square (|log aspect|), r ~ sqrt(n L2 / L1).

Each drone is assigned one rectangle by `scipy.optimize.linear_sum_assignment` on the
distances from the start positions to the centres, and holds that centre.

Ill-posed goals: a centre inside a building. By default (the paper) the drone goes there
and flyOverBuildings makes it hover over the roof at roof + clearance, not observing.
With `free_space_targets=True` the goal is the centroid of the rectangle's free part,
moved to the nearest point of the rectangle reachable at h~ when needed (see
planners/voronoi.py: `free_space_goals`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from scipy.optimize import linear_sum_assignment

from planners.base import PLANNERS, FlyoverConfig, HoldsGoals, LayeredPlanner, PlannerEntry, param
from planners.flyover import flying_over
from planners.voronoi import free_space_goals, reachable_region
from urbansim.protocols import Targets
from urbansim.spec import MissionSpec


@dataclass(frozen=True)
class RectangularConfig(FlyoverConfig):
    """Rectangular: each drone holds the centre of its own rectangle of the map."""

    free_space_targets: bool = param(False, doc="goal = centroid of the rectangle's free part, kept "
                                                "reachable (False: the paper's rectangle centre)")


def rows_for(n: int, extent: tuple[float, float]) -> list[int]:
    """Column counts per row (bottom to top) of the squarest equal-area split into n; of
    splits as square as each other, the one with fewer rows."""
    l1, l2 = extent
    best: tuple[float, list[int]] | None = None
    for r in range(1, n + 1):
        base, extra = divmod(n, r)
        cols = [base + 1] * extra + [base] * (r - extra)
        # rectangle in a row of c columns: (L1 / c) x (L2 c / n)
        worst = max(abs(math.log((l1 / c) / (l2 * c / n))) for c in cols)
        if best is None or worst < best[0] - 1e-12:
            best = (worst, cols)
    assert best is not None
    return best[1]


def rectangles(n: int, extent: tuple[float, float]) -> np.ndarray:
    """(n, 4) rectangles [x0, y0, x1, y1] that partition the map, row by row."""
    l1, l2 = extent
    cols = rows_for(n, extent)
    out = []
    y = 0.0
    for j, c in enumerate(cols):
        y1 = l2 if j == len(cols) - 1 else y + l2 * c / n
        xs = np.linspace(0.0, l1, c + 1)
        xs[-1] = l1
        for k in range(c):
            out.append((xs[k], y, xs[k + 1], y1))
        y = y1
    return np.asarray(out)


class RectangularCore(HoldsGoals):
    """Assign rectangles once, then hold their centres."""

    def __init__(self, config: RectangularConfig) -> None:
        self.config = config

    def reset(self, spec: MissionSpec, start_positions: np.ndarray, rng: np.random.Generator) -> None:
        c = self.config
        city = spec.city
        self.spec = spec
        self.n = n_agents = len(start_positions)
        self.rects = rectangles(n_agents, city.extent)
        centres = np.column_stack([(self.rects[:, 0] + self.rects[:, 2]) / 2,
                                   (self.rects[:, 1] + self.rects[:, 3]) / 2])
        if c.free_space_targets:
            cells = shapely.box(self.rects[:, 0], self.rects[:, 1], self.rects[:, 2], self.rects[:, 3])
            centres = free_space_goals(cells, city, reachable_region(spec, c))
        xy = np.asarray(start_positions, dtype=float)[:, :2]
        cost = np.linalg.norm(xy[:, None, :] - centres[None, :, :], axis=2)
        rows, cols = linear_sum_assignment(cost)
        self.assignment = np.empty(n_agents, dtype=np.int64)
        self.assignment[rows] = cols
        self.goals = centres[self.assignment]


    def plan(self, t: float, positions: np.ndarray, velocities: np.ndarray) -> Targets:
        return self.held.copy()


def build(config: RectangularConfig) -> LayeredPlanner:
    return flying_over("rectangular", config, RectangularCore(config))


PLANNERS.register("rectangular", PlannerEntry(RectangularConfig, build,
                                              "n equal rectangles a priori; each drone holds one centre"))
