"""The paper's coverage metrics on sampled ground points, plus flight accounting.

`CoverageMetrics` is a `TickObserver`: it reads each tick's `TickState` and keeps per point
and per drone counters only, so its memory does not grow with the mission (the time series,
one row of scalars every `log_every` ticks, is the only thing that does).

Per ground point, from `TickState.seen` (a tick is "seen" or not; a visit is a maximal run
of seen ticks):

* percent coverage: share of points seen at least once, in percent;
* visit count: number of separate visits (unseen -> seen transitions, the first included);
* revisit time: a gap runs from the end of one visit (the first unseen tick after it) to the
  start of the next, so a point seen for D ticks of every P has gaps of (P - D) ticks.
  `revisit_time_mean_paper` is the paper's figure: each point's revisit time is the mean of
  its gaps, 0 for a point visited fewer than twice, averaged over all points.
  `revisit_time_mean` and `revisit_time_std` are the mean and (population) spread of all
  gaps that really happened, pooled over points; None while no point has been revisited;
* time spent: seen ticks x tick, the cumulative time the point was in view.
Team figures are means over points.

Per drone: contacts with buildings, other drones (one event per pair) and the ground,
counted as events with the time of the first; time above the sensing band (z > h~ + band);
distance flown (sum of |dp| between ticks); the thrust impulse (`TickState.impulse`, N s)
as an energy proxy; failures as {agent, time, reason}. A drone stops accruing distance and
time above the band once it has failed. Distance starts at the first tick's position unless
`start_positions` is given.

Where drone time goes: each tick's `Targets.mode` (urbansim.protocols.MODES: free in the
band, climbing, crossing, descending, braking, holding, over a roof, raised) is counted per
drone; `mode_share` (team) and `mode_share_by_agent` are shares of drone-ticks, and
`observing_share` is the share of drone-ticks the camera observed (in band and level).
Modes are counted only on ticks whose targets carry them, so their shares are of those.

Pinned drones: `slowest_window_speed` is, per drone, the lowest mean speed (path length /
`window`, 60 s) over any window that starts after `settle` (60 s), None until one has
passed (or for a drone failed before one did); `slowest_window_speed_min` the team's worst,
with the drone and the end time of the first window that slow.

All reported values are plain Python floats, ints, None and lists (JSON-ready).
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

from urbansim.config import check_count, require
from urbansim.errors import ConfigError
from urbansim.protocols import MODES
from urbansim.spec import MissionSpec

# accumulator slots (int64), updated by the point kernel; time spent is kept per visit
# (closed visits' ticks, plus open visits counted from their start), so a tick costs work
# only where a point enters or leaves view
_COVERED, _VISITS, _GAPS, _GAP_SUM, _GAP_SUMSQ, _SPENT_CLOSED, _OPEN, _OPEN_START_SUM = range(8)


@numba.njit(cache=True)
def _points_step(seen, tick, prev, visits, start_tick, end_tick, spent_closed, gap_sum, gap_n,
                 acc):  # pragma: no cover - jitted
    for j in range(seen.shape[0]):
        s = seen[j]
        if s == prev[j]:
            continue
        prev[j] = s
        if s:  # a visit starts
            if visits[j] == 0:
                acc[0] += 1
            else:
                g = tick - end_tick[j]
                gap_sum[j] += g
                gap_n[j] += 1
                acc[2] += 1
                acc[3] += g
                acc[4] += g * g
            visits[j] += 1
            acc[1] += 1
            start_tick[j] = tick
            acc[6] += 1
            acc[7] += tick
        else:  # the visit ended on the previous tick
            end_tick[j] = tick
            d = tick - start_tick[j]
            spent_closed[j] += d
            acc[5] += d
            acc[6] -= 1
            acc[7] -= start_tick[j]


@numba.njit(cache=True)
def _paper_revisit_sum(gap_sum, gap_n):  # pragma: no cover - jitted
    total = 0.0
    for j in range(gap_sum.shape[0]):
        if gap_n[j] > 0:
            total += gap_sum[j] / gap_n[j]
    return total


@numba.njit(cache=True)
def _agents_step(positions, failed, last, have_last, distance, above_ticks, observing, observing_ticks,
                 z_above):  # pragma: no cover - jitted
    for i in range(positions.shape[0]):
        if failed[i]:
            continue
        x = positions[i, 0]
        y = positions[i, 1]
        z = positions[i, 2]
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            continue
        if have_last[i]:
            dx = x - last[i, 0]
            dy = y - last[i, 1]
            dz = z - last[i, 2]
            distance[i] += math.sqrt(dx * dx + dy * dy + dz * dz)
        last[i, 0] = x
        last[i, 1] = y
        last[i, 2] = z
        have_last[i] = True
        if z > z_above:
            above_ticks[i] += 1
        if observing[i]:
            observing_ticks[i] += 1


@numba.njit(cache=True)
def _modes_step(mode, failed, counts):  # pragma: no cover - jitted
    k = counts.shape[1]
    for i in range(mode.shape[0]):
        m = mode[i]
        if failed[i] or m < 0 or m >= k:
            continue
        counts[i, m] += 1


@numba.njit(cache=True)
def _window_step(distance, failed, ring, slot, back, span, slowest, slowest_end, now):  # pragma: no cover - jitted
    """Store this tick's cumulative distances in `ring[slot]`; where `back` >= 0, the mean
    speed since `ring[back]` (over `span` s) lowers each live drone's slowest window."""
    for i in range(distance.shape[0]):
        ring[slot, i] = distance[i]
        if back < 0 or failed[i]:
            continue
        v = (distance[i] - ring[back, i]) / span
        if v < slowest[i]:
            slowest[i] = v
            slowest_end[i] = now


class CoverageMetrics:
    """Streams `TickState`s into the paper's metrics; `final()` and `timeseries` report them.

    `points` (m, 2) are the sampled ground points (only their number matters here), `spec`
    the mission's shared quantities (the tick and the sensing band come from it),
    `n_agents` the team size, `log_every` the ticks between rows of `timeseries`.
    """

    def __init__(self, points: np.ndarray, spec: MissionSpec, n_agents: int, log_every: int,
                 start_positions: np.ndarray | None = None, window: float = 60.0, settle: float = 60.0) -> None:
        points = np.asarray(points, dtype=float)
        if points.ndim != 2 or points.shape[1] != 2 or len(points) < 1:
            raise ConfigError("points", f"must be a non-empty (m, 2) array of ground xy, got shape {points.shape}")
        self.n_points = len(points)
        self.points = points.copy()
        self.tick = float(spec.tick)
        self.n_agents = check_count("agents", n_agents)
        self.log_every = check_count("log_every", log_every)
        self.above_band_altitude = spec.above_band
        require(isinstance(window, (int, float)) and math.isfinite(window) and window > 0, "window",
                f"must be a finite time > 0 s, got {window!r}")
        require(isinstance(settle, (int, float)) and math.isfinite(settle) and settle >= 0, "settle",
                f"must be a finite time >= 0 s, got {settle!r}")
        self.window_ticks = max(int(round(window / self.tick)), 1)
        self.settle_ticks = int(round(settle / self.tick))
        self._start = None if start_positions is None else np.asarray(start_positions, dtype=float).reshape(-1, 3)
        if self._start is not None and len(self._start) != self.n_agents:
            raise ConfigError("start_positions", f"needs {self.n_agents} rows, got {len(self._start)}")
        self.reset()

    def reset(self) -> None:
        """Forget everything: a new mission starts."""
        m, n = self.n_points, self.n_agents
        self._prev = np.zeros(m, dtype=np.bool_)
        self._visits = np.zeros(m, dtype=np.int64)
        self._start_tick = np.zeros(m, dtype=np.int64)
        self._end_tick = np.zeros(m, dtype=np.int64)
        self._spent_closed = np.zeros(m, dtype=np.int64)
        self._gap_sum = np.zeros(m, dtype=np.int64)
        self._gap_n = np.zeros(m, dtype=np.int64)
        self._acc = np.zeros(8, dtype=np.int64)
        self._last_tick = 0
        self._unseen = np.zeros(m, dtype=np.bool_)
        self._last = np.zeros((n, 3))
        self._have_last = np.zeros(n, dtype=np.bool_)
        if self._start is not None:
            self._last[:] = self._start
            self._have_last[:] = True
        self._distance = np.zeros(n)
        self._above_ticks = np.zeros(n, dtype=np.int64)
        self._observing_ticks = np.zeros(n, dtype=np.int64)
        self._no_failures = np.zeros(n, dtype=np.bool_)
        self._impulse = np.zeros(n)
        self._mode_ticks = np.zeros((n, len(MODES)), dtype=np.int64)
        self._ring = np.zeros((self.window_ticks + 1, n))
        self._slowest = np.full(n, np.inf)
        self._slowest_end = np.zeros(n)
        self._contacts = {"building": 0, "agent": 0, "ground": 0}
        self._first_contact: dict[str, float | None] = {"building": None, "agent": None, "ground": None}
        self._contacts_by_agent = {k: np.zeros(n, dtype=np.int64) for k in self._contacts}
        self._failures: list[dict[str, Any]] = []
        self.ticks = 0
        self.time = 0.0
        self.timeseries: list[dict[str, Any]] = []

    # -- streaming -------------------------------------------------------------------
    def on_tick(self, state: Any) -> None:
        """Take one tick's state (a `TickState` or anything with the same fields)."""
        self.update(state.ticks, state.time, state.seen, positions=state.positions,
                    observing=state.observing, failed=state.failed, impulse=state.impulse,
                    new_contacts=state.new_contacts, new_failures=state.new_failures,
                    mode=state.targets.mode)

    def update(self, ticks: int, time: float, seen: np.ndarray | None, positions: np.ndarray | None = None,
               observing: np.ndarray | None = None, failed: np.ndarray | None = None,
               impulse: np.ndarray | None = None, new_contacts: Any = (), new_failures: Any = (),
               mode: np.ndarray | None = None) -> None:
        """One tick, by field; what is None is left out of this tick's accounting."""
        if seen is None:
            seen = self._unseen
        elif seen.shape != (self.n_points,) or seen.dtype != np.bool_:
            seen = np.asarray(seen, dtype=np.bool_)
            if seen.shape != (self.n_points,):
                raise ValueError(f"seen must be ({self.n_points},) bool, got shape {seen.shape}")
        tick = int(ticks)  # the index of this tick: ticks completed
        _points_step(seen, tick, self._prev, self._visits, self._start_tick, self._end_tick,
                     self._spent_closed, self._gap_sum, self._gap_n, self._acc)
        self._last_tick = tick
        if positions is not None:
            _agents_step(positions, self._no_failures if failed is None else failed, self._last, self._have_last,
                         self._distance, self._above_ticks,
                         self._no_failures if observing is None else observing, self._observing_ticks,
                         self.above_band_altitude)
            # ring slot k % (w + 1) holds the cumulative distance after tick k + 1; this is tick
            # self.ticks + 1, and its window starts after tick self.ticks + 1 - w
            w = self.window_ticks
            back = (self.ticks - w) % (w + 1) if self.ticks + 1 - w >= self.settle_ticks else -1
            _window_step(self._distance, self._no_failures if failed is None else failed, self._ring,
                         self.ticks % (w + 1), back, w * self.tick, self._slowest, self._slowest_end,
                         float(time))
        if mode is not None:
            _modes_step(np.asarray(mode, dtype=np.int64), self._no_failures if failed is None else failed,
                        self._mode_ticks)
        if impulse is not None:
            np.copyto(self._impulse, impulse)
        for c in new_contacts:
            kind = c.other
            if kind in self._contacts:
                self._contacts[kind] += 1
                by_agent = self._contacts_by_agent[kind]
                by_agent[c.agent] += 1
                if kind == "agent" and 0 <= c.other_index < self.n_agents:
                    by_agent[c.other_index] += 1  # one event per pair: both drones touched
                if self._first_contact[kind] is None:
                    self._first_contact[kind] = float(c.time)
        for f in new_failures:
            self._failures.append({"agent": int(f.agent), "time": float(f.time), "reason": str(f.reason)})
        self.ticks += 1
        self.time = float(time)
        if tick % self.log_every == 0:
            self.timeseries.append(self.row(tick))

    # -- reporting -------------------------------------------------------------------
    def _revisit(self) -> tuple[float, float | None, float | None]:
        acc = self._acc
        paper = _paper_revisit_sum(self._gap_sum, self._gap_n) / self.n_points * self.tick
        gaps = int(acc[_GAPS])
        if gaps == 0:
            return paper, None, None
        mean = acc[_GAP_SUM] / gaps
        var = max(acc[_GAP_SUMSQ] / gaps - mean * mean, 0.0)
        return paper, float(mean * self.tick), float(math.sqrt(var) * self.tick)

    def _seen_ticks_total(self) -> int:
        """Point-ticks in view so far: closed visits, plus open ones up to the last tick."""
        acc = self._acc
        return int(acc[_SPENT_CLOSED] + acc[_OPEN] * (self._last_tick + 1) - acc[_OPEN_START_SUM])

    def row(self, ticks: int | None = None) -> dict[str, Any]:
        """The metrics now, as one time-series row of scalars."""
        acc = self._acc
        m, n = self.n_points, self.n_agents
        paper, mean, std = self._revisit()
        return {
            "ticks": int(self.ticks if ticks is None else ticks),
            "time": self.time,
            "coverage_percent": float(100.0 * acc[_COVERED] / m),
            "visits_mean": float(acc[_VISITS] / m),
            "revisit_time_mean_paper": float(paper),
            "revisit_time_mean": mean,
            "revisit_time_std": std,
            "time_spent_mean": float(self._seen_ticks_total() * self.tick / m),
            "building_contacts": self._contacts["building"],
            "agent_contacts": self._contacts["agent"],
            "ground_contacts": self._contacts["ground"],
            "failed_count": len(self._failures),
            "time_above_band_mean": float(self._above_ticks.sum() * self.tick / n),
            "distance_flown_mean": float(self._distance.sum() / n),
            "energy_proxy_total": float(self._impulse.sum()),
            "observing_share": self._observing_share(),
            **{f"mode_{name}": share for name, share in zip(MODES, self._team_mode_shares())},
        }

    def _observing_share(self) -> float:
        return float(self._observing_ticks.sum() / (self.n_agents * self.ticks)) if self.ticks else 0.0

    def _team_mode_shares(self) -> list[float | None]:
        total = self._mode_ticks.sum()
        if total == 0:
            return [None] * len(MODES)
        return [float(v) for v in self._mode_ticks.sum(axis=0) / total]

    def slowest_windows(self) -> np.ndarray:
        """(n,) m/s, each drone's slowest window so far (inf where none has passed)."""
        return self._slowest.copy()

    def final(self) -> dict[str, Any]:
        """Every metric at the last tick seen, team means beside per-drone lists."""
        acc = self._acc
        n = self.n_agents
        out = self.row()
        del out["failed_count"]
        above = self._above_ticks * self.tick
        out.update({
            "ticks": self.ticks,
            "n_points": self.n_points,
            "n_agents": n,
            "points_covered": int(acc[_COVERED]),
            "points_revisited": int(np.count_nonzero(self._gap_n)),
            "revisits": int(acc[_GAPS]),
            "first_building_contact_time": self._first_contact["building"],
            "first_agent_contact_time": self._first_contact["agent"],
            "first_ground_contact_time": self._first_contact["ground"],
            "building_contacts_by_agent": self._contacts_by_agent["building"].tolist(),
            "agent_contacts_by_agent": self._contacts_by_agent["agent"].tolist(),
            "failed_agents": [dict(f) for f in self._failures],
            "time_above_band_total": float(above.sum()),
            "time_above_band": above.tolist(),
            "time_observing_mean": float(self._observing_ticks.sum() * self.tick / n),
            "distance_flown_total": float(self._distance.sum()),
            "distance_flown": self._distance.tolist(),
            "energy_proxy_mean": float(self._impulse.sum() / n),
            "energy_proxy": self._impulse.tolist(),
            "mode_names": list(MODES),
            "mode_share": dict(zip(MODES, self._team_mode_shares())),
            "mode_share_by_agent": self._agent_mode_shares(),
            "observing_share_by_agent": (self._observing_ticks / max(self.ticks, 1)).tolist(),
        })
        for name in MODES:
            del out[f"mode_{name}"]
        slow = np.where(np.isfinite(self._slowest), self._slowest, np.nan)
        out["slowest_window_speed"] = [None if math.isnan(v) else float(v) for v in slow]
        if np.isfinite(self._slowest).any():
            worst = int(np.argmin(self._slowest))
            out["slowest_window_speed_min"] = {"agent": worst, "speed": float(self._slowest[worst]),
                                               "window_end_time": float(self._slowest_end[worst]),
                                               "window_s": self.window_ticks * self.tick}
        else:
            out["slowest_window_speed_min"] = None
        return out

    def _agent_mode_shares(self) -> list[list[float]] | None:
        per = self._mode_ticks.sum(axis=1)
        if per.sum() == 0:
            return None
        return (self._mode_ticks / np.maximum(per, 1)[:, None]).tolist()

    def per_point(self) -> dict[str, np.ndarray]:
        """Copies of the per-point counters: visits, time spent (s), paper revisit time (s)."""
        revisit = np.zeros(self.n_points)
        np.divide(self._gap_sum, self._gap_n, out=revisit, where=self._gap_n > 0)
        spent = self._spent_closed + np.where(self._prev, self._last_tick + 1 - self._start_tick, 0)
        return {"visits": self._visits.copy(), "time_spent": spent * self.tick,
                "revisit_time": revisit * self.tick}
