"""The paper's Figs. 2-4 from a sweep's tables, one figure per city, plus a summary across cities.

Left column: each metric against team size at the last tick, the mean over trials with the
spread (population std) as error bars, a line per planner. Right column: the same metrics
over time for n = 10 (the nearest team size flown when 10 was not). Planners differ by line
style and marker as well as colour, so a black-and-white print still tells them apart.
"""

from __future__ import annotations

import io
from collections import defaultdict
from pathlib import Path
from typing import Any, Sequence

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from eval.experiments import findings as F  # noqa: E402
from eval.experiments.findings import TEAM_FOR_TIME  # noqa: E402
from urbansim.atomic import write_atomic  # noqa: E402

FIGURES_DIR = "figures"
# (column, the paper's panel title, axis label in the paper's units)
METRICS = (
    ("coverage_percent", "Coverage", "Area covered (%)"),
    ("visits_mean", "Number of visits", "Visits per point"),
    ("revisit_time_mean_paper", "Time between successive visits", "Duration (s)"),
    ("time_spent_mean", "Time spent", "Cumulative time (s)"),
)
# Okabe-Ito colours (colour-blind safe), each with its own dash pattern and marker
STYLES = {
    "lawnmower": ("#000000", "-", "o"),
    "ergodic": ("#E69F00", "--", "s"),
    "biased-ergodic": ("#0072B2", "-.", "^"),
    "avoiding-ergodic": ("#009E73", (0, (1, 1.2)), "v"),
    "voronoi": ("#CC79A7", (0, (6, 2, 1, 2, 1, 2)), "D"),
    "rectangular": ("#D55E00", (0, (8, 3)), "X"),
}
_SPARE = [("#56B4E9", (0, (3, 1, 1, 1)), "P"), ("#F0E442", (0, (2, 2)), "*")]


def style(planner: str, index: int) -> dict[str, Any]:
    colour, dash, marker = STYLES.get(planner, _SPARE[index % len(_SPARE)])
    return {"color": colour, "linestyle": dash, "marker": marker, "markerfacecolor": "white",
            "markeredgecolor": colour, "markersize": 5, "linewidth": 1.4}


def _legend_entries(axes: Any, last: tuple[str, ...] = ()) -> tuple[list, list[str]]:
    """Every labelled line of every panel, once, in order of first appearance (those named in
    `last` at the end): a panel may hold only some of the lines (finding 1 has no short city)."""
    seen: dict[str, Any] = {}
    for ax in np.asarray(axes, dtype=object).ravel():
        for handle, label in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(label, handle)
    labels = [lab for lab in seen if lab not in last] + [lab for lab in last if lab in seen]
    return [seen[lab] for lab in labels], labels


def _save(fig: Any, stem: Path) -> list[Path]:
    written = []
    for ext in ("png", "pdf"):
        buffer = io.BytesIO()
        fig.savefig(buffer, format=ext, dpi=130 if ext == "png" else None)
        path = stem.with_suffix(f".{ext}")
        write_atomic(path, buffer.getvalue())
        written.append(path)
    plt.close(fig)
    return written


def _float(v: Any) -> float:
    return float("nan") if v is None else float(v)


def city_figure(city: str, runs: Sequence[dict[str, Any]], overtime: Sequence[dict[str, Any]],
                planners: Sequence[str], stem: Path, title: str, steps: int | None) -> list[Path]:
    by_cell: dict[tuple[str, int], list[dict[str, Any]]] = defaultdict(list)
    for r in runs:
        by_cell[(r["planner"], int(r["agents"]))].append(r)
    teams_flown = sorted({int(r["agents"]) for r in overtime}) or [TEAM_FOR_TIME]
    n_time = min(teams_flown, key=lambda t: (abs(t - TEAM_FOR_TIME), t))
    fig, axes = plt.subplots(len(METRICS), 2, figsize=(11, 12.5), sharex="col")
    for row, (metric, panel, label) in enumerate(METRICS):
        ax_n, ax_t = axes[row]
        for i, planner in enumerate(planners):
            st = style(planner, i)
            teams = sorted(n for (p, n) in by_cell if p == planner)
            if teams:
                vals = [[_float(r.get(metric)) for r in by_cell[(planner, n)]] for n in teams]
                mean = [np.nanmean(v) if np.isfinite(v).any() else np.nan for v in vals]
                spread = [np.nanstd(v) if np.isfinite(v).any() else np.nan for v in vals]
                ax_n.errorbar(teams, mean, yerr=spread, capsize=2.5, elinewidth=0.8, label=planner,
                              markevery=max(1, len(teams) // 8), **st)
            series = sorted((r for r in overtime if r["planner"] == planner and int(r["agents"]) == n_time),
                            key=lambda r: r["ticks"])
            if series:
                t = np.array([r["ticks"] for r in series], float)
                m = np.array([_float(r.get(metric)) for r in series])
                ax_t.plot(t, m, label=planner, markevery=max(1, len(t) // 8), **st)
        ax_n.set_ylabel(label)
        ax_n.set_title(f"{panel}, at the last tick", fontsize=10)
        ax_t.set_title(f"{panel}, {n_time} drones over time", fontsize=10)
        for ax in (ax_n, ax_t):
            ax.grid(alpha=0.3, linewidth=0.6)
            ax.set_ylim(bottom=0)
        if metric == "coverage_percent":
            ax_n.set_ylim(0, 100)
            ax_t.set_ylim(0, 100)
    axes[-1][0].xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    axes[-1][0].set_xlabel("Number of agents")
    axes[-1][1].set_xlabel("Time step (ticks)")
    handles, labels = _legend_entries(axes)
    fig.legend(handles, labels, loc="lower center", ncol=min(6, len(labels)) or 1, frameon=False,
               fontsize=9, handlelength=3.2)
    at = f"{steps} ticks" if steps else "the last tick"
    fig.suptitle(f"{title}: after {at} (left), {n_time} drones over time (right)", fontsize=12)
    fig.tight_layout(rect=(0, 0.04, 1, 0.97))
    return _save(fig, stem)


def summary_figure(runs: Sequence[dict[str, Any]], planners: Sequence[str], cities: Sequence[str],
                   stem: Path) -> list[Path]:
    """Final coverage and share of drone time observing, planner x city, at n = 10 (or nearest)."""
    teams = sorted({int(r["agents"]) for r in runs}) or [TEAM_FOR_TIME]
    n = min(teams, key=lambda t: (abs(t - TEAM_FOR_TIME), t))
    panels = (("coverage_percent", f"Final coverage (%), {n} drones", 1.0, 100.0),
              ("observing_share", f"Drone time observing (%), {n} drones", 100.0, 100.0))
    fig, axes = plt.subplots(1, 2, figsize=(12, 0.55 * len(planners) + 2.2))
    for ax, (metric, title, scale, vmax) in zip(axes, panels):
        grid = np.full((len(planners), len(cities)), np.nan)
        for i, p in enumerate(planners):
            for j, c in enumerate(cities):
                vals = [_float(r.get(metric)) for r in runs if r["planner"] == p and r["city"] == c
                        and int(r["agents"]) == n]
                if vals and np.isfinite(vals).any():
                    grid[i, j] = scale * np.nanmean(vals)
        ax.imshow(np.ma.masked_invalid(grid), cmap="Greys", vmin=0, vmax=vmax * 1.25, aspect="auto")
        for i in range(len(planners)):
            for j in range(len(cities)):
                text = "no runs" if np.isnan(grid[i, j]) else f"{grid[i, j]:.0f}"
                ax.text(j, i, text, ha="center", va="center", fontsize=10,
                        color="white" if not np.isnan(grid[i, j]) and grid[i, j] > 0.6 * vmax else "black")
        ax.set_xticks(range(len(cities)), cities, rotation=20, ha="right")
        ax.set_yticks(range(len(planners)), planners)
        ax.set_title(title, fontsize=11)
    fig.tight_layout()
    return _save(fig, stem)


def adversarial_figure(runs: Sequence[dict[str, Any]], planners: Sequence[str], cities: Sequence[str],
                       stem: Path) -> list[Path]:
    """Capture probability of the informed and timing intruders versus team size, a line per
    planner, a column per city, at the middle sampled dwell (runs flown with intruders)."""
    from eval.experiments.adversarial import capture_columns

    columns = capture_columns(runs)
    dwells = sorted({c.rsplit("_", 1)[1] for c in columns}, key=lambda d: float(d[:-1]))
    dwell = dwells[len(dwells) // 2]
    strategies = [s for s in ("informed", "timing") if f"capture_{s}_{dwell}" in columns]
    fig, axes = plt.subplots(len(strategies), len(cities), figsize=(3.6 * len(cities) + 1, 3.2 * len(strategies) + 1),
                             squeeze=False, sharey=True)
    for row, strategy in enumerate(strategies):
        column = f"capture_{strategy}_{dwell}"
        for col, city in enumerate(cities):
            ax = axes[row][col]
            for i, planner in enumerate(planners):
                cell: dict[int, list[float]] = defaultdict(list)
                for r in runs:
                    if r["city"] == city and r["planner"] == planner and r.get(column) is not None:
                        cell[int(r["agents"])].append(float(r[column]))
                if cell:
                    teams = sorted(cell)
                    ax.errorbar(teams, [np.mean(cell[n]) for n in teams], yerr=[np.std(cell[n]) for n in teams],
                                capsize=2.5, elinewidth=0.8, label=planner, **style(planner, i))
            ax.set_title(f"{city}: {strategy}, dwell {dwell[:-1]} s", fontsize=10)
            ax.set_ylim(0, 1)
            ax.grid(alpha=0.3, linewidth=0.6)
            ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
            if row == len(strategies) - 1:
                ax.set_xlabel("Number of agents")
        axes[row][0].set_ylabel("Capture probability")
    handles, labels = _legend_entries(axes)
    fig.legend(handles, labels, loc="lower center", ncol=min(6, len(labels)) or 1, frameon=False, fontsize=9)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    return _save(fig, stem)


# where each finding's number changes side: the claim's threshold or the tie between the sides
REFERENCE = {1: 0.0, 2: 0.0, 3: 0.0, 4: 1.0, 5: F.HOLD_SHARE, 6: F.LINEAR_R2, 7: F.STATIC_REVISIT_MAX, 8: 0.0}
CITY_STYLES = [("#0072B2", "--", "s"), ("#E69F00", "-.", "^"), ("#009E73", (0, (1, 1.2)), "v"),
               ("#CC79A7", (0, (6, 2, 1, 2)), "D"), ("#D55E00", (0, (8, 3)), "X"), ("#56B4E9", (0, (3, 1)), "P")]
VERDICT_MARK = {F.HOLDS: "H", F.FAILS: "F", F.MIXED: "M", F.UNTESTED: "-"}


def sensitivity_figure(field: str, values: Sequence[Any], runs: Sequence[dict[str, Any]],
                       overtime: Sequence[dict[str, Any]], axes: Sequence[Any], stem: Path) -> list[Path]:
    """The deciding comparison of each finding against one axis (the others at baseline): the
    number behind its verdict over all cities (thick, each point lettered with the verdict:
    H holds, F does not hold, M mixed) and per city (thin), with the line where it changes side."""
    axes = F.axes_of(axes)
    x = np.arange(len(values))
    subsets = [F.axis_rows(runs, axes, field, v) for v in values]
    over = [F.axis_rows(overtime, axes, field, v) for v in values]
    overall = [F.evaluate(sub, ov) for sub, ov in zip(subsets, over)]
    cities = list(dict.fromkeys(r["city"] for r in runs))
    per_city = {c: [F.evaluate([r for r in sub if r["city"] == c], [r for r in ov if r["city"] == c])
                    for sub, ov in zip(subsets, over)] for c in cities}
    fig, axs = plt.subplots(2, 4, figsize=(16, 7.5), squeeze=False)
    for k in range(8):
        ax = axs[k // 4][k % 4]
        for i, c in enumerate(cities):
            ys = [_float(fs[k].value) for fs in per_city[c]]
            if np.isfinite(ys).any():
                colour, dash, marker = CITY_STYLES[i % len(CITY_STYLES)]
                ax.plot(x, ys, label=c, color=colour, linestyle=dash, marker=marker, markersize=4,
                        markerfacecolor="white", linewidth=1.0, alpha=0.85)
        ys = [_float(fs[k].value) for fs in overall]
        ax.plot(x, ys, color="black", linewidth=2.4, marker="o", label="all cities")
        for xi, yi, fs in zip(x, ys, overall):
            if np.isfinite(yi):
                ax.annotate(VERDICT_MARK[fs[k].verdict], (xi, yi), textcoords="offset points", xytext=(0, 6),
                            ha="center", fontsize=10, fontweight="bold")
        ax.axhline(REFERENCE[k + 1], color="grey", linestyle=":", linewidth=1.0)
        if not np.isfinite(ys).any():
            marks = [fs[k].verdict for fs in overall]
            text = ("not tested: no comparison had runs" if all(m == F.UNTESTED for m in marks) else
                    "no number behind the verdicts: " + ", ".join(VERDICT_MARK[m] for m in marks))
            ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", fontsize=9, color="grey")
        ax.set_xticks(x, [f"{v}" + (" (base)" if j == 0 else "") for j, v in enumerate(values)], fontsize=8)
        metric = overall[0][k].metric if overall else ""
        ax.set_title(f"Finding {k + 1}", fontsize=10)
        ax.set_ylabel("\n".join(_wrap(metric, 38)), fontsize=7.5)
        ax.grid(alpha=0.3, linewidth=0.6)
    handles, labels = _legend_entries(axs, last=("all cities",))
    fig.legend(handles, labels, loc="lower center", ncol=min(6, len(labels)) or 1, frameon=False, fontsize=9)
    fig.suptitle(f"The eight findings against {field}, every other assumption at its baseline", fontsize=12)
    fig.tight_layout(rect=(0, 0.05, 1, 0.96))
    return _save(fig, stem)


def _wrap(text: str, width: int) -> list[str]:
    lines, line = [], ""
    for word in text.split():
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}".strip()
    return lines + ([line] if line else [])


def plot_all(out: Path, runs: Sequence[dict[str, Any]], overtime: Sequence[dict[str, Any]],
             axis: str | None = None, city_titles: dict[str, str] | None = None,
             axes: Sequence[Any] | None = None) -> list[Path]:
    """Every figure of a sweep into out/figures/; returns the files written. With `axes`
    (an experiment's [[axes]]), one sensitivity figure per axis as well, and the per-city
    figures per axis value."""
    folder = out / FIGURES_DIR
    folder.mkdir(parents=True, exist_ok=True)
    sens: list[Path] = []
    if axes and runs:
        for field, values in F.axes_of(axes):
            sens += sensitivity_figure(field, values, runs, overtime, axes, folder / _safe(f"sensitivity_{field}"))
        runs, overtime, axis = F.with_points(runs, axes), F.with_points(overtime, axes), F.POINT
    planners = list(dict.fromkeys(r["planner"] for r in runs))
    order = list(STYLES)
    planners.sort(key=lambda p: order.index(p) if p in order else len(order))
    cities = list(dict.fromkeys(r["city"] for r in runs))
    axis_values = list(dict.fromkeys(r.get(axis) for r in runs)) if axis else [None]
    written: list[Path] = []
    for city in cities:
        for value in axis_values:
            keep = (lambda r: r["city"] == city and (axis is None or r.get(axis) == value))
            sub_runs = [r for r in runs if keep(r)]
            if not sub_runs:
                continue
            steps = max(int(r["steps"]) for r in sub_runs)
            name = _safe(city if axis is None else f"{city}_{axis}={value}")
            title = (city_titles or {}).get(city, city) + ("" if axis is None else f", {axis} = {value}")
            written += city_figure(city, sub_runs, [r for r in overtime if keep(r)], planners,
                                   folder / name, title, steps)
    if runs:
        written += summary_figure(runs, planners, cities, folder / "summary")
    if any(k.startswith("capture_") for r in runs for k in r):
        written += adversarial_figure(runs, planners, cities, folder / "adversarial")
    return sens + written


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_=." else "_" for ch in Path(name).stem if ch)
