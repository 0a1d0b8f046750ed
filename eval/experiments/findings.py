"""The paper's eight findings (docs/paper.md), each tested on a sweep's tables by code.

Every finding becomes a set of paired comparisons between cells (a cell: one city, planner,
team size and axis value, its metric the mean over its trials). Only cells with runs take
part; a comparison whose cells are not all present is left out and counted as such. The
verdict is the share of comparisons that agree with the paper's claim:

    >= 3/4  holds       <= 1/4  does not hold       otherwise  mixed
    no comparison possible: "not tested"

Thresholds and the planner groups are fixed here, before any data is seen; nothing is
tuned to make a finding hold.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence

import numpy as np

HOLDS, FAILS, MIXED, UNTESTED = "holds", "does not hold", "mixed", "not tested"
HOLD_SHARE = 0.75
FAIL_SHARE = 0.25
AWARE = ("biased-ergodic", "avoiding-ergodic")     # account for the buildings
BLIND = ("ergodic", "lawnmower")                   # fly the whole rectangle, over whatever stands
ERGODIC = ("ergodic", "biased-ergodic", "avoiding-ergodic")
STATIC = ("voronoi", "rectangular")
LINEAR_R2 = 0.95          # "about linear": a straight line explains this much of the variance
STATIC_REVISIT_MAX = 1.0  # s; "revisit time 0" allows at most this paper-mean revisit time
SATURATION = 0.9          # coverage over time is tested up to this share of its final value
TEAM_FOR_TIME = 10        # the paper's over-time figures fly 10 drones
SMALL_TEAM = 15           # finding 8's "n <= 15"


def verdict_of(support: int, tested: int) -> str:
    if tested == 0:
        return UNTESTED
    share = support / tested
    if share >= HOLD_SHARE:
        return HOLDS
    if share <= FAIL_SHARE:
        return FAILS
    return MIXED


@dataclass
class Finding:
    number: int
    claim: str
    comparison: str
    measured: str = ""
    verdict: str = UNTESTED
    support: int = 0
    tested: int = 0
    missing: int = 0                       # comparisons left out: a cell had no runs
    observing: str = ""                    # share of drone time observing, planners x cities involved
    reason: str = ""                       # what the data shows behind a verdict other than "holds"
    details: list[str] = field(default_factory=list)
    metric: str = ""                       # the one number behind the verdict, in words
    value: float | None = None             # that number (None: no comparison had runs)

    def tally(self, agrees: bool | None, detail: str | None = None) -> None:
        """One comparison: True/False, or None when a cell has no runs."""
        if agrees is None:
            self.missing += 1
            return
        self.tested += 1
        self.support += int(bool(agrees))
        if detail is not None:
            self.details.append(detail)

    def close(self, measured: str) -> "Finding":
        self.verdict = verdict_of(self.support, self.tested)
        share = f"{self.support} of {self.tested} comparisons agree" if self.tested else "no comparison had runs"
        self.measured = f"{share}" + (f" ({self.missing} left out: no runs)" if self.missing else "") + \
            (f"; {measured}" if measured and self.tested else "")
        return self


def city_class(city: str) -> tuple[str | None, str | None]:
    """(height, density) of a preset name like 'tall-dense'; (None, None) for other cities."""
    parts = city.split("-")
    height = parts[0] if parts[0] in ("tall", "short", "mixed") else None
    density = parts[1] if len(parts) > 1 and parts[1] in ("dense", "sparse", "mixed") else None
    return height, density


class Cells:
    """Trial means of the final-metric table, by (city, planner, agents, axis value)."""

    def __init__(self, rows: Sequence[dict[str, Any]], axis: str | None = None) -> None:
        self.axis = axis
        groups: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
        for row in rows:
            groups[(row["city"], row["planner"], int(row["agents"]), row.get(axis) if axis else None)].append(row)
        self.groups = dict(groups)
        self.cities = list(dict.fromkeys(k[0] for k in groups))
        self.planners = list(dict.fromkeys(k[1] for k in groups))
        self.teams = sorted({k[2] for k in groups})
        self.axis_values = list(dict.fromkeys(k[3] for k in groups))

    def mean(self, metric: str, city: str, planner: str, n: int, axis_value: Any = None) -> float | None:
        rows = self.groups.get((city, planner, n, axis_value))
        if not rows:
            return None
        vals = [float(r[metric]) for r in rows if r.get(metric) is not None and math.isfinite(float(r[metric]))]
        return float(np.mean(vals)) if vals else None

    def group_mean(self, metric: str, city: str, planners: Iterable[str], n: int, axis_value: Any = None) -> float | None:
        """Mean over the planners' cell means; None unless every planner has runs."""
        vals = [self.mean(metric, city, p, n, axis_value) for p in planners]
        return None if any(v is None for v in vals) else float(np.mean(vals))

    def conditions(self, cities: Iterable[str] | None = None) -> list[tuple[str, int, Any]]:
        wanted = self.cities if cities is None else [c for c in cities if c in self.cities]
        return [(c, n, a) for c in wanted for n in self.teams for a in self.axis_values]

    def share(self, metric: str, city: str, planner: str) -> float | None:
        vals = [float(r[metric]) for (c, p, _, _), rows in self.groups.items() if c == city and p == planner
                for r in rows if r.get(metric) is not None]
        return float(np.mean(vals)) if vals else None


def _cities_of(cells: Cells, height: str | None = None, density: str | None = None) -> list[str]:
    return [c for c in cells.cities if (height is None or city_class(c)[0] == height)
            and (density is None or city_class(c)[1] == density)]


def observing_line(cells: Cells, planners: Iterable[str], cities: Iterable[str]) -> str:
    """'tall-dense: ergodic 41% (above band 22%), ...': how much of the drones' time counted."""
    parts = []
    for city in cities:
        entries = []
        for p in planners:
            obs = cells.share("observing_share", city, p)
            above = cells.share("above_band_share", city, p)
            if obs is not None:
                entries.append(f"{p} {100 * obs:.0f}%" + (f" (above band {100 * above:.0f}%)" if above else ""))
        if entries:
            parts.append(f"{city}: " + ", ".join(entries))
    return "; ".join(parts) if parts else "no runs"


def contrast(cells: Cells, sides: dict[str, Sequence[str]], cities: Iterable[str]) -> str:
    """Mean share of drone time observing and above the band per side of a comparison: when
    one side's drones barely observe, the comparison is decided by flying, not by the method."""
    cities = list(cities)
    parts = []
    for label, planners in sides.items():
        obs = [cells.share("observing_share", c, p) for c in cities for p in planners]
        above = [cells.share("above_band_share", c, p) for c in cities for p in planners]
        obs = [x for x in obs if x is not None]
        above = [x for x in above if x is not None]
        if obs:
            parts.append(f"{label} drones observe {100 * float(np.mean(obs)):.0f}% of their time"
                         + (f" and spend {100 * float(np.mean(above)):.0f}% above the sensing band" if above else ""))
    return "; ".join(parts)


def _explain(f: Finding, cells: Cells, sides: dict[str, Sequence[str]], cities: Iterable[str]) -> None:
    if f.verdict in (FAILS, MIXED):
        f.reason = contrast(cells, sides, cities)


def _fmt(v: float | None, digits: int = 1) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _slope_r2(x: Sequence[float], y: Sequence[float]) -> tuple[float, float]:
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    slope, intercept = np.polyfit(x, y, 1)
    residual = y - (slope * x + intercept)
    total = float(((y - y.mean()) ** 2).sum())
    # a flat series has nothing for a line to explain: no evidence of linear growth
    r2 = 1.0 - float((residual ** 2).sum()) / total if total > 1e-9 * max(1.0, float((y ** 2).sum())) else 0.0
    return float(slope), r2


def _value(f: Finding, metric: str, value: float | None) -> None:
    f.metric, f.value = metric, value


# -- the eight findings --------------------------------------------------------------------
def finding_1(cells: Cells) -> Finding:
    f = Finding(1, "With tall buildings, planners that account for obstacles beat those that do not.",
                f"final coverage (%), mean of {', '.join(AWARE)} against mean of {', '.join(BLIND)}, "
                "in every tall city and team size")
    cities = _cities_of(cells, height="tall")
    gaps = []
    for city, n, a in cells.conditions(cities):
        aware = cells.group_mean("coverage_percent", city, AWARE, n, a)
        blind = cells.group_mean("coverage_percent", city, BLIND, n, a)
        if aware is None or blind is None:
            f.tally(None)
            continue
        gaps.append(aware - blind)
        f.tally(aware > blind, f"{city} n={n}: aware {aware:.1f}% vs blind {blind:.1f}%")
    f.observing = observing_line(cells, AWARE + BLIND, cities)
    _value(f, "final coverage, obstacle-aware minus blind (points, mean)", float(np.mean(gaps)) if gaps else None)
    f.close(f"mean gap aware - blind {_fmt(float(np.mean(gaps)) if gaps else None)} points")
    _explain(f, cells, {"obstacle-aware": AWARE, "obstacle-blind": BLIND}, cities)
    return f


def finding_2(cells: Cells) -> Finding:
    f = Finding(2, "With short buildings, biasing toward free space (flying over when needed) beats "
                   "explicit obstacle avoidance.",
                "final coverage (%), biased-ergodic against avoiding-ergodic, in every short city and team size")
    cities = _cities_of(cells, height="short")
    gaps = []
    for city, n, a in cells.conditions(cities):
        b = cells.mean("coverage_percent", city, "biased-ergodic", n, a)
        o = cells.mean("coverage_percent", city, "avoiding-ergodic", n, a)
        if b is None or o is None:
            f.tally(None)
            continue
        gaps.append(b - o)
        f.tally(b > o, f"{city} n={n}: biased {b:.1f}% vs avoiding {o:.1f}%")
    f.observing = observing_line(cells, ("biased-ergodic", "avoiding-ergodic"), cities)
    _value(f, "final coverage, biased minus avoiding (points, mean)", float(np.mean(gaps)) if gaps else None)
    f.close(f"mean gap biased - avoiding {_fmt(float(np.mean(gaps)) if gaps else None)} points")
    _explain(f, cells, {"biased-ergodic": ("biased-ergodic",), "avoiding-ergodic": ("avoiding-ergodic",)}, cities)
    return f


def _spread(cells: Cells, city: str, n: int, a: Any) -> float | None:
    vals = [cells.mean("coverage_percent", city, p, n, a) for p in cells.planners]
    vals = [v for v in vals if v is not None]
    return max(vals) - min(vals) if len(vals) >= 2 else None


def finding_3(cells: Cells) -> Finding:
    f = Finding(3, "Height effects grow with team size; higher density widens the gaps between methods.",
                "(a) per tall city: the slope over n of the final-coverage gap (obstacle-aware minus "
                "blind, as in finding 1) is positive; (b) per height class: the spread of final coverage "
                "across planners (best minus worst, mean over n) is wider in the dense city than the sparse one")
    notes = []
    slopes = []
    for city in _cities_of(cells, height="tall"):
        for a in cells.axis_values:
            pts = [(n, cells.group_mean("coverage_percent", city, AWARE, n, a),
                    cells.group_mean("coverage_percent", city, BLIND, n, a)) for n in cells.teams]
            pts = [(n, x - y) for n, x, y in pts if x is not None and y is not None]
            if len(pts) < 3:
                f.tally(None)
                continue
            slope, _ = _slope_r2([p[0] for p in pts], [p[1] for p in pts])
            slopes.append(slope)
            notes.append(f"{city} gap slope {slope:+.2f} points per drone")
            f.tally(slope > 0, notes[-1])
    for height in ("tall", "short"):
        dense, sparse = _cities_of(cells, height, "dense"), _cities_of(cells, height, "sparse")
        if not dense or not sparse:
            f.tally(None)
            continue
        for a in cells.axis_values:
            sd = [_spread(cells, dense[0], n, a) for n in cells.teams]
            ss = [_spread(cells, sparse[0], n, a) for n in cells.teams]
            pairs = [(x, y) for x, y in zip(sd, ss) if x is not None and y is not None]
            if not pairs:
                f.tally(None)
                continue
            d, s = float(np.mean([p[0] for p in pairs])), float(np.mean([p[1] for p in pairs]))
            notes.append(f"{height}: spread dense {d:.1f} vs sparse {s:.1f} points")
            f.tally(d > s, notes[-1])
    f.observing = observing_line(cells, cells.planners, _cities_of(cells, height="tall"))
    _value(f, "slope over n of the aware minus blind gap (points per drone, mean over tall cities)",
           float(np.mean(slopes)) if slopes else None)
    return f.close("; ".join(notes))


def finding_4(cells: Cells) -> Finding:
    f = Finding(4, "Ergodic methods revisit a point less often than Lawnmower.",
                "final visits per point, each ergodic planner against lawnmower, in every city and team size")
    ratios = []
    for city, n, a in cells.conditions():
        lawn = cells.mean("visits_mean", city, "lawnmower", n, a)
        for p in ERGODIC:
            v = cells.mean("visits_mean", city, p, n, a)
            if lawn is None or v is None:
                f.tally(None)
                continue
            if lawn > 0:
                ratios.append(v / lawn)
            f.tally(v < lawn)
    f.observing = observing_line(cells, ERGODIC + ("lawnmower",), cells.cities)
    _value(f, "visits per point, ergodic / lawnmower (median)", float(np.median(ratios)) if ratios else None)
    f.close(f"ergodic visits / lawnmower visits, median {_fmt(float(np.median(ratios)) if ratios else None, 2)}")
    _explain(f, cells, {"ergodic-family": ERGODIC, "lawnmower": ("lawnmower",)}, cells.cities)
    return f


def finding_5(cells: Cells) -> Finding:
    f = Finding(5, "Revisit time: Obstacle Avoiding < Biased < plain Ergodic.",
                "final paper-mean revisit time (s), the order avoiding-ergodic < biased-ergodic < ergodic "
                "in every city and team size (both inequalities)")
    real_agree = real_tested = 0
    for city, n, a in cells.conditions():
        vals = [cells.mean("revisit_time_mean_paper", city, p, n, a)
                for p in ("avoiding-ergodic", "biased-ergodic", "ergodic")]
        if any(v is None for v in vals):
            f.tally(None)
            continue
        f.tally(vals[0] < vals[1] < vals[2], f"{city} n={n}: " + " / ".join(f"{v:.1f}" for v in vals))
        real = [cells.mean("revisit_time_mean", city, p, n, a) for p in ("avoiding-ergodic", "biased-ergodic", "ergodic")]
        if all(v is not None for v in real):
            real_tested += 1
            real_agree += int(real[0] < real[1] < real[2])
    f.observing = observing_line(cells, ERGODIC, cells.cities)
    _value(f, "share of cells in the order avoiding < biased < ergodic (revisit s)",
           f.support / f.tested if f.tested else None)
    f.close(f"on the mean of real gaps instead: {real_agree} of {real_tested} agree")
    _explain(f, cells, {p: (p,) for p in ("avoiding-ergodic", "biased-ergodic", "ergodic")}, cells.cities)
    return f


def finding_6(cells: Cells, overtime: Sequence[dict[str, Any]]) -> Finding:
    f = Finding(6, "Voronoi and Rectangular coverage grows about linearly with n; Lawnmower and Ergodic "
                   "coverage grows about linearly with time until it saturates.",
                f"(a) per city, voronoi and rectangular: a line fits final coverage against n with "
                f"R^2 >= {LINEAR_R2} and positive slope; (b) per city, lawnmower and ergodic at n = "
                f"{TEAM_FOR_TIME} (or the nearest team flown): a line fits coverage against time, up to "
                f"{SATURATION:.0%} of its final value, with R^2 >= {LINEAR_R2}")
    notes = []
    for city in cells.cities:
        for p in STATIC:
            for a in cells.axis_values:
                pts = [(n, cells.mean("coverage_percent", city, p, n, a)) for n in cells.teams]
                pts = [q for q in pts if q[1] is not None]
                if len(pts) < 3:
                    f.tally(None)
                    continue
                slope, r2 = _slope_r2([q[0] for q in pts], [q[1] for q in pts])
                notes.append(f"{city} {p} vs n: R^2 {r2:.2f}")
                f.tally(slope > 0 and r2 >= LINEAR_R2, notes[-1])
    axis = cells.axis
    for city in cells.cities:
        for p in ("lawnmower", "ergodic"):
            for a in cells.axis_values:
                series = [r for r in overtime if r["city"] == city and r["planner"] == p
                          and (axis is None or r.get(axis) == a)]
                teams = sorted({int(r["agents"]) for r in series})
                if not teams:
                    f.tally(None)
                    continue
                n = min(teams, key=lambda t: (abs(t - TEAM_FOR_TIME), t))
                rows = sorted((r for r in series if int(r["agents"]) == n), key=lambda r: r["ticks"])
                t = [float(r["ticks"]) for r in rows]
                c = [float(r["coverage_percent"]) for r in rows]
                if len(t) < 3 or c[-1] <= 0:
                    f.tally(None)
                    continue
                stop = next(i for i, v in enumerate(c) if v >= SATURATION * c[-1]) + 1
                if stop < 5:  # flat from the start: no growth phase for a line to fit
                    notes.append(f"{city} {p} n={n}: no growth after tick {int(t[stop - 1])} "
                                 f"(final {c[-1]:.1f}%)")
                    f.tally(False, notes[-1])
                    continue
                _, r2 = _slope_r2(t[:stop], c[:stop])
                notes.append(f"{city} {p} n={n} vs time: R^2 {r2:.2f}")
                f.tally(r2 >= LINEAR_R2, notes[-1])
    f.observing = observing_line(cells, STATIC + ("lawnmower", "ergodic"), cells.cities)
    r2s = [float(x.rsplit(" ", 1)[1]) for x in notes if "R^2" in x]
    _value(f, "lowest R^2 of the line fits", min(r2s) if r2s else None)
    return f.close(f"R^2 from {_fmt(min(r2s) if r2s else None, 2)} to {_fmt(max(r2s) if r2s else None, 2)}")


def finding_7(cells: Cells) -> Finding:
    f = Finding(7, "Voronoi and Rectangular revisit time is 0 for the points they see.",
                f"final paper-mean revisit time of voronoi and rectangular, every city and team size: "
                f"at most {STATIC_REVISIT_MAX:g} s counts as 0 (hover jitter at a footprint's rim)")
    worst = 0.0
    revisited = []
    for city, n, a in cells.conditions():
        for p in STATIC:
            v = cells.mean("revisit_time_mean_paper", city, p, n, a)
            if v is None:
                f.tally(None)
                continue
            worst = max(worst, v)
            rows = cells.groups[(city, p, n, a)]
            for r in rows:
                if r.get("points_covered"):
                    revisited.append(float(r["points_revisited"]) / float(r["points_covered"]))
            f.tally(v <= STATIC_REVISIT_MAX)
    f.observing = observing_line(cells, STATIC, cells.cities)
    share = f"{100 * float(np.mean(revisited)):.1f}%" if revisited else "-"
    _value(f, "largest cell mean revisit time of voronoi and rectangular (s)", worst if f.tested else None)
    return f.close(f"largest cell mean {worst:.2f} s; seen points ever revisited: {share} on average")


def finding_8(cells: Cells) -> Finding:
    f = Finding(8, "Rectangular sometimes beats Voronoi on time spent, mostly for n <= 15.",
                f"final time in view per point (s), rectangular against voronoi, every city and team size; "
                f"holds if rectangular wins somewhere and most of its wins are at n <= {SMALL_TEAM}")
    wins_small = wins_large = small = large = 0
    for city, n, a in cells.conditions():
        r = cells.mean("time_spent_mean", city, "rectangular", n, a)
        v = cells.mean("time_spent_mean", city, "voronoi", n, a)
        if r is None or v is None:
            f.missing += 1
            continue
        if n <= SMALL_TEAM:
            small += 1
            wins_small += int(r > v)
        else:
            large += 1
            wins_large += int(r > v)
    wins = wins_small + wins_large
    f.tested = small + large
    _value(f, f"rectangular's wins at n <= {SMALL_TEAM} minus those at n > {SMALL_TEAM} (cells)",
           float(wins_small - wins_large) if f.tested else None)
    f.observing = observing_line(cells, STATIC, cells.cities)
    f.support = wins
    f.measured = (f"rectangular wins {wins_small} of {small} cells with n <= {SMALL_TEAM} and "
                  f"{wins_large} of {large} with n > {SMALL_TEAM}"
                  + (f" ({f.missing} left out: no runs)" if f.missing else ""))
    # this claim is about where the wins fall, not about a share of comparisons
    if f.tested == 0:
        f.verdict = UNTESTED
    elif wins == 0:
        f.verdict = FAILS
    elif wins_small > wins_large:
        f.verdict = HOLDS
    else:
        f.verdict = MIXED
    return f


def evaluate(runs: Sequence[dict[str, Any]], overtime: Sequence[dict[str, Any]],
             axis: str | None = None) -> list[Finding]:
    """All eight findings on a gathered runs table and over-time table."""
    cells = Cells(runs, axis)
    steps: list[Callable[[], Finding]] = [
        lambda: finding_1(cells), lambda: finding_2(cells), lambda: finding_3(cells),
        lambda: finding_4(cells), lambda: finding_5(cells), lambda: finding_6(cells, overtime),
        lambda: finding_7(cells), lambda: finding_8(cells)]
    return [step() for step in steps]


# -- one assumption at a time ([[axes]]) ---------------------------------------------------
ROBUST, FLIPS, SHIFTS = "robust", "flips", "shifts"


@dataclass
class AxisPoint:
    """The eight findings on the runs of one axis value, every other axis at its baseline."""

    field: str
    value: Any
    baseline: bool                         # the value is the axis's baseline
    runs: int
    findings: list[Finding]


@dataclass
class Robustness:
    """How one finding's verdict fares across every axis value."""

    number: int
    claim: str
    baseline_verdict: str
    status: str                            # robust, flips (holds <-> does not), shifts, not tested
    changes: list[tuple[str, Any, str]]    # (axis field, value, verdict) that differ from the baseline
    untested: list[tuple[str, Any]]        # axis values with no comparison
    hinges: list[str]                      # axis fields the verdict changes along
    statement: str


def axes_of(info_axes: Sequence[Any]) -> list[tuple[str, list[Any]]]:
    """(field, values) per axis, values[0] the baseline, from sweep.json's or gather.json's
    `axes` ({field, values, baseline} tables) or from (field, values) pairs."""
    out = []
    for a in info_axes:
        field_, values = (a["field"], list(a["values"])) if isinstance(a, dict) else (a[0], list(a[1]))
        out.append((field_, values))
    return out


def same_value(a: Any, b: Any) -> bool:
    """Axis values compare by value, with a table's 4 equal to a file's 4.0."""
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return math.isclose(float(a), float(b), rel_tol=1e-12, abs_tol=1e-12)
    return a == b


def axis_rows(rows: Sequence[dict[str, Any]], axes: Sequence[tuple[str, Sequence[Any]]], field_: str,
              value: Any) -> list[dict[str, Any]]:
    """The rows with `field_` at `value` and every other axis at its baseline."""
    wanted = [(f, value if f == field_ else values[0]) for f, values in axes]
    return [r for r in rows if all(same_value(r.get(f), v) for f, v in wanted)]


POINT = "axis_point"   # the column `with_points` adds: "baseline" or "FIELD = VALUE"


def with_points(rows: Sequence[dict[str, Any]], axes: Sequence[Any]) -> list[dict[str, Any]]:
    """Copies of the rows with a POINT column naming the one axis value each run varies
    ("baseline" for the run with every axis at its baseline), so that tables and figures
    made for a single axis can show one-at-a-time runs."""
    axes = axes_of(axes)
    out = []
    for r in rows:
        moved = [(f, r.get(f)) for f, values in axes if not same_value(r.get(f), values[0])]
        out.append({**r, POINT: "baseline" if not moved else "; ".join(_label(f, v) for f, v in moved)})
    return out


def sensitivity(runs: Sequence[dict[str, Any]], overtime: Sequence[dict[str, Any]],
                axes: Sequence[Any]) -> list[AxisPoint]:
    """The findings at every value of every axis (one axis at a time): a point per value."""
    axes = axes_of(axes)
    points = []
    for field_, values in axes:
        for value in values:
            sub = axis_rows(runs, axes, field_, value)
            points.append(AxisPoint(field_, value, same_value(value, values[0]), len(sub),
                                    evaluate(sub, axis_rows(overtime, axes, field_, value))))
    return points


def _holds(verdict: str) -> bool:
    return verdict == HOLDS


def _label(field_: str, value: Any) -> str:
    return f"{field_} = {value:g}" if isinstance(value, float) else f"{field_} = {value}"


def _join(items: Sequence[str]) -> str:
    items = list(items)
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def robustness(points: Sequence[AxisPoint]) -> list[Robustness]:
    """Per finding: robust (the same verdict at every axis value tested), flips (it holds at
    some values and not at others), shifts (it never holds, but moves between mixed and does
    not hold), or not tested (at the baseline); and the axes it hinges on."""
    if not points:
        return []
    base = next(p for p in points if p.baseline)
    out = []
    for k, f0 in enumerate(base.findings):
        verdict = f0.verdict
        others = [p for p in points if not p.baseline]
        untested = [(p.field, p.value) for p in others if p.findings[k].verdict == UNTESTED]
        changes = [(p.field, p.value, p.findings[k].verdict) for p in others
                   if p.findings[k].verdict not in (UNTESTED, verdict)]
        tested = len(others) - len(untested)
        if verdict == UNTESTED:
            status, hinges = UNTESTED, []
            statement = (f"Finding {f0.number} could not be tested at the baseline"
                         + (", so no axis can move it." if not changes else
                            "; elsewhere: " + "; ".join(f"{v} at {_label(a, x)}" for a, x, v in changes) + "."))
        elif not changes and tested == 0:
            status, hinges = UNTESTED, []
            statement = f"Finding {f0.number} {verdict} at the baseline; no other axis value could test it."
            untested = []
        elif not changes:
            status, hinges = ROBUST, []
            axes_seen = list(dict.fromkeys(p.field for p in others if p.findings[k].verdict != UNTESTED))
            statement = (f"Finding {f0.number} {verdict} at the baseline and at every other value tested, "
                         f"along {_join(axes_seen)}: robust.")
        else:
            flipped = [c for c in changes if _holds(c[2]) != _holds(verdict)]
            status = FLIPS if flipped else SHIFTS
            hinges = list(dict.fromkeys(a for a, _, _ in (flipped or changes)))
            moves = "; ".join(f"{v} at {_label(a, x)}" for a, x, v in changes)
            statement = (f"Finding {f0.number} {verdict} at the baseline but {moves}: "
                         + (f"it hinges on {_join(hinges)}." if status == FLIPS else
                            f"it never holds, and its verdict moves with {_join(hinges)}."))
        if untested and verdict != UNTESTED:
            statement += f" Not tested at {_join([_label(a, x) for a, x in untested])}."
        out.append(Robustness(f0.number, f0.claim, verdict, status, changes, untested, hinges, statement))
    return out
