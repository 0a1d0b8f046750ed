"""The mission: a planner flown by the controller in a city, judged by the paper's metrics.

`run_mission(MissionConfig(...))` is a pure function of its config: the same config gives
the same `metrics.json`, byte for byte, apart from the `timing` block. Results are written
atomically, so a killed run leaves either nothing or complete files.
"""

from __future__ import annotations

import csv
import io
import json
import math
import platform
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

import urbansim
from urbansim import defaults
from urbansim.atomic import write_atomic
from urbansim.city import City
from urbansim.errors import ConfigError, reject_unknown_keys, require_positive
from urbansim.sim import Simulation, steps_per_tick
from urbansim.world import World, WorldConfig, build_world

METRICS_FILE = "metrics.json"
TIMESERIES_FILE = "timeseries.csv"
FIGURE_FILE = "mission.png"
MAX_TRAJECTORY_SAMPLES = 2000  # per drone, so the figure's memory stays bounded


@dataclass(frozen=True)
class MissionConfig:
    """Everything that decides a mission's outcome. Units SI."""

    city: str = "tall-dense"       # a preset name, or a path to a city JSON file
    city_seed: int = 0             # seed of a preset city (the map), kept apart from the trial seed
    planner: str = "ergodic"       # a registered planner name
    agents: int = 10               # team size
    steps: int = 600               # planner/sensor ticks to fly (one paper "time step" each)
    seed: int = 0                  # trial seed: start poses, sampled points, planner randomness
    tick: float = defaults.TICK            # s per tick
    timestep: float = defaults.PHYSICS_TIMESTEP  # s per physics step
    points: int = 10000            # ground points sampled over chi_free for the metrics
    log_every: int = 10            # ticks between time-series rows
    separation: bool = True        # the planners' drone-drone separation layer
    planner_options: tuple[tuple[str, Any], ...] = ()  # extra planner config overrides
    gains: str | None = None       # controller gains TOML; None: the shipped assets/gains.toml

    def validate(self) -> None:
        for name in ("agents", "steps", "points", "log_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ConfigError(name, f"must be a whole number >= 1, got {value!r}")
        for name in ("seed", "city_seed"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ConfigError(name, f"must be a whole number >= 0, got {value!r}")
        require_positive(self.timestep, "timestep", "s")
        require_positive(self.tick, "tick", "s")
        steps_per_tick(self.tick, self.timestep)

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["planner_options"] = {k: v for k, v in self.planner_options}
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "MissionConfig":
        reject_unknown_keys(data, cls, "config")
        data = dict(data)
        if "planner_options" in data:
            data["planner_options"] = tuple(sorted(dict(data["planner_options"]).items()))
        return cls(**data)


@dataclass
class MissionResult:
    """What a mission produced: its config, final metrics and time series."""

    config: MissionConfig
    metrics: dict[str, Any]
    timeseries: list[dict[str, float]]
    wall_time: float               # s
    stage_times: dict[str, float] | None = None  # s per stage, when profiled

    @property
    def simulated_time(self) -> float:
        return self.config.steps * self.config.tick

    @property
    def real_time_factor(self) -> float:
        return self.simulated_time / self.wall_time if self.wall_time > 0 else math.inf

    def to_json(self) -> str:
        """metrics.json: deterministic apart from the `timing` block."""
        doc = {
            "format": "urbansim.metrics/1",
            "config": self.config.to_dict(),
            "versions": versions(),
            "metrics": self.metrics,
            "timing": {"wall_time_s": self.wall_time, "real_time_factor": self.real_time_factor,
                       "stages_s": self.stage_times},
        }
        return json.dumps(doc, indent=2, sort_keys=False, default=_json_default)

    def timeseries_csv(self) -> str:
        buffer = io.StringIO()
        if self.timeseries:
            writer = csv.DictWriter(buffer, fieldnames=list(self.timeseries[0]), lineterminator="\n")
            writer.writeheader()
            for row in self.timeseries:
                writer.writerow({k: _csv_value(v) for k, v in row.items()})
        return buffer.getvalue()


def _csv_value(value: Any) -> Any:
    return "" if value is None else (repr(value) if isinstance(value, float) else value)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def versions() -> dict[str, str]:
    import mujoco
    return {"urbansim": urbansim.__version__, "mujoco": mujoco.__version__, "numpy": np.__version__,
            "python": platform.python_version()}


def load_city(city: str, seed: int) -> City:
    """A preset by name, or a city JSON file by path."""
    from urbansim.citygen import PRESETS, preset_city

    if city in PRESETS:
        return preset_city(city, seed)
    path = Path(city)
    if path.suffix == ".json" or path.exists():
        return City.load(path)
    known = ", ".join(PRESETS.names())
    raise ConfigError("city", f"{city!r} is neither a preset ({known}) nor a city JSON file")


@dataclass
class Mission:
    """A built, not yet flown, mission: world, planner, controller, sensor and metrics."""

    config: MissionConfig
    world: World
    simulation: Simulation
    metrics: Any


BRAKE_MARGIN = 0.7  # planners plan stops at this share of the controller's acceleration limit


def planner_capabilities(gains: Any) -> dict[str, float]:
    """What the planners may assume of the flight controller, read from its gains.

    Planners plan climbs, crossings and stops with these numbers; a controller that brakes
    or climbs more gently than they assume would fly its drones into walls.
    """
    return {"u_max": gains.u_max, "climb_rate": gains.climb_rate, "descent_rate": gains.descent_rate,
            "brake_accel": round(BRAKE_MARGIN * gains.xy_acc, 6)}


def build_mission(config: MissionConfig, observers: Sequence[Any] = (), profile: bool = False) -> Mission:
    """Assemble everything a mission needs; raises ConfigError for bad input."""
    from controllers import CascadeController, TargetGuard, load_gains
    from eval.metrics import CoverageMetrics
    from planners import make_planner
    from urbansim.sensing import CameraParams, DownwardCamera, sample_ground_points

    config.validate()
    city = load_city(config.city, config.city_seed)
    gains = load_gains(config.gains)
    options = {**planner_capabilities(gains), "separation": config.separation, **dict(config.planner_options)}
    planner = make_planner(config.planner, **options)
    world = build_world(city, WorldConfig(n_agents=config.agents, seed=config.seed,
                                          timestep=config.timestep))
    seeds = np.random.SeedSequence([config.seed, 0xC0FE])
    points_seed, planner_seed = seeds.spawn(2)
    points = sample_ground_points(city, config.points, np.random.default_rng(points_seed))
    camera = DownwardCamera(world, points, CameraParams())
    metrics = CoverageMetrics(points, tick=config.tick, n_agents=config.agents, log_every=config.log_every,
                              start_positions=world.start_positions)
    controller = CascadeController(gains=gains, guard=TargetGuard(city))
    simulation = Simulation(world, planner, controller, rng=np.random.default_rng(planner_seed),
                            sensor=camera, tick=config.tick, observers=[metrics, *observers],
                            profile=profile)
    return Mission(config, world, simulation, metrics)


def run_mission(config: MissionConfig, out_dir: str | Path | None = None,
                progress: Callable[[int, float], None] | None = None,
                observers: Sequence[Any] = (), profile: bool = False) -> MissionResult:
    """Fly `config` to the end; write metrics.json and timeseries.csv into `out_dir` if given.

    `progress(ticks_done, wall_seconds)` is called after every tick. With `out_dir`, the
    mission figure (map, paths, coverage over time) is written beside the metrics.
    """
    from eval.plots import TrajectoryRecorder

    recorder = TrajectoryRecorder(every=max(1, config.steps // MAX_TRAJECTORY_SAMPLES))
    extra = [*observers, recorder] if out_dir is not None else list(observers)
    mission = build_mission(config, extra, profile=profile)
    out = prepare_out_dir(out_dir) if out_dir is not None else None
    sim = mission.simulation
    sim.reset()
    start = time.perf_counter()
    for _ in range(config.steps):
        sim.step()
        if progress is not None:
            progress(sim.tick, time.perf_counter() - start)
    wall = time.perf_counter() - start
    metrics = mission.metrics.final()
    metrics["failures"] = [asdict(f) for f in sim.failures]
    report = getattr(getattr(sim.planner, "core", None), "report", None)
    if callable(report):  # what the planner planned, e.g. the lawnmower cycle's share in the band
        metrics["planner_report"] = report()
    guard = getattr(sim.controller, "guard", None)
    if guard is not None:  # targets the controller had to move: never silent
        metrics["target_clips"] = int(guard.clipped.sum())
    result = MissionResult(config=config, metrics=metrics, timeseries=list(mission.metrics.timeseries),
                           wall_time=wall,
                           stage_times=None if sim.times is None else sim.times.as_dict())
    if out is not None:
        from eval.plots import plot_mission
        from eval.report import city_label

        c = config
        plot_mission(out / FIGURE_FILE, mission.world.city, mission.metrics.points,
                     mission.metrics.per_point()["visits"], recorder.trajectories(), result.timeseries,
                     title=f"{c.planner}, {c.agents} drones, {city_label(c)}, "
                           f"{c.steps * c.tick:.0f} s: {metrics['coverage_percent']:.1f}% covered")
        write_result(result, out)
    return result


def prepare_out_dir(out_dir: str | Path) -> Path:
    """Create `out_dir` and prove it is writable before any work is done."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".probe"):
            pass
    except OSError as exc:
        raise ConfigError("out", f"cannot write to {str(out)!r}: {exc.strerror or exc}") from None
    return out


def write_result(result: MissionResult, out: Path) -> None:
    write_atomic(out / TIMESERIES_FILE, result.timeseries_csv())
    # metrics.json last: its presence marks a complete run
    write_atomic(out / METRICS_FILE, result.to_json())
