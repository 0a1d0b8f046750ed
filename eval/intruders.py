"""How hard a patrol is to slip past: intruders that try to stay unseen.

An intruder needs to stand at a point of free ground for a dwell time D without being
seen, that is without the point being inside an observing drone's footprint with a clear
line of sight: the same camera and occlusion test as the metrics (`TickState.seen`). It is
caught if its point is seen at any tick of its dwell, or, when it walks there, if the
ground point nearest to it is seen at any tick of its walk.

Intruders are evaluated from the run's per-point visit history, not by flying again: a
`VisitRecorder` keeps every point's seen intervals while the mission flies. The first half
of the mission is the learning period (what a watcher on a roof learns), the second the
test period in which intruders act. Three strategies, weakest first:

* random: a uniformly random point (the sampled points are uniform over free ground) and a
  uniformly random start in the test period;
* informed: a point among the `informed_share` of points with the longest expected gap
  learned in the first half (unseen time per visit; a point never seen there ranks first),
  and a random start;
* timing: the informed intruder's point, started right after a drone leaves it (at a
  random end of a visit in the test period; at a random time if none ends there).

Walking (`walk_speed`): an intruder enters from the nearest map edge it reaches in a
straight line without crossing a building and walks to its point at that speed, arriving
when its dwell starts; points that no straight walk reaches (an enclosed courtyard, the
back of a block) are unreachable on foot and counted as such.

Reported per strategy and dwell: the capture probability with a 95 % Wilson interval over
`count` sampled intruders; per planner run: how predictable the revisits are (the mean
over points of the coefficient of variation of their gaps) and what the informed intruder
gains over the random one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import shapely

from urbansim.city import City
from urbansim.config import Config, param, require
from urbansim.errors import ConfigError
from urbansim.protocols import TickState

STRATEGIES = ("random", "informed", "timing")
WILSON_Z = 1.959964  # 95 %

MAX_DWELLS = 100  # dwell times one evaluation samples, each over every strategy

@dataclass(frozen=True)
class IntruderConfig(Config):
    """The intruders sampled against one run."""

    count: int = param(10000, low=1, high=1_000_000, doc="intruders sampled per strategy and dwell time")
    dwells: str = param("10,30,60", "s", doc="dwell times, comma separated, each > 0")
    strategies: str = param(",".join(STRATEGIES), doc=f"strategies, comma separated, from {', '.join(STRATEGIES)}")
    walk_speed: float | None = param(None, "m/s", low=0.0, low_open=True, high=20.0, optional=True, kind="float",
                                     doc="none: the intruder appears at its point; else it walks there at this speed")
    informed_share: float = param(0.05, low=0.0, low_open=True, high=1.0,
                                  doc="the informed intruder picks among this share of points with the longest gaps")
    seed: int = param(0, low=0, doc="seed of the sampled intruders")

    def check(self) -> None:
        self.dwell_seconds()
        self.strategy_names()

    def dwell_seconds(self) -> tuple[float, ...]:
        try:
            values = tuple(float(v) for v in self.dwells.split(",") if v.strip())
        except ValueError:
            raise ConfigError("intruder_dwells", f"must be numbers of seconds, comma separated, got "
                                                 f"{self.dwells!r}") from None
        require(bool(values) and all(math.isfinite(v) and v > 0 for v in values), "intruder_dwells",
                f"each dwell must be a finite number of seconds > 0, got {self.dwells!r}")
        require(len(values) <= MAX_DWELLS, "intruder_dwells",
                f"at most {MAX_DWELLS} dwell times (each costs a full sampling), got {len(values)}")
        return values

    def strategy_names(self) -> tuple[str, ...]:
        names = tuple(s.strip() for s in self.strategies.split(",") if s.strip())
        bad = [s for s in names if s not in STRATEGIES]
        require(bool(names) and not bad, "intruder_strategies",
                f"must name strategies from {', '.join(STRATEGIES)}, got {self.strategies!r}")
        return names


class VisitRecorder:
    """A `TickObserver` that keeps every ground point's seen intervals (memory grows with the
    number of visits, not with the mission's length)."""

    def __init__(self, n_points: int) -> None:
        self.n_points = int(n_points)
        self._prev = np.zeros(self.n_points, dtype=bool)
        self._ticks: list[np.ndarray] = []
        self._points: list[np.ndarray] = []
        self.ticks = 0

    def on_tick(self, state: TickState) -> None:
        self.update(state.ticks, np.zeros(self.n_points, dtype=bool) if state.seen is None else state.seen)

    def update(self, ticks: int, seen: np.ndarray) -> None:
        """Tick `ticks` (1, 2, ...) saw the points where `seen` (m,) is True."""
        changed = np.flatnonzero(seen != self._prev)
        if len(changed):
            self._ticks.append(np.full(len(changed), ticks, dtype=np.int64))
            self._points.append(changed.astype(np.int64))
            self._prev[changed] = seen[changed]
        self.ticks = int(ticks)

    def history(self) -> "VisitHistory":
        """Every point's visits as [start, end) tick intervals (ticks 1..T; open visits end at T + 1)."""
        ticks = np.concatenate(self._ticks) if self._ticks else np.zeros(0, dtype=np.int64)
        points = np.concatenate(self._points) if self._points else np.zeros(0, dtype=np.int64)
        order = np.lexsort((ticks, points))
        ticks, points = ticks[order], points[order]
        counts = np.bincount(points, minlength=self.n_points)
        # per point the changes alternate start, end, start, ...; an odd count has an open visit
        open_ = counts % 2 == 1
        n_visits = (counts + 1) // 2
        ptr = np.zeros(self.n_points + 1, dtype=np.int64)
        np.cumsum(n_visits, out=ptr[1:])
        starts = np.empty(ptr[-1], dtype=np.int64)
        ends = np.empty(ptr[-1], dtype=np.int64)
        first = np.zeros(self.n_points + 1, dtype=np.int64)
        np.cumsum(counts, out=first[1:])
        _split_changes(ticks, first, ptr, open_, self.ticks + 1, starts, ends)
        return VisitHistory(self.ticks, ptr, starts, ends)


@numba.njit(cache=True)
def _split_changes(ticks, first, ptr, open_, closing, starts, ends):  # pragma: no cover - jitted
    for j in range(ptr.shape[0] - 1):
        c = first[j]
        for v in range(ptr[j], ptr[j + 1]):
            starts[v] = ticks[c]
            ends[v] = ticks[c + 1] if c + 1 < first[j + 1] else closing
            c += 2


@dataclass(frozen=True)
class VisitHistory:
    """Seen intervals of every point: visits of point j are [starts[v], ends[v]) for v in
    ptr[j]..ptr[j + 1], in tick order; ticks run 1..`ticks`."""

    ticks: int
    ptr: np.ndarray
    starts: np.ndarray
    ends: np.ndarray

    @property
    def n_points(self) -> int:
        return len(self.ptr) - 1

    def seen_during(self, points: np.ndarray, first: np.ndarray, last: np.ndarray) -> np.ndarray:
        """(k,) bool: point `points[i]` seen at some tick of [first[i], last[i]]."""
        out = np.zeros(len(points), dtype=bool)
        _seen_during(self.ptr, self.starts, self.ends, np.asarray(points, dtype=np.int64),
                     np.asarray(first, dtype=np.int64), np.asarray(last, dtype=np.int64), out)
        return out

    def unseen_per_visit(self, first: int, last: int) -> np.ndarray:
        """(m,) ticks unseen in [first, last] per visit there: the expected gap a watcher learns
        (the whole span for a point not visited in it)."""
        out = np.zeros(self.n_points)
        _unseen_per_visit(self.ptr, self.starts, self.ends, first, last, out)
        return out

    def gap_cov(self) -> np.ndarray:
        """(m,) coefficient of variation of each point's revisit gaps (nan under two gaps)."""
        out = np.full(self.n_points, np.nan)
        _gap_cov(self.ptr, self.starts, self.ends, out)
        return out


@numba.njit(cache=True)
def _seen_during(ptr, starts, ends, points, first, last, out):  # pragma: no cover - jitted
    for i in range(points.shape[0]):
        j = points[i]
        lo = ptr[j]
        hi = ptr[j + 1]
        # the last visit starting at or before `last`
        while lo < hi:
            mid = (lo + hi) // 2
            if starts[mid] <= last[i]:
                lo = mid + 1
            else:
                hi = mid
        v = lo - 1
        out[i] = v >= ptr[j] and ends[v] > first[i]


@numba.njit(cache=True)
def _unseen_per_visit(ptr, starts, ends, first, last, out):  # pragma: no cover - jitted
    span = last - first + 1
    for j in range(ptr.shape[0] - 1):
        seen = 0
        visits = 0
        for v in range(ptr[j], ptr[j + 1]):
            a = max(starts[v], first)
            b = min(ends[v], last + 1)
            if b > a:
                seen += b - a
                visits += 1
        out[j] = (span - seen) / visits if visits else span


@numba.njit(cache=True)
def _gap_cov(ptr, starts, ends, out):  # pragma: no cover - jitted
    for j in range(ptr.shape[0] - 1):
        n = ptr[j + 1] - ptr[j] - 1
        if n < 2:
            continue
        s = 0.0
        s2 = 0.0
        for v in range(ptr[j], ptr[j + 1] - 1):
            g = starts[v + 1] - ends[v]
            s += g
            s2 += g * g
        mean = s / n
        var = max(s2 / n - mean * mean, 0.0)
        out[j] = math.sqrt(var) / mean if mean > 0 else 0.0


def wilson(caught: int, n: int, z: float = WILSON_Z) -> tuple[float, float]:
    """95 % Wilson score interval of a capture probability."""
    if n == 0:
        return (math.nan, math.nan)
    p = caught / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass(frozen=True)
class Walks:
    """How each point is reached on foot: walking distance (inf: unreachable) and entry point."""

    distance: np.ndarray   # (m,) m
    entry: np.ndarray      # (m, 2) m


def straight_walks(city: City, points: np.ndarray) -> Walks:
    """From the nearest map edge that a straight walk reaches without crossing a building."""
    l1, l2 = city.extent
    pts = np.asarray(points, dtype=float)
    candidates = np.stack([np.column_stack([np.zeros(len(pts)), pts[:, 1]]),
                           np.column_stack([np.full(len(pts), l1), pts[:, 1]]),
                           np.column_stack([pts[:, 0], np.zeros(len(pts))]),
                           np.column_stack([pts[:, 0], np.full(len(pts), l2)])], axis=1)  # (m, 4, 2)
    length = np.linalg.norm(candidates - pts[:, None, :], axis=2)
    if city.buildings:
        blocks = city.footprints
        shapely.prepare(blocks)
        lines = shapely.linestrings(np.stack([np.repeat(pts[:, None, :], 4, axis=1), candidates], axis=2)
                                    .reshape(-1, 2, 2))
        crosses = shapely.intersects(blocks, lines).reshape(len(pts), 4)
        length = np.where(crosses, np.inf, length)
    best = np.argmin(length, axis=1)
    return Walks(length[np.arange(len(pts)), best], candidates[np.arange(len(pts)), best])


@numba.njit(cache=True)
def _caught_walking(ptr, starts, ends, grid_points, entry, target, distance, speed, tick, arrive,
                    cell, origin, gx, gy, cell_start, order, out):  # pragma: no cover - jitted
    """OR into `out` whether the nearest sampled point to a walking intruder is seen at a tick
    of its walk (straight from `entry` to `target`, arriving at tick `arrive`)."""
    for i in range(target.shape[0]):
        if out[i]:
            continue
        steps = int(math.ceil(distance[i] / (speed * tick)))
        for k in range(steps):
            tk = arrive[i] - steps + k
            f = (k * speed * tick) / distance[i] if distance[i] > 0 else 1.0
            x = entry[i, 0] + f * (target[i, 0] - entry[i, 0])
            y = entry[i, 1] + f * (target[i, 1] - entry[i, 1])
            ix = min(max(int((x - origin[0]) / cell), 0), gx - 1)
            iy = min(max(int((y - origin[1]) / cell), 0), gy - 1)
            best = -1
            best_d = np.inf
            for jy in range(max(iy - 1, 0), min(iy + 2, gy)):
                for jx in range(max(ix - 1, 0), min(ix + 2, gx)):
                    c = jy * gx + jx
                    for s in range(cell_start[c], cell_start[c + 1]):
                        p = order[s]
                        d = (grid_points[p, 0] - x) ** 2 + (grid_points[p, 1] - y) ** 2
                        if d < best_d:
                            best_d = d
                            best = p
            if best < 0:
                continue
            lo = ptr[best]
            hi = ptr[best + 1]
            while lo < hi:
                mid = (lo + hi) // 2
                if starts[mid] <= tk:
                    lo = mid + 1
                else:
                    hi = mid
            v = lo - 1
            if v >= ptr[best] and ends[v] > tk:
                out[i] = True
                break


def evaluate(history: VisitHistory, points: np.ndarray, tick: float, config: IntruderConfig,
             city: City | None = None) -> dict[str, Any]:
    """Capture probabilities of every strategy and dwell against one run's visit history."""
    config.validate()
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, 0x1D7]))
    T = history.ticks
    half = T // 2
    test_first, test_last = half + 1, T
    learned = history.unseen_per_visit(1, half)
    m = history.n_points
    top = max(1, int(round(config.informed_share * m)))
    informed_points = np.argsort(-learned, kind="stable")[:top]
    walks = straight_walks(city, points) if config.walk_speed is not None and city is not None else None
    grid = _grid(points, 2.0) if walks is not None else None
    results: dict[str, Any] = {}
    for dwell in config.dwell_seconds():
        d = max(1, int(round(dwell / tick)))
        row: dict[str, Any] = {}
        for strategy in config.strategy_names():
            pool = np.arange(m) if strategy == "random" else informed_points
            chosen = pool[rng.integers(0, len(pool), config.count)]
            walk_ticks = np.zeros(config.count, dtype=np.int64)
            reachable = np.ones(config.count, dtype=bool)
            if walks is not None:
                dist = walks.distance[chosen]
                reachable = np.isfinite(dist)
                walk_ticks = np.where(reachable, np.ceil(np.where(reachable, dist, 0.0) /
                                                          (config.walk_speed * tick)), 0).astype(np.int64)
            earliest = test_first + walk_ticks
            latest = np.full(config.count, test_last - d + 1, dtype=np.int64)
            feasible = reachable & (earliest <= latest)
            start = earliest + np.floor(rng.random(config.count) * np.maximum(latest - earliest + 1, 1)).astype(np.int64)
            if strategy == "timing":
                start = _after_departures(history, chosen, earliest, latest, start, rng)
            caught = np.zeros(config.count, dtype=bool)
            if feasible.any():
                idx = np.flatnonzero(feasible)
                caught[idx] = history.seen_during(chosen[idx], start[idx], start[idx] + d - 1)
                if walks is not None:
                    sub = np.zeros(len(idx), dtype=bool) | caught[idx]
                    _caught_walking(history.ptr, history.starts, history.ends, grid[0], walks.entry[chosen[idx]],
                                    np.ascontiguousarray(points[chosen[idx]]), walks.distance[chosen[idx]],
                                    float(config.walk_speed), float(tick), start[idx], *grid[1:], sub)
                    caught[idx] = sub
            n = int(feasible.sum())
            k = int(caught[feasible].sum())
            lo, hi = wilson(k, n)
            row[strategy] = {"capture_probability": k / n if n else None, "ci95": [lo, hi], "intruders": n,
                             "unreachable": int(config.count - n)}
        results[f"{dwell:g}"] = row
    cov = history.gap_cov()
    out: dict[str, Any] = {
        "dwell_s": list(config.dwell_seconds()), "learning_ticks": half, "test_ticks": T - half,
        "capture": results,
        "gap_cov_mean": float(np.nanmean(cov)) if np.isfinite(cov).any() else None,
        "points_with_gaps": int(np.isfinite(cov).sum()),
    }
    if "random" in config.strategy_names() and "informed" in config.strategy_names():
        out["informed_gain"] = {key: _gain(row) for key, row in results.items()}
    return out


def _gain(row: dict[str, Any]) -> float | None:
    """How much less often the informed intruder is caught than the random one."""
    r, i = row["random"]["capture_probability"], row["informed"]["capture_probability"]
    return None if r is None or i is None else r - i


def _after_departures(history: VisitHistory, chosen: np.ndarray, earliest: np.ndarray, latest: np.ndarray,
                      fallback: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Start right after a visit of the chosen point ends, at a random such moment in the window."""
    out = fallback.copy()
    _departures(history.ptr, history.ends, chosen, earliest, latest, rng.random(len(chosen)), out)
    return out


@numba.njit(cache=True)
def _departures(ptr, ends, chosen, earliest, latest, draws, out):  # pragma: no cover - jitted
    for i in range(chosen.shape[0]):
        j = chosen[i]
        count = 0
        for v in range(ptr[j], ptr[j + 1]):
            if earliest[i] <= ends[v] <= latest[i]:
                count += 1
        if count == 0:
            continue
        pick = int(draws[i] * count)
        for v in range(ptr[j], ptr[j + 1]):
            if earliest[i] <= ends[v] <= latest[i]:
                if pick == 0:
                    out[i] = ends[v]
                    break
                pick -= 1


def _grid(points: np.ndarray, cell: float) -> tuple[np.ndarray, float, np.ndarray, int, int, np.ndarray, np.ndarray]:
    pts = np.ascontiguousarray(points, dtype=float)
    origin = pts.min(axis=0)
    gx = int((pts[:, 0].max() - origin[0]) // cell) + 1
    gy = int((pts[:, 1].max() - origin[1]) // cell) + 1
    ix = ((pts[:, 0] - origin[0]) // cell).astype(np.int64)
    iy = ((pts[:, 1] - origin[1]) // cell).astype(np.int64)
    key = iy * gx + ix
    order = np.argsort(key, kind="stable").astype(np.int64)
    start = np.zeros(gx * gy + 1, dtype=np.int64)
    np.cumsum(np.bincount(key, minlength=gx * gy), out=start[1:])
    return pts, float(cell), origin, gx, gy, start, order


def summary_lines(intruders: dict[str, Any]) -> list[str]:
    """A few lines for the run summary: capture probability per strategy at each dwell."""
    lines = ["intruders caught (share of sampled intruders, 95 % interval), in the second half:"]
    for dwell, row in intruders["capture"].items():
        cells = []
        for strategy, r in row.items():
            p = r["capture_probability"]
            cells.append(f"{strategy} -" if p is None else
                         f"{strategy} {p:.2f} [{r['ci95'][0]:.2f}, {r['ci95'][1]:.2f}]")
        lines.append(f"  dwell {dwell} s: " + ", ".join(cells))
    cov = intruders.get("gap_cov_mean")
    if cov is not None:
        lines.append(f"  revisit gaps' coefficient of variation (mean over points): {cov:.2f}")
    return lines


def flat_columns(intruders: dict[str, Any]) -> dict[str, float | None]:
    """One scalar per strategy and dwell (capture_STRATEGY_DWELLs), for the sweep tables."""
    out: dict[str, float | None] = {}
    for dwell, row in intruders["capture"].items():
        for strategy, r in row.items():
            out[f"capture_{strategy}_{dwell}s"] = r["capture_probability"]
    out["gap_cov_mean"] = intruders.get("gap_cov_mean")
    return out
