"""REPORT.md of a sweep: the cities beside the paper's Table III, final metrics, and the verdicts."""

from __future__ import annotations

import math
import platform
from collections import defaultdict
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from eval.experiments import adversarial
from eval.experiments.findings import (POINT, TEAM_FOR_TIME, AxisPoint, Cells, Finding, Robustness, axes_of,
                                       axis_rows, evaluate, robustness, sensitivity, with_points)
from urbansim.atomic import write_atomic

REPORT_FILE = "REPORT.md"
# the paper's Table III: footprint L1 x L2 (m), tallest (m), buildings; None where it gives none
PAPER_TABLE_III = {
    "tall-dense": ("tall", "high", 50.96, 39.33, 29.50, 27),
    "tall-sparse": ("tall", "low", 56.25, 53.03, 14.25, 16),
    "short-dense": ("short", "high", 64.26, 53.80, 12.50, 79),
    "short-sparse": ("short", "low", 96.67, 62.92, 7.20, 23),
    "mixed": ("mixed", "mixed", 147.0, 59.0, None, None),
}
FINAL_COLUMNS = (
    ("coverage_percent", "coverage %", 1.0, 1),
    ("visits_mean", "visits", 1.0, 2),
    ("revisit_time_mean_paper", "revisit s (paper)", 1.0, 1),
    ("revisit_time_mean", "revisit s (real gaps)", 1.0, 1),
    ("time_spent_mean", "time spent s", 1.0, 1),
    ("observing_share", "observing %", 100.0, 0),
    ("above_band_share", "above band %", 100.0, 0),
    ("building_contacts", "building contacts", 1.0, 1),
)


def _num(v: Any) -> float | None:
    if v is None:
        return None
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _mean_sd(rows: Sequence[dict[str, Any]], metric: str, scale: float, digits: int) -> str:
    vals = [x for x in (_num(r.get(metric)) for r in rows) if x is not None]
    if not vals:
        return "-"
    m, s = scale * float(np.mean(vals)), scale * float(np.std(vals))
    return f"{m:.{digits}f} ± {s:.{digits}f}" if len(vals) > 1 else f"{m:.{digits}f}"


def cities_table(runs: Sequence[dict[str, Any]]) -> list[str]:
    from eval.mission import load_city

    lines = ["| city | extent (m) | buildings | tallest (m) | free area (m², % of map) | "
             "paper: footprint (m) | paper: tallest (m) | paper: buildings |",
             "|---|---|---|---|---|---|---|---|"]
    seen: dict[str, None] = {}
    for r in runs:
        if r["city"] in seen:
            continue
        seen[r["city"]] = None
        try:
            city = load_city(str(r.get("city_file") or r["city"]), int(r.get("city_seed") or 0))
        except Exception as exc:  # noqa: BLE001 - a moved city file should not stop the report
            lines.append(f"| {r['city']} | (cannot load: {exc}) | | | | | | |")
            continue
        l1, l2 = city.extent
        paper = PAPER_TABLE_III.get(r["city"])
        p_cols = ["-", "-", "-"] if paper is None else [
            f"{paper[2]:g} × {paper[3]:g}", "-" if paper[4] is None else f"{paper[4]:g}",
            "-" if paper[5] is None else str(paper[5])]
        lines.append(f"| {r['city']} | {l1:.2f} × {l2:.2f} | {len(city.buildings)} | {city.tallest:.2f} | "
                     f"{city.free_area:.0f} ({100 * city.free_area / city.map_area:.0f}%) | " + " | ".join(p_cols) + " |")
    return lines


def final_tables(runs: Sequence[dict[str, Any]], planners: Sequence[str], axis: str | None) -> list[str]:
    lines: list[str] = []
    teams = sorted({int(r["agents"]) for r in runs})
    if not teams:
        return ["(no finished runs)"]
    picks = list(dict.fromkeys([min(teams, key=lambda t: (abs(t - TEAM_FOR_TIME), t)), teams[-1]]))
    groups: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for r in runs:
        groups[(r["city"], r.get(axis) if axis else None, r["planner"], int(r["agents"]))].append(r)
    for city in dict.fromkeys(r["city"] for r in runs):
        for value in dict.fromkeys(r.get(axis) if axis else None for r in runs if r["city"] == city):
            for n in picks:
                header = f"#### {city}" + ("" if axis is None else f", {axis} = {value}") + f", {n} drones"
                lines += [header, "", "| planner | runs | " + " | ".join(c[1] for c in FINAL_COLUMNS) + " |",
                          "|---|---|" + "---|" * len(FINAL_COLUMNS)]
                for p in planners:
                    rows = groups.get((city, value, p, n), [])
                    cells = [_mean_sd(rows, m, s, d) for m, _, s, d in FINAL_COLUMNS] if rows else \
                        ["no runs"] * len(FINAL_COLUMNS)
                    lines.append(f"| {p} | {len(rows)} | " + " | ".join(cells) + " |")
                lines.append("")
    return lines


def observing_table(runs: Sequence[dict[str, Any]], planners: Sequence[str], axis: str | None) -> list[str]:
    cells = Cells(runs, axis)
    lines = ["| planner | " + " | ".join(cells.cities) + " |", "|---|" + "---|" * len(cells.cities)]
    for p in planners:
        entries = []
        for c in cells.cities:
            obs, above = cells.share("observing_share", c, p), cells.share("above_band_share", c, p)
            entries.append("no runs" if obs is None else f"{100 * obs:.0f}% ({100 * (above or 0):.0f}% above)")
        lines.append(f"| {p} | " + " | ".join(entries) + " |")
    return lines


def verdict_table(findings: Sequence[Finding]) -> list[str]:
    lines = ["| # | the paper's claim | verdict | measured |", "|---|---|---|---|"]
    for f in findings:
        lines.append(f"| {f.number} | {f.claim} | **{f.verdict}** | {f.measured} |")
    return lines


_CITIES: dict[tuple[str, int, str | None], Any] = {}


def _city(row: dict[str, Any]) -> Any:
    """The city a row flew (its preset drawn with its map seed and height profile, or its file)."""
    from eval.mission import load_city

    key = (str(row.get("city_file") or row["city"]), int(row.get("city_seed") or 0), row.get("height_profile") or None)
    if key not in _CITIES:
        _CITIES[key] = load_city(*key)
    return _CITIES[key]


def assumption_notes(rows: Sequence[dict[str, Any]]) -> tuple[list[str], list[str]]:
    """(contradictions, facts) of the cities these rows flew: where the sensing altitude is not
    below the tallest building (the paper's premise), and how many buildings a drone passes
    at the sensing altitude (roof at most altitude - clearance) without climbing."""
    contradictions, facts = [], []
    seen: dict[tuple, None] = {}
    for r in rows:
        altitude, clearance = _num(r.get("altitude")), _num(r.get("clearance"))
        key = (r["city"], r.get("city_seed"), r.get("height_profile"), altitude, clearance)
        if key in seen or altitude is None or clearance is None:
            continue
        seen[key] = None
        try:
            city = _city(r)
        except Exception:  # noqa: BLE001 - a moved city file should not stop the report
            continue
        passed = sum(b.height <= altitude - clearance for b in city.buildings)
        facts.append(f"{r['city']}: tallest {city.tallest:g} m, {passed} of {len(city.buildings)} buildings "
                     f"passed at {altitude:g} m")
        if altitude >= city.tallest:
            contradictions.append(f"**altitude {altitude:g} m is not below the tallest building of {r['city']} "
                                  f"({city.tallest:g} m): contradicts the paper's assumption**")
    return list(dict.fromkeys(contradictions)), list(dict.fromkeys(facts))


def _verdict_cell(f: Finding) -> str:
    value = "" if f.value is None else f" ({f.value:.3g})"
    return f"{f.verdict}{value}"


def sensitivity_section(runs: Sequence[dict[str, Any]], overtime: Sequence[dict[str, Any]],
                        axes: Sequence[Any]) -> tuple[list[str], list[AxisPoint], list[Robustness]]:
    """The report's section on [[axes]]: the eight verdicts per axis value, the number behind
    each, which findings are robust and which flip, and where a value leaves the paper's premises."""
    axes = axes_of(axes)
    points = sensitivity(runs, overtime, axes)
    verdicts = robustness(points)
    baselines = ", ".join(f"{f} = {values[0]}" for f, values in axes)
    lines = ["## Sensitivity: one assumption at a time", "",
             f"Each axis is varied with every other at its baseline ({baselines}); the baseline runs are "
             "shared by every axis. Each cell is the finding's verdict on that value's runs, and in brackets "
             "the number behind it (see the legend below the table).", "",
             "| axis | value | runs | " + " | ".join(f"{k}" for k in range(1, 9)) + " | the paper's premises |",
             "|---|---|---|" + "---|" * 8 + "---|"]
    for p in points:
        contradictions, _ = assumption_notes(_rows_of(runs, axes, p))
        note = "; ".join(contradictions) if contradictions else "altitude below every tallest building"
        lines.append(f"| {p.field} | {p.value}{' (baseline)' if p.baseline else ''} | {p.runs} | "
                     + " | ".join(_verdict_cell(f) for f in p.findings) + f" | {note} |")
    lines += ["", "| # | the number behind the verdict |", "|---|---|"]
    for f in points[0].findings if points else []:
        lines.append(f"| {f.number} | {f.metric or f.comparison} |")
    lines += ["", "### Which findings survive which assumptions", ""]
    lines += [f"- **{v.status}**: {v.statement}" for v in verdicts]
    robust = [str(v.number) for v in verdicts if v.status == "robust"]
    flips = [v for v in verdicts if v.status == "flips"]
    lines += ["", f"Robust: {', '.join(robust) or 'none'}. Flipping: "
              + (", ".join(f"{v.number} (on {', '.join(v.hinges)})" for v in flips) or "none") + ".", "",
              "### The cities at each axis value", "",
              "A building is passed at the sensing altitude when its roof is at most altitude - clearance "
              "below the drone; every other one needs a climb or a detour.", "",
              "| axis | value | cities |", "|---|---|---|"]
    for p in points:
        _, facts = assumption_notes(_rows_of(runs, axes, p))
        lines.append(f"| {p.field} | {p.value} | {'; '.join(facts) or '-'} |")
    return lines + [""], points, verdicts


def _rows_of(runs: Sequence[dict[str, Any]], axes: Sequence[tuple[str, Sequence[Any]]],
             p: AxisPoint) -> list[dict[str, Any]]:
    return axis_rows(runs, axes, p.field, p.value)


def write_report(out: Path, runs: Sequence[dict[str, Any]], overtime: Sequence[dict[str, Any]],
                 info: dict[str, Any], name: str = "") -> tuple[Path, list[Finding]]:
    axis = info.get("axis")
    axes = info.get("axes") or []
    section: list[str] = []
    if axes:
        # the verdicts below are those of the baseline; the tables show every axis value
        section = sensitivity_section(runs, overtime, axes)[0]
        base = axes_of(axes)[0]
        findings = evaluate(axis_rows(runs, axes_of(axes), base[0], base[1][0]),
                            axis_rows(overtime, axes_of(axes), base[0], base[1][0]))
        runs, overtime, axis = with_points(runs, axes), with_points(overtime, axes), POINT
    else:
        findings = evaluate(runs, overtime, axis)
    planners = list(dict.fromkeys(r["planner"] for r in runs))
    steps = sorted({int(r["steps"]) for r in runs})
    trials = sorted({int(r["trial"]) for r in runs})
    wall = sum(x for x in (_num(r.get("wall_time_s")) for r in runs) if x is not None)
    planned = info.get("planned_runs") or len(runs)
    lines = [
        f"# urbansim sweep report{': ' + name if name else ''}",
        "",
        f"Runs in these tables: **{len(runs)} of {planned} planned**"
        + ("" if len(runs) == planned else " (the rest were not run; no verdict uses a cell without runs)")
        + f". Ticks per run: {', '.join(map(str, steps)) or '-'}; trials per cell: {len(trials)}; "
          f"summed flight wall time {wall / 3600:.2f} h of CPU on {platform.machine()} "
          f"(gathered with Python {platform.python_version()}).",
        "",
        *section,
        "## Verdicts" + (" at the baseline" if axes else ""),
        "",
        "Each finding of the paper (docs/paper.md) is tested by code (`eval/experiments/findings.py`) "
        "on the per-cell means over trials; the verdict is the share of comparisons that agree: "
        "at least 3/4 holds, at most 1/4 does not hold, mixed between.",
        "",
        *verdict_table(findings),
        "",
        "## Findings in detail",
        "",
    ]
    for f in findings:
        lines += [f"### {f.number}. {f.claim}", "",
                  f"- **comparison:** {f.comparison}",
                  f"- **measured:** {f.measured}",
                  f"- **verdict:** {f.verdict}",
                  *([f"- **measured reason:** {f.reason}"] if f.reason else []),
                  f"- **share of drone time observing** (and above the sensing band): {f.observing}", ""]
        if f.details and f.verdict != "holds":
            shown = [d for d in f.details][:12]
            lines += ["  <details><summary>comparisons</summary>", "", *[f"  - {d}" for d in shown],
                      *(["  - ..."] if len(f.details) > len(shown) else []), "", "  </details>", ""]
    lines += ["## Share of drone time observing, per planner and city", "",
              "Mean over all runs of a planner in a city; a drone observes while its camera is in the "
              "sensing band and level enough. Time above the band is time spent crossing buildings.", "",
              *observing_table(runs, planners, axis), "",
              "## Cities as generated, beside the paper's Table III", "", *cities_table(runs), "",
              "## Final metrics per city", "",
              "Mean ± spread (population std) over trials at the last tick.", "",
              *final_tables(runs, planners, axis), "",
              *adversarial.section(runs, planners, axis)]
    path = out / REPORT_FILE
    write_atomic(path, "\n".join(lines) + "\n")
    return path, findings
