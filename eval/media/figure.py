"""The paper's Fig. 1: every planner in three top-down panels (start, middle, end), with videos.

`make_figure(FigureConfig(...), out)` flies each planner once in the same city with the same
trial seed (a run already in `out/runs/PLANNER/` with the same config is replayed instead),
renders its start, middle and end from its flight log through MuJoCo, and writes
`out/fig1.png`, `out/fig1.pdf` and `out/PLANNER.mp4` for each planner.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from urbansim.config import Config, param
from urbansim.errors import ConfigError

RUNS = "runs"


@dataclass(frozen=True)
class FigureConfig(Config):
    """Which runs Fig. 1 shows and how big its panels and videos are."""

    city: str = param("tall-dense", doc="a preset name, or a path to a city JSON file")
    city_seed: int = param(0, low=0, doc="seed of a preset city's map")
    seed: int = param(0, low=0, doc="trial seed, the same for every planner")
    agents: int = param(10, low=1, high=1000, doc="team size")
    steps: int = param(600, "ticks", low=2, high=10_000_000, doc="mission length")
    points: int = param(10000, low=1, high=10_000_000, doc="ground points sampled over the free ground")
    panel_width: int = param(640, "px", low=16, high=7680, doc="one panel's width (even)")
    panel_height: int = param(480, "px", low=16, high=4320, doc="one panel's height (even)")
    video_width: int = param(1280, "px", low=16, high=7680, doc="the videos' width (even)")
    video_height: int = param(720, "px", low=16, high=4320, doc="the videos' height (even)")
    fps: float = param(30.0, "1/s", low=1.0, high=240.0, doc="video frame rate")
    video_seconds: float = param(20.0, "s", low=0.1, high=3600.0, doc="length of each video")
    quality: str = param("fast", choices=("fast", "paper"), doc="fast: no shadows or multisampling; paper: both")
    videos: bool = param(True, doc="write each planner's video beside the figure")


def panel_ticks(last_tick: int) -> list[int]:
    """The three moments shown: the start (the first tick), the middle and the end."""
    return [1, max(1, last_tick // 2), last_tick]


def _run(planner: str, config: FigureConfig, out: Path) -> Path:
    from eval.mission import METRICS_FILE, MissionConfig, run_mission

    mission = MissionConfig(planner=planner, agents=config.agents, steps=config.steps, city=config.city,
                            city_seed=config.city_seed, seed=config.seed, points=config.points).validate()
    run_dir = out / RUNS / planner
    done = run_dir / METRICS_FILE
    if done.is_file() and (run_dir / "run.mcap").is_file():
        try:
            if json.loads(done.read_text())["config"] == mission.to_dict():
                return run_dir  # replayed, not flown again
        except (ValueError, KeyError):
            pass
    run_mission(mission, run_dir)
    return run_dir


def make_figure(config: FigureConfig, out: str | Path,
                progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Fly or replay the six planners and write Fig. 1; returns what each panel shows."""
    from eval.logs.reader import read_log
    from eval.media.render import RenderConfig, Replay
    from eval.media.video import render_video
    from eval.mission import prepare_out_dir
    from planners import planner_names

    config = config.validate()
    for name in ("panel", "video"):
        w, h = getattr(config, f"{name}_width"), getattr(config, f"{name}_height")
        if w % 2 or h % 2:
            raise ConfigError(f"{name}_width", f"the {name} size must be even, got {w}x{h}")
    out = prepare_out_dir(out)
    planners = planner_names()
    panels: list[dict[str, Any]] = []
    images: list[list[np.ndarray]] = []
    for planner in planners:
        if progress is not None:
            progress(f"{planner}: flying or replaying")
        run_dir = _run(planner, config, out)
        log = read_log(run_dir)
        # the figure labels each panel itself: no caption drawn into it
        replay = Replay(log, RenderConfig(width=config.panel_width, height=config.panel_height,
                                          quality=config.quality, caption=False))
        row = []
        try:
            for tick in panel_ticks(log.last_tick):
                row.append(replay.frame(tick).copy())
                panels.append({"planner": planner, "tick": tick, "time": tick * log.tick, "run": str(run_dir),
                               "coverage_percent": float(100.0 * replay.seen_so_far(tick).mean())})
        finally:
            replay.close()
        images.append(row)
        if config.videos:
            if progress is not None:
                progress(f"{planner}: video")
            duration = log.last_tick * log.tick
            render_video(log, out / f"{planner}.mp4",
                         RenderConfig(width=config.video_width, height=config.video_height, fps=config.fps,
                                      speed=max(duration / config.video_seconds, 0.01), quality=config.quality))
    _draw(images, panels, planners, config, out)
    return {"panels": panels, "png": str(out / "fig1.png"), "pdf": str(out / "fig1.pdf")}


def _draw(images: list[list[np.ndarray]], panels: list[dict[str, Any]], planners: list[str],
          config: FigureConfig, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from urbansim.atomic import write_atomic

    aspect = config.panel_height / config.panel_width
    fig, axes = plt.subplots(len(planners), 3, figsize=(3 * 3.2, len(planners) * 3.2 * aspect + 0.6),
                             squeeze=False)
    for r, planner in enumerate(planners):
        for c in range(3):
            ax = axes[r][c]
            ax.imshow(images[r][c])
            ax.set_xticks([])
            ax.set_yticks([])
            p = panels[3 * r + c]
            if r == 0:
                ax.set_title(("start", "middle", "end")[c], fontsize=10)
            if c == 0:
                ax.set_ylabel(planner, fontsize=10)
            ax.text(0.98, 0.03, f"t = {p['time']:.0f} s, {p['coverage_percent']:.0f} %",
                    transform=ax.transAxes, ha="right", va="bottom", fontsize=7, color="white")
    fig.suptitle(f"{config.city}, {config.agents} drones, seed {config.seed}: paths (red: not observing), "
                 "footprints, regions, points seen", fontsize=9)
    fig.tight_layout()
    for suffix in ("png", "pdf"):
        buffer = io.BytesIO()
        fig.savefig(buffer, format=suffix, dpi=150)
        write_atomic(out / f"fig1.{suffix}", buffer.getvalue())
    plt.close(fig)

