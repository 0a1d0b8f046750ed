"""Where targets may lie: the map box, `MissionSpec.edge_margin` inside the map's edges.

One piece of code for both users of the rule: the planners' map-bounds layer keeps every
target (and the feed-forward toward an edge) inside the box, and the controller's target
guard clips whatever still reaches it and counts the clip. Both read the box from the
mission spec (`MissionSpec.map_box`), so they can never disagree on where the edge is.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from urbansim.spec import MissionSpec


def map_box(spec: MissionSpec) -> np.ndarray:
    """(4,) x0, y0, x1, y1 in m, as the kernels below take it."""
    return np.asarray(spec.map_box, dtype=float)


@numba.njit(cache=True, inline="always")
def clamp_to_box(x, y, box):  # pragma: no cover - jitted
    """(x, y) moved onto the nearest point of the box (unchanged inside it)."""
    return min(max(x, box[0]), box[2]), min(max(y, box[1]), box[3])


@numba.njit(cache=True)
def keep_targets_in_box(positions, target_pos, target_vel, box, brake):  # pragma: no cover - jitted
    """Clamp (n, 3) target positions into the box, and limit the (n, 3) feed-forward toward
    each edge to the speed a drone at `positions` can still brake (at `brake` m/s^2) before it."""
    for i in range(target_pos.shape[0]):
        target_pos[i, 0], target_pos[i, 1] = clamp_to_box(target_pos[i, 0], target_pos[i, 1], box)
        for a in range(2):
            up = math.sqrt(2.0 * brake * max(box[2 + a] - positions[i, a], 0.0))
            down = math.sqrt(2.0 * brake * max(positions[i, a] - box[a], 0.0))
            if target_vel[i, a] > up:
                target_vel[i, a] = up
            elif target_vel[i, a] < -down:
                target_vel[i, a] = -down
