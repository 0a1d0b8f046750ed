"""Multi-agent lawnmower (paper Algorithm 1): one boustrophedon cycle, n rotated copies.

* `boustrophedon(extent, radius, overlap, axis, phase)` is the single-agent cycle over the
  vacant rectangle: straight passes along x or y, at most swath = 2 r (1 - overlap) apart,
  r the camera footprint radius; passes end just far enough in for the footprint to reach
  the edge, and the pass count is made even so the cycle closes with one leg back along
  the start side. Without `phase` the outermost passes lie swath / 2 inside the map edge;
  with it the lane grid is shifted by phase x swath (`lane_offsets`).
* Placement (`placement`): the paper fixes neither the lanes' offset across the sweep nor
  the sweep axis, and on a regular city the default grid can put every pass on a row of
  roofs (short-dense: 0 % of the repaired cycle at the sensing altitude). Each of
  `placement_candidates` phases x both axes (`axis="any"`) is repaired and its share of
  length in the sensing band measured (`observing_share`); "seeded" (default) draws one
  from the rng among those keeping at least `placement_floor` (0.6) of the best share,
  "best" takes the best, "paper" the unshifted grid along the longer side (or `axis`).
  `LawnmowerCore.report()` (in metrics.json as `planner_report`) gives the cycle's share.
* `repair_path` (planners/flyover.py) lifts it over the tall buildings; the result is the
  cycle Pi of 3D length L that every drone flies, timed at `schedule_speed` x u_max on the
  level, and 0.8 x the controller's climb and descent limits on the vertical legs.
* rotateCycle: at t = 0 the team's phase phi_0 is drawn uniformly on [0, L) from the rng
  ("random points on the cycle"); drone i's place on the cycle is phi_0 + i L / n (mod L),
  so the drones stay i / n of the cycle length apart.
* The drones start wherever the world put them. A drone off its schedule flies straight to
  the first point of its schedule it can reach in time at 0.95 u_max (the intercept,
  recomputed every second, so delays from flying over buildings are absorbed), waits
  there if early, and follows the schedule from then on. The schedule runs below u_max so
  a drone that falls behind catches up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from planners.base import PLANNERS, FlyoverConfig, LayeredPlanner, PlannerEntry, param
from planners.flyover import flying_over, lead_distance, repair_path, required_altitude_raster
from urbansim.errors import ConfigError
from urbansim.protocols import Targets
from urbansim.spec import MissionSpec

CHASE_SPEED = 0.95   # x u_max, the speed an intercept is planned for
ON_TOLERANCE = 1.5   # m, a drone this close to its schedule point is on schedule
OFF_TOLERANCE = 4.0  # m, an on-schedule drone further off than this starts chasing again
TABLE_STEP = 0.2     # s, schedule sampling for the intercept search
RETURN_LIFT = 6.0    # m the return leg flies above the turns it runs along (the stacked-pair band is 5 m)
INTERCEPT_APART = 4.0  # m, intercepts drones wait at stay this far apart (beyond the 3 m separation radius)
VERTICAL_SHARE = 0.8  # of the controller's climb / descent limit, on the cycle's vertical legs


@dataclass(frozen=True)
class LawnmowerConfig(FlyoverConfig):
    """Lawnmower: one boustrophedon cycle shared by the team, offset by i / n of its length."""

    overlap: float = param(0.1, "-", low=0.0, high=1.0, high_open=True,
                           doc="share of the footprint diameter neighbouring passes overlap")
    schedule_speed: float = param(0.9, "x u_max", low=0.1, high=1.0, high_open=True,
                                  doc="schedule speed on level legs, below u_max so late drones catch up")
    axis: str = param("any", choices=("any", "auto", "x", "y"),
                      doc="pass direction: along x, along y, along the longer side (auto), or either (any: "
                          "chosen with the lane offset by `placement`; the longer side for placement=paper)")
    placement: str = param("seeded", choices=("seeded", "best", "paper"),
                           doc="lanes across the sweep: seeded (offset and axis drawn from the trial seed among "
                               "the placements whose cycle keeps at least `placement_floor` of the best one's "
                               "share at the sensing altitude), best (the placement with the largest share), "
                               "paper (outer passes swath / 2 inside the map, as the map falls)")
    placement_floor: float = param(0.6, "-", low=0.0, high=1.0,
                                   doc="seeded placement: least share of the best placement's observing share")
    placement_candidates: int = param(12, "offsets", low=1, high=256,
                                      doc="lane offsets tried per axis (evenly over one swath)")
    chase_refresh: int = param(10, "ticks", low=1, high=1000,
                               doc="ticks between intercept recomputations for drones off schedule")


EDGE_IN = 1.0   # m, no pass lies nearer the map edge than this (the map-bounds margin)


LANE_TOLERANCE = 1e-9   # m, how far a lane may miss the half-swath line by rounding alone


def lane_offsets(width: float, swath: float, phase: float | None = None) -> np.ndarray:
    """Pass positions across a sweep of `width`, ascending, an even count where there are two or more.

    `phase` None: passes evenly spread with the outer ones swath / 2 inside (at most swath
    apart). `phase` in [0, 1): the grid phase x swath + k x swath, kept within EDGE_IN of
    the edges, a pass added at EDGE_IN where an edge is further than swath / 2 from the
    nearest pass, and one in the widest gap if the count is odd, so every point across
    the sweep is within swath / 2 of a pass and neighbours are at most swath apart.
    """
    half = min(swath / 2, width / 2)
    if width <= swath:
        return np.array([width / 2])
    if phase is None:
        m = int(math.ceil((width - swath) / swath - 1e-9)) + 1
        m += m % 2
        return np.linspace(half, width - half, m)
    edge = min(EDGE_IN, half)
    start = (phase % 1.0) * swath
    lanes = [y for y in start + swath * np.arange(int(math.ceil(width / swath)) + 2) if edge <= y <= width - edge]
    # a grid lane that lands on the half-swath line up to rounding (k x swath in floating
    # point) already serves the edge: one added there too would fly the same lane twice
    if not lanes or lanes[0] > half + LANE_TOLERANCE:
        lanes.insert(0, edge)
    if lanes[-1] < width - half - LANE_TOLERANCE:
        lanes.append(width - edge)
    if len(lanes) % 2:
        walls = [edge] + lanes + [width - edge]
        gaps = np.diff(walls)
        k = int(np.argmax(gaps))
        lanes.append((walls[k] + walls[k + 1]) / 2)
        lanes.sort()
    return np.asarray(lanes, dtype=float)


def boustrophedon(extent: tuple[float, float], radius: float, overlap: float, axis: str = "auto",
                  phase: float | None = None) -> np.ndarray:
    """Closed boustrophedon cycle over [0, L1] x [0, L2]: (k, 2) vertices, first == last.

    Passes are at most swath = 2 radius (1 - overlap) apart (`lane_offsets`: by default the
    outer ones swath / 2 inside the map; with `phase`, the lane grid shifted by phase x
    swath); a pass ends where the footprint disc still reaches the map edge midway between
    it and its unjoined neighbour (radius sqrt(1 - (1 - overlap)^2) from the edge, at
    least 1 m in and at most swath / 2), so the band of the cycle covers the corners.
    `axis` "any" is read as "auto" (the longer side).
    """
    l1, l2 = float(extent[0]), float(extent[1])
    swath = 2.0 * radius * (1.0 - overlap)
    along_x = (l1 >= l2) if axis in ("auto", "any") else axis == "x"
    length, width = (l1, l2) if along_x else (l2, l1)
    offsets = lane_offsets(width, swath, phase)
    reach = radius * math.sqrt(max(1.0 - (1.0 - overlap) ** 2, 0.0))
    a = min(max(reach, 1.0), swath / 2, length / 2)
    b = length - a
    pts: list[tuple[float, float]] = []
    if len(offsets) == 1:
        y = offsets[0]
        pts = [(a, y), (b, y), (a, y)]
    else:
        for k, y in enumerate(offsets):
            pts += [(a, y), (b, y)] if k % 2 == 0 else [(b, y), (a, y)]
        pts.append((a, offsets[0]))
    arr = np.asarray(pts)
    return arr if along_x else arr[:, ::-1].copy()


def observing_share(vertices: np.ndarray, ceiling: float) -> float:
    """Share of a closed 3D path's length flown at or below `ceiling` (m): the sensing band."""
    v = np.asarray(vertices, dtype=float)
    d = np.diff(v, axis=0)
    length = np.sqrt((d ** 2).sum(axis=1))
    z0 = np.minimum(v[:-1, 2], v[1:, 2])
    rise = np.abs(d[:, 2])
    # the part of each segment below the ceiling (z is linear along a segment)
    below = np.where(rise > 1e-12, np.clip((ceiling - z0) / np.maximum(rise, 1e-12), 0.0, 1.0),
                     (z0 <= ceiling + 1e-9).astype(float))
    total = float(length.sum())
    return float((length * below).sum() / total) if total > 0 else 0.0


class Cycle:
    """A closed 3D polyline timed for flight: arc length and time at every vertex."""

    def __init__(self, vertices: np.ndarray, level_speed: float, climb_speed: float, descent_speed: float) -> None:
        v = np.asarray(vertices, dtype=float)
        d = np.diff(v, axis=0)
        horiz = np.hypot(d[:, 0], d[:, 1])
        length = np.sqrt(horiz ** 2 + d[:, 2] ** 2)
        rate = np.where(d[:, 2] > 0, climb_speed, descent_speed)
        duration = np.where(horiz > 1e-12, length / level_speed, np.abs(d[:, 2]) / rate)
        duration = np.maximum(duration, 1e-9)
        self.vertices = v
        self.arc = np.concatenate([[0.0], np.cumsum(length)])
        self.times = np.concatenate([[0.0], np.cumsum(duration)])
        self.length = float(self.arc[-1])
        self.period = float(self.times[-1])
        self.seg_velocity = d / duration[:, None]

    def time_at(self, arc: np.ndarray) -> np.ndarray:
        return np.interp(np.mod(arc, self.length), self.arc, self.times)

    def arc_at(self, time: np.ndarray) -> np.ndarray:
        return np.interp(np.mod(time, self.period), self.times, self.arc)

    def state_at(self, time: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (k, 3) and velocities (k, 3) on the cycle at times `time` (s)."""
        tau = np.asarray(time, dtype=float).reshape(-1)
        pos = np.empty((len(tau), 3))
        vel = np.empty((len(tau), 3))
        _state_at(tau, self.period, self.times, self.vertices, self.seg_velocity, pos, vel)
        return pos, vel


@numba.njit(cache=True)
def _state_at(time, period, times, vertices, seg_velocity, pos, vel):  # pragma: no cover - jitted
    """`Cycle.state_at`: for each time, its place in the cycle's period, the segment it lies
    on (the last vertex time at or before it), and the point that far along the segment."""
    last = len(times) - 2
    for i in range(time.shape[0]):
        tau = time[i] % period
        seg = min(max(np.searchsorted(times, tau, side="right") - 1, 0), last)
        frac = (tau - times[seg]) / (times[seg + 1] - times[seg])
        for k in range(3):
            pos[i, k] = vertices[seg, k] + frac * (vertices[seg + 1, k] - vertices[seg, k])
            vel[i, k] = seg_velocity[seg, k]


@numba.njit(cache=True)
def _intercepts(pos, base, table, step, speed, slack, taken, n_taken, apart, out_index,
                out_wait):  # pragma: no cover - jitted
    """For each drone: the first table index j ahead of `base` whose point it can reach in
    j * step seconds at `speed` (horizontal distance, minus `slack`) and that lies at least
    `apart` (horizontally) from every point in `taken[:n_taken]`, the intercepts other
    drones wait at; each choice is added to `taken`. Drones that wait for their schedule
    at one point would stack up over it, each keeping the one below from climbing."""
    m = table.shape[0]
    for i in range(pos.shape[0]):
        b = int(math.floor(base[i]))
        found = -1
        first = -1
        for j in range(m):
            k = (b + j) % m
            dx = table[k, 0] - pos[i, 0]
            dy = table[k, 1] - pos[i, 1]
            if math.sqrt(dx * dx + dy * dy) - slack > speed * j * step:
                continue
            if first < 0:
                first = j
            clear = True
            for q in range(n_taken):
                ex = table[k, 0] - taken[q, 0]
                ey = table[k, 1] - taken[q, 1]
                if ex * ex + ey * ey < apart * apart:
                    clear = False
                    break
            if clear:
                found = j
                break
        if found < 0:
            found = first if first >= 0 else m - 1
        k = (b + found) % m
        out_index[i] = k
        out_wait[i] = found * step
        taken[n_taken, 0] = table[k, 0]
        taken[n_taken, 1] = table[k, 1]
        n_taken += 1


def lift_return_leg(vertices: np.ndarray, planar: np.ndarray, lift: float) -> np.ndarray:
    """The closed 3D cycle with its return leg (from the last pass back to the first) flown
    `lift` m higher, with a vertical climb onto it and a descent off it.

    The return leg runs along the lane ends the turns between passes already use, in the
    other direction: flown at the same height, drones scheduled on the two meet head-on
    there, and with many drones the separation layer stacks them and throws them off
    their schedule. `lift` above the stacked-pair band of the separation layer they pass
    over one another.
    """
    v = np.asarray(vertices, dtype=float)
    end = np.asarray(planar[-2], dtype=float)     # where the last pass ends
    at_end = np.flatnonzero(np.all(np.isclose(v[:, :2], end, atol=1e-9), axis=1))
    if lift <= 0 or len(at_end) == 0:
        return v
    i = int(at_end[-1])
    if i >= len(v) - 1:
        return v
    head = v[:i + 1]
    leg = v[i:-1].copy()                          # from the last pass's end to the closing vertex
    leg[:, 2] += lift
    close_high = v[-1].copy()
    close_high[2] += lift
    return np.vstack([head, leg, close_high[None], v[-1:]])


class LawnmowerCore:
    """The lawnmower schedule and its catch-up logic (see the module docstring)."""

    def __init__(self, config: LawnmowerConfig) -> None:
        self.config = config

    def reset(self, spec: MissionSpec, start_positions: np.ndarray, rng: np.random.Generator) -> None:
        c = self.config
        self.spec = spec
        self.n = n_agents = len(start_positions)
        city = spec.city
        radius = spec.footprint_radius
        self.swath = 2.0 * radius * (1.0 - c.overlap)
        level = c.schedule_speed * spec.u_max
        raster = required_altitude_raster(spec, c) if c.flyover else None
        ceiling = spec.above_band

        def repaired(axis: str, phase: float | None) -> tuple[np.ndarray, np.ndarray]:
            planar = boustrophedon(city.extent, radius, c.overlap, axis, phase)
            if raster is None:
                flat = np.column_stack([planar, np.full(len(planar), spec.altitude)])
                return planar, lift_return_leg(flat, planar, RETURN_LIFT)
            path = repair_path(planar, raster, spec.altitude, ahead=lead_distance(spec, level))
            return planar, lift_return_leg(path, planar, RETURN_LIFT)

        # the placement: the lanes' offset across the sweep (and the axis) must not be an
        # accident of the map; a dense grid of buildings can put every pass on a roof row
        if c.placement == "paper":
            candidates = [(c.axis, None)]
        else:
            axes = ("x", "y") if c.axis == "any" else (c.axis,)
            phases = np.arange(c.placement_candidates) / c.placement_candidates
            candidates = [(a, float(p)) for a in axes for p in phases]
        built = [repaired(a, p) for a, p in candidates]
        shares = np.array([observing_share(v, ceiling) for _, v in built])
        best = float(shares.max())
        if c.placement == "seeded":
            fit = np.flatnonzero(shares >= c.placement_floor * best - 1e-12)
            pick = int(fit[rng.integers(len(fit))])
        else:
            pick = int(np.argmax(shares))
        self.planar, vertices = built[pick]
        self.placement = {"axis": candidates[pick][0] if candidates[pick][0] not in ("auto", "any") else
                          ("x" if city.extent[0] >= city.extent[1] else "y"),
                          "phase": candidates[pick][1], "observing_share": float(shares[pick]),
                          "best_observing_share": best}
        self.cycle = Cycle(vertices, level, VERTICAL_SHARE * spec.climb_rate, VERTICAL_SHARE * spec.descent_rate)
        if self.cycle.length <= 0:
            raise ConfigError("extent", "the map is too small for a lawnmower cycle")
        phase0 = float(rng.uniform(0.0, self.cycle.length))
        self.phases = np.mod(phase0 + np.arange(n_agents) * self.cycle.length / n_agents, self.cycle.length)
        self.time_offsets = self.cycle.time_at(self.phases)
        steps = max(int(math.ceil(self.cycle.period / TABLE_STEP)), 1)
        self.table_step = self.cycle.period / steps
        self.table, _ = self.cycle.state_at(np.arange(steps) * self.table_step)
        self.on_schedule = np.zeros(n_agents, dtype=bool)
        self.intercept = np.zeros((n_agents, 3))
        self.intercept_time = np.full(n_agents, -np.inf)   # s, when the schedule passes it
        self.last_refresh = np.full(n_agents, -10 ** 9, dtype=np.int64)
        self.tick_index = 0
        self._idx = np.zeros(n_agents, dtype=np.int64)
        self._wait = np.zeros(n_agents)

    @property
    def cycle_length(self) -> float:
        return self.cycle.length

    def report(self) -> dict:
        """The cycle flown, for metrics.json: length, placement and its share at the sensing altitude."""
        return {"cycle_length_m": self.cycle.length, "cycle_period_s": self.cycle.period,
                "sweep_axis": self.placement["axis"], "lane_phase": self.placement["phase"],
                "cycle_observing_share": self.placement["observing_share"],
                "best_placement_observing_share": self.placement["best_observing_share"]}

    def schedule(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Every drone's scheduled position and velocity at time t."""
        return self.cycle.state_at(self.time_offsets + t)

    def plan(self, t: float, positions: np.ndarray, velocities: np.ndarray) -> Targets:
        c = self.config
        sched_p, sched_v = self.schedule(t)
        err = np.linalg.norm(positions - sched_p, axis=1)
        self.on_schedule = np.where(self.on_schedule, err <= OFF_TOLERANCE, err <= ON_TOLERANCE)
        chasing = ~self.on_schedule
        due = chasing & ((self.tick_index - self.last_refresh >= c.chase_refresh)
                         | (self.intercept_time < t))
        if due.any():
            base = np.mod(self.time_offsets[due] + t, self.cycle.period) / self.table_step
            idx = self._idx[:due.sum()]
            wait = self._wait[:due.sum()]
            # intercepts still ahead of the other chasing drones: no two wait at one point
            waiting = chasing & ~due & (self.intercept_time >= t)
            taken = np.empty((self.n, 2))
            taken[:waiting.sum()] = self.intercept[waiting, :2]
            _intercepts(positions[due], base, self.table, self.table_step, CHASE_SPEED * self.spec.u_max, 0.5,
                        taken, int(waiting.sum()), INTERCEPT_APART, idx, wait)
            self.intercept[due] = self.table[idx]
            self.intercept_time[due] = t + wait
            self.last_refresh[due] = self.tick_index
        self.tick_index += 1
        return Targets(position=np.where(chasing[:, None], self.intercept, sched_p),
                       velocity=np.where(chasing[:, None], 0.0, sched_v),
                       yaw=np.full(self.n, c.yaw),
                       observing=chasing | (sched_p[:, 2] <= self.spec.above_band))


def build(config: LawnmowerConfig) -> LayeredPlanner:
    core = LawnmowerCore(config)
    return flying_over("lawnmower", config, core)


PLANNERS.register("lawnmower", PlannerEntry(LawnmowerConfig, build,
                                            "one boustrophedon cycle, drone i offset by i/n of its length"))
