"""Figures a person would rather look at than read: the mission map and metric curves."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any, Sequence

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon as PolygonPatch  # noqa: E402

from urbansim.atomic import write_atomic  # noqa: E402
from urbansim.city import City  # noqa: E402


class TrajectoryRecorder:
    """Keeps every drone's position every `every` ticks (for the map; O(ticks / every) memory)."""

    def __init__(self, every: int = 5) -> None:
        self.every = every
        self.samples: list[np.ndarray] = []

    def on_tick(self, state: Any) -> None:
        if state.ticks % self.every == 0:
            self.samples.append(state.positions.copy())

    def trajectories(self) -> np.ndarray:
        """(n, samples, 3) positions, m."""
        if not self.samples:
            return np.zeros((0, 0, 3))
        return np.stack(self.samples, axis=1)


def _draw_city(ax: Any, city: City) -> None:
    heights = np.array([b.height for b in city.buildings]) if city.buildings else np.zeros(1)
    norm = matplotlib.colors.Normalize(vmin=0.0, vmax=max(heights.max(), 1.0))
    cmap = matplotlib.colormaps["Greys"]
    # an imported city's convex parts are filled without edges, its true outlines drawn over them
    for b in city.buildings:
        face = cmap(0.25 + 0.6 * norm(b.height))
        ax.add_patch(PolygonPatch(np.asarray(b.footprint), closed=True, facecolor=face,
                                  edgecolor=face if city.outlines else "0.2", linewidth=0.5, zorder=2))
    for outline in city.outlines:
        for ring in (outline.exterior, *outline.holes):
            ax.add_patch(PolygonPatch(np.asarray(ring), closed=True, fill=False, edgecolor="0.2", linewidth=0.5,
                                      zorder=2))
    ax.set_xlim(0, city.extent[0])
    ax.set_ylim(0, city.extent[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")


MODE_COLOURS = {"free": "#2ca02c", "climbing": "#ff7f0e", "crossing": "#d62728", "descending": "#9467bd",
                "braking": "#8c564b", "holding": "#1f77b4", "roof": "#7f7f7f", "raised": "#e377c2"}


def mode_intervals(timeseries: Sequence[dict[str, Any]]) -> tuple[list[str], np.ndarray] | None:
    """Team mode shares over each interval between time-series rows, from their cumulative
    `mode_*` columns: (names, (rows, modes) shares), None where no modes were reported."""
    from urbansim.protocols import MODES

    names = [m for m in MODES if f"mode_{m}" in timeseries[0]]
    if not names or any(row.get(f"mode_{names[0]}") is None for row in timeseries):
        return None
    ticks = np.array([float(row["ticks"]) for row in timeseries])
    cum = np.array([[float(row[f"mode_{m}"]) for m in names] for row in timeseries]) * ticks[:, None]
    step = np.diff(np.vstack([np.zeros(len(names)), cum]), axis=0)
    total = step.sum(axis=1, keepdims=True)
    return names, np.divide(step, total, out=np.zeros_like(step), where=total > 0)


def _shade_by_mode(ax: Any, timeseries: Sequence[dict[str, Any]]) -> None:
    """Fill under the coverage curve, split by where the team's time went at each moment."""
    got = mode_intervals(timeseries)
    if got is None:
        return
    names, shares = got
    t = [row["time"] for row in timeseries]
    cover = np.array([row["coverage_percent"] for row in timeseries])
    used = [k for k in range(len(names)) if shares[:, k].max() > 0.005]
    ax.stackplot(t, *(cover * shares[:, k] for k in used), colors=[MODE_COLOURS.get(names[k], "0.5") for k in used],
                 labels=[names[k] for k in used], alpha=0.45, lw=0)
    ax.legend(loc="upper left", fontsize=7, title="drone time under the curve", title_fontsize=7, ncol=2)


def plot_mission(path: str | Path, city: City, points: np.ndarray, visits: np.ndarray,
                 trajectories: np.ndarray, timeseries: Sequence[dict[str, Any]], title: str) -> None:
    """Map (points coloured by visit count, paths, buildings) beside coverage over time."""
    fig, (ax_map, ax_cov) = plt.subplots(1, 2, figsize=(13, 5.2), gridspec_kw={"width_ratios": [1.6, 1]})
    _draw_city(ax_map, city)
    seen = visits > 0
    ax_map.scatter(points[~seen, 0], points[~seen, 1], s=1.5, c="#d62728", alpha=0.35, lw=0, zorder=1,
                   label="never seen")
    sc = ax_map.scatter(points[seen, 0], points[seen, 1], s=1.5, c=visits[seen], cmap="viridis", lw=0,
                        zorder=1, norm=matplotlib.colors.LogNorm(vmin=1, vmax=max(2, int(visits.max()))))
    bar = fig.colorbar(sc, ax=ax_map, shrink=0.8, label="visits per ground point (red: never seen)")
    bar.ax.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%d"))
    bar.ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    colours = matplotlib.colormaps["tab10"]
    for i, path_i in enumerate(trajectories):
        ax_map.plot(path_i[:, 0], path_i[:, 1], lw=0.8, color=colours(i % 10), alpha=0.9, zorder=3)
        ax_map.plot(path_i[-1, 0], path_i[-1, 1], "o", ms=4, color=colours(i % 10), mec="k", mew=0.5, zorder=4)
    ax_map.set_title(title, fontsize=10)
    if timeseries:
        t = [row["time"] for row in timeseries]
        _shade_by_mode(ax_cov, timeseries)
        ax_cov.plot(t, [row["coverage_percent"] for row in timeseries], color="k", lw=1.2, label="coverage (%)")
        ax_cov.set_xlabel("time (s)")
        ax_cov.set_ylabel("coverage (% of free ground)")
        ax_cov.set_ylim(0, 100)
        ax_cov.grid(alpha=0.3)
        twin = ax_cov.twinx()
        twin.plot(t, [row["visits_mean"] for row in timeseries], color="C1", label="mean visits")
        twin.set_ylabel("mean visits per point", color="C1")
        ax_cov.set_title("coverage and visits over time", fontsize=10)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    write_atomic(path, buffer.getvalue())
