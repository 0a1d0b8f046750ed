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
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np

import urbansim
from urbansim.atomic import FolderInUse, OutputFolder, write_atomic
from urbansim.city import City
from eval.intruders import IntruderConfig, VisitRecorder
from eval.intruders import evaluate as evaluate_intruders
from urbansim.citygen import HEIGHT_PROFILES
from urbansim.config import Config, param, same_as
from urbansim.disturbance import DisturbanceSpec
from urbansim.errors import ConfigError
from urbansim.sensing import MAX_POINTS
from urbansim.sim import Simulation
from urbansim.spec import MissionSpec, SensingSpec, steps_per_tick
from urbansim.world import MAX_AGENTS, World, WorldConfig, build_world

if TYPE_CHECKING:
    from controllers import ControllerGains, TargetGuard
    from eval.logs import LogConfig
    from eval.metrics import CoverageMetrics
    from planners import LayeredPlanner

METRICS_FILE = "metrics.json"
TIMESERIES_FILE = "timeseries.csv"
FIGURE_FILE = "mission.png"
MAX_TRAJECTORY_SAMPLES = 2000  # per drone, so the figure's memory stays bounded
MAX_STEPS = 10_000_000         # ticks in one mission: about 12 simulated days at 0.1 s


@dataclass(frozen=True)
class MissionConfig(Config):
    """Everything that decides a mission's outcome, each field declared once. Units SI.

    The shared quantities (tick, timestep, altitude, band, tilt limit, field of view,
    clearance) go into the mission's one `MissionSpec`, from which the planner, camera,
    metrics, controller guard and start poses are all built.
    """

    city: str = param("tall-dense", doc="a preset name, or a path to a city JSON file, or to building footprints "
                                        "(.osm OpenStreetMap XML, .geojson) imported with default options")
    city_seed: int = param(0, low=0, doc="seed of a preset city's map, kept apart from the trial seed")
    height_profile: str | None = param(None, optional=True, kind="str", choices=HEIGHT_PROFILES,
                                       doc="a preset's building heights: uniform or skewed (urbansim.citygen); "
                                           "none: the preset's own (uniform)")
    planner: str = param("ergodic", doc="a registered planner name")
    agents: int = param(10, low=1, high=MAX_AGENTS, doc="team size")
    steps: int = param(600, "ticks", low=1, high=MAX_STEPS, doc="mission length in ticks (one paper time step each)")
    seed: int = param(0, low=0, doc="trial seed: start poses, sampled points, planner randomness")
    # the quantities the mission's parts share are declared once, where their owner keeps them
    tick: float = same_as(MissionSpec, "tick")
    timestep: float = same_as(MissionSpec, "timestep")
    altitude: float = same_as(SensingSpec, "altitude")
    band: float = same_as(SensingSpec, "band")
    max_tilt_deg: float = same_as(SensingSpec, "max_tilt_deg")
    fov_deg: float = same_as(SensingSpec, "fov_deg")
    clearance: float = same_as(MissionSpec, "clearance")
    points: int = param(10000, low=1, high=MAX_POINTS, doc="ground points sampled over the free ground")
    log_every: int = param(10, "ticks", low=1, doc="ticks between rows of timeseries.csv")
    separation: bool = param(True, doc="the planners' drone-drone separation layer")
    planner_options: tuple[tuple[str, Any], ...] = param((), kind="any",
                                                          doc="extra planner options, (key, value) pairs")
    gains: str | None = param(None, optional=True, kind="str",
                              doc="controller gains TOML; none: the shipped assets/gains.toml")
    climb_scale: float = param(1.0, low=0.0, low_open=True, high=4.0,
                               doc="multiplies the gains' climb and descent rate limits (the controller flies "
                                   "them, the planners plan with them)")
    intruders: bool = param(False, doc="sample intruders against the run's visit history (eval/intruders.py)")
    intruder_count: int = param(10000, low=1, high=1_000_000, doc="intruders sampled per strategy and dwell")
    intruder_dwells: str = param("10,30,60", "s", doc="intruder dwell times, comma separated, each > 0")
    intruder_strategies: str = param("random,informed,timing",
                                     doc="intruder strategies, comma separated: random, informed, timing")
    intruder_walk_speed: float | None = param(None, "m/s", low=0.0, low_open=True, high=20.0, optional=True,
                                              kind="float",
                                              doc="none: an intruder appears at its point; else it walks there")
    # the air and the estimator (urbansim.disturbance), all off by default, declared where they live
    wind_speed: float = same_as(DisturbanceSpec, "wind_speed")
    wind_direction_deg: float = same_as(DisturbanceSpec, "wind_direction_deg")
    turbulence: str = same_as(DisturbanceSpec, "turbulence")
    gusts: bool = same_as(DisturbanceSpec, "gusts")
    gust_speed: float = same_as(DisturbanceSpec, "gust_speed")
    gust_interval: float = same_as(DisturbanceSpec, "gust_interval")
    estimation_noise: bool = same_as(DisturbanceSpec, "estimation_noise")
    downwash: bool = same_as(DisturbanceSpec, "downwash")
    ground_effect: bool = same_as(DisturbanceSpec, "ground_effect")

    def check(self) -> None:
        if not isinstance(self.planner_options, tuple) or not all(
                isinstance(p, tuple) and len(p) == 2 and isinstance(p[0], str) for p in self.planner_options):
            raise ConfigError("planner_options", f"must be (key, value) pairs, got {self.planner_options!r}")
        if "separation" in dict(self.planner_options):
            raise ConfigError("planner_options.separation", "is set by MissionConfig.separation (--no-separation); "
                                                            "give it there, once")
        self.sensing()  # the sensing rules check each other (band below the altitude, ...)
        self.intruder_config()
        self.disturbance()
        steps_per_tick(self.tick, self.timestep)
        from urbansim.citygen import PRESETS

        if self.city not in PRESETS and self.city_seed != 0:
            raise ConfigError("city_seed", f"seeds a preset's map; {self.city!r} is a city file, whose map is "
                                           f"fixed: leave city_seed at 0, got {self.city_seed}")
        if self.city not in PRESETS and self.height_profile is not None:
            raise ConfigError("height_profile", f"shapes a preset's heights; {self.city!r} is a city file, whose "
                                                f"heights are fixed: leave height_profile unset")

    def intruder_config(self) -> IntruderConfig:
        return IntruderConfig(count=self.intruder_count, dwells=self.intruder_dwells,
                              strategies=self.intruder_strategies, walk_speed=self.intruder_walk_speed,
                              seed=self.seed).validate()

    def disturbance(self) -> DisturbanceSpec:
        return DisturbanceSpec(wind_speed=self.wind_speed, wind_direction_deg=self.wind_direction_deg,
                               turbulence=self.turbulence, gusts=self.gusts, gust_speed=self.gust_speed,
                               gust_interval=self.gust_interval, estimation_noise=self.estimation_noise,
                               downwash=self.downwash, ground_effect=self.ground_effect).validate()

    def sensing(self) -> SensingSpec:
        return SensingSpec(altitude=self.altitude, band=self.band, max_tilt_deg=self.max_tilt_deg,
                           fov_deg=self.fov_deg).validate()

    def to_dict(self) -> dict[str, Any]:
        data = super().to_dict()
        data["planner_options"] = {k: v for k, v in self.planner_options}
        return data

    @classmethod
    def from_dict(cls, data: Any, where: str = "config") -> "MissionConfig":
        if isinstance(data, dict) and "planner_options" in data:
            options = data["planner_options"]
            if not isinstance(options, dict):
                raise ConfigError(f"{where}.planner_options", f"must be a table of key = value, got {options!r}")
            data = {**data, "planner_options": tuple(sorted(options.items()))}
        return super().from_dict(data, where)


@dataclass
class MissionResult:
    """What a mission produced: its config, final metrics and time series."""

    config: MissionConfig
    metrics: dict[str, Any]
    timeseries: list[dict[str, float]]
    wall_time: float               # s
    stage_times: dict[str, float] | None = None  # s per stage, when profiled
    mujoco_warnings: dict[str, Any] | None = None  # MuJoCo's warning counts and texts (urbansim.sim)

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
            "mujoco_warnings": self.mujoco_warnings or {"counts": {}, "texts": []},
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


def parse_planner_options(pairs: Sequence[str]) -> tuple[tuple[str, object], ...]:
    """KEY=VALUE strings to config overrides; values read as JSON (numbers, true/false)."""
    options = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key.strip():
            raise ConfigError("--planner-option", f"must look like KEY=VALUE, got {pair!r}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        options[key.strip()] = value
    return tuple(sorted(options.items()))


def city_label(config: MissionConfig) -> str:
    """The preset and its map seed, or the city file."""
    from urbansim.citygen import PRESETS

    return f"{config.city} (map seed {config.city_seed})" if config.city in PRESETS else config.city


def load_city(city: str, seed: int, height_profile: str | None = None) -> City:
    """A preset by name (drawn with `height_profile`, none: its own), a city JSON file by path,
    or a footprint file (`.osm`, `.geojson`) imported with `urbansim.realcity`'s default options."""
    from urbansim.citygen import PRESETS, preset_city
    from urbansim.realcity import IMPORT_SUFFIXES, import_city, is_geojson

    if city in PRESETS:
        return preset_city(city, seed, height_profile)
    path = Path(city)
    is_file = path.suffix.lower() in IMPORT_SUFFIXES or path.suffix == ".json" or path.exists()
    if is_file and height_profile is not None:
        raise ConfigError("height_profile", f"shapes a preset's heights; {city!r} is a city file, whose "
                                            f"heights are fixed: leave height_profile unset")
    if path.suffix.lower() in IMPORT_SUFFIXES:
        return import_city(path).city
    if path.suffix == ".json" or path.exists():
        try:
            return City.load(path)
        except ConfigError:
            if is_geojson(path):  # footprints saved as .json (Overpass turbo's export does)
                return import_city(path).city
            raise
    known = ", ".join(PRESETS.names())
    raise ConfigError("city", f"{city!r} is neither a preset ({known}) nor a city file (.json, .osm, .geojson)")


@dataclass
class Mission:
    """A built, not yet flown, mission: world, planner, controller, sensor and metrics."""

    config: MissionConfig
    spec: MissionSpec
    world: World
    planner: LayeredPlanner
    simulation: Simulation
    metrics: CoverageMetrics
    guard: TargetGuard


def mission_gains(config: MissionConfig) -> ControllerGains:
    """The gains the mission's controller flies: its gains file, with the climb and descent
    rate limits scaled by `climb_scale`. The planners read these limits from the spec, which
    takes them from these gains (`mission_spec`), so the rates have this one source."""
    from controllers import load_gains

    gains = load_gains(config.gains)
    if config.climb_scale != 1.0:
        gains = gains.replace(climb_rate=round(config.climb_scale * gains.climb_rate, 6),
                              descent_rate=round(config.climb_scale * gains.descent_rate, 6))
    return gains


def mission_spec(config: MissionConfig, city: City, gains: ControllerGains) -> MissionSpec:
    """The one owner of every quantity the mission's parts share, from its config, its
    city and the gains its controller flies (whose limits the planners plan with)."""
    return MissionSpec(city=city, tick=config.tick, timestep=config.timestep, sensing=config.sensing(),
                       clearance=config.clearance, limits=gains.flight_limits(),
                       disturbance=config.disturbance())


def build_mission(config: MissionConfig, observers: Sequence[Any] = (), profile: bool = False) -> Mission:
    """Assemble everything a mission needs; raises ConfigError for bad input."""
    from controllers import CascadeController, TargetGuard
    from eval.metrics import CoverageMetrics
    from planners import make_planner
    from urbansim.sensing import DownwardCamera, sample_ground_points

    config.validate()
    city = load_city(config.city, config.city_seed, config.height_profile)
    gains = mission_gains(config)
    spec = mission_spec(config, city, gains)
    planner = make_planner(config.planner, separation=config.separation, **dict(config.planner_options))
    planner.config.check_spec(spec)  # options that contradict the mission fail before any work
    world = build_world(spec, WorldConfig(n_agents=config.agents, seed=config.seed))
    seeds = np.random.SeedSequence([config.seed, 0xC0FE])
    points_seed, planner_seed = seeds.spawn(2)
    points = sample_ground_points(city, config.points, np.random.default_rng(points_seed))
    camera = DownwardCamera(spec, points)
    metrics = CoverageMetrics(points, spec, n_agents=config.agents, log_every=config.log_every,
                              start_positions=world.start_positions)
    guard = TargetGuard(spec)
    controller = CascadeController(gains=gains, guard=guard)
    simulation = Simulation(world, planner, controller, rng=np.random.default_rng(planner_seed),
                            sensor=camera, observers=[metrics, *observers], profile=profile)
    return Mission(config, spec, world, planner, simulation, metrics, guard)


def final_metrics(mission: Mission, planner_report: bool = True) -> dict[str, Any]:
    """The mission's metrics so far, as metrics.json holds them: the metrics' final values,
    every failure, what the planner planned (when it says) and the targets the controller's
    guard had to move (never silent)."""
    metrics = mission.metrics.final()
    metrics["failures"] = [asdict(f) for f in mission.simulation.failures]
    report = mission.planner.report() if planner_report else {}
    if report:  # e.g. the lawnmower cycle's share in the band
        metrics["planner_report"] = report
    metrics["target_clips"] = int(mission.guard.clipped.sum())
    return metrics


def run_mission(config: MissionConfig, out_dir: str | Path | None = None,
                progress: Callable[[int, float], None] | None = None,
                observers: Sequence[Any] = (), profile: bool = False,
                log: LogConfig | None = None, log_path: str | Path | None = None) -> MissionResult:
    """Fly `config` to the end; write metrics.json and timeseries.csv into `out_dir` if given.

    `progress(ticks_done, wall_seconds)` is called after every tick. With `out_dir`, the
    mission figure (map, paths, coverage over time) is written beside the metrics, and the
    flight is streamed into `out_dir/run.mcap` (`eval.logs`) unless `log.log` is off;
    `log_path` names the log file instead (a sweep's staging folder, say).

    `out_dir` has one commit point (`open_out_dir`): everything is written into a staging
    folder beside it, which replaces `out_dir` whole when the run has finished. A run that
    fails or is stopped leaves nothing; a SIGKILLed one leaves only the hidden staging folder
    `.NAME.writing` with its flight log so far, which the next run on `out_dir` removes.
    """
    from eval.logs import LOG_FILE, LogConfig, MissionLog
    from eval.plots import TrajectoryRecorder

    log = LogConfig() if log is None else log.validate()
    recorder = TrajectoryRecorder(every=max(1, config.steps // MAX_TRAJECTORY_SAMPLES))
    extra = [*observers, recorder] if out_dir is not None else list(observers)
    visits = VisitRecorder(config.points) if config.intruders else None
    if visits is not None:
        extra.append(visits)
    in_folder = log_path is None and out_dir is not None and log.log
    # the log's path is set once the output folder is claimed: it streams into the staging folder
    logger = MissionLog(log_path, log) if (log_path is not None or in_folder) else None
    mission = build_mission(config, extra + ([logger] if logger is not None else []), profile=profile)
    if logger is not None:
        log.check_map(mission.world.city.extent)  # bad input: before the output folder is claimed
    folder = open_out_dir(out_dir) if out_dir is not None else None   # bad input first, then the folder
    out = folder.staging if folder is not None else None
    if in_folder:
        logger.path = out / LOG_FILE
    try:
        result = _fly(mission, config, progress, logger, log_path if not in_folder else out / LOG_FILE, visits)
        if out is not None:
            from eval.plots import plot_mission

            c, metrics = config, result.metrics
            plot_mission(out / FIGURE_FILE, mission.world.city, mission.metrics.points,
                         mission.metrics.per_point()["visits"], recorder.trajectories(), result.timeseries,
                         title=f"{c.planner}, {c.agents} drones, {city_label(c)}, "
                               f"{c.steps * c.tick:.0f} s: {metrics['coverage_percent']:.1f}% covered")
            write_result(result, out)
            folder.commit()   # the one commit point: every file appears now, or none did
    finally:
        if folder is not None and not folder.committed:
            folder.abort()
    return result


def _fly(mission: Mission, config: MissionConfig, progress: Callable[[int, float], None] | None,
         logger: Any, log_path: Path | None, visits: VisitRecorder | None) -> MissionResult:
    """Fly the built mission to its last tick and collect its result."""
    sim = mission.simulation
    sim.reset()
    if logger is not None:
        logger.start(mission, {"versions": json.dumps(versions())})
    try:
        start = time.perf_counter()
        for k in range(config.steps):
            sim.step(last=k == config.steps - 1)   # drones still down at the end fail in the last tick
            if progress is not None:
                progress(sim.ticks, time.perf_counter() - start)
        wall = time.perf_counter() - start
        series = mission.metrics.timeseries
        if not series or series[-1]["ticks"] != sim.ticks:  # the series always ends at the last tick
            series.append(mission.metrics.row())
        metrics = final_metrics(mission)
        if visits is not None:
            metrics["intruders"] = evaluate_intruders(visits.history(), mission.metrics.points, config.tick,
                                                      config.intruder_config(), mission.world.city)
    except ConfigError:
        if logger is not None:  # bad input (an outside planner breaking its contract): no flight to keep
            logger.close()
            Path(log_path).unlink(missing_ok=True)
        raise
    except BaseException:
        if logger is not None:
            logger.close()  # what was flown stays readable (a sweep's staging folder keeps it)
        raise
    if logger is not None:
        logger.close(metrics)
    return MissionResult(config=config, metrics=metrics, timeseries=list(mission.metrics.timeseries),
                         wall_time=wall, stage_times=None if sim.times is None else sim.times.as_dict(),
                         mujoco_warnings={"counts": dict(sim.warnings), "texts": list(sim.warning_texts)})


RESULT_FILES = (METRICS_FILE, TIMESERIES_FILE, FIGURE_FILE, "run.mcap")


def open_out_dir(out_dir: str | Path, owned: tuple[str, ...] = RESULT_FILES) -> OutputFolder:
    """Claim `out_dir` for one run (`urbansim.atomic.OutputFolder`): its files are written
    into the staging folder this opens and appear together at `commit()`, or not at all.

    Bad or busy folders are ConfigErrors: one that is not a folder, one holding files no
    run wrote, one another live run is writing, one that cannot be written."""
    if not str(out_dir).strip():
        raise ConfigError("out", "must name a folder, got an empty path")
    folder = OutputFolder(out_dir, owned=owned)
    try:
        folder.open()
    except FolderInUse as exc:
        raise ConfigError("out", str(exc)) from None
    except (FileExistsError, NotADirectoryError) as exc:
        raise ConfigError("out", str(exc)) from None
    except OSError as exc:
        raise ConfigError("out", f"cannot write to {str(out_dir)!r}: {exc.strerror or exc}") from None
    return folder


def prepare_out_dir(out_dir: str | Path) -> Path:
    """Create `out_dir` and prove it is writable before any work is done."""
    if not str(out_dir).strip():
        raise ConfigError("out", "must name a folder, got an empty path")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".probe"):
            pass
    except OSError as exc:
        raise ConfigError("out", f"cannot write to {str(out)!r}: {exc.strerror or exc}") from None
    return out


def write_result(result: MissionResult, out: Path) -> None:
    """Write the time series and metrics into `out` (a staging folder: see `open_out_dir`)."""
    _test_pause("URBANSIM_TEST_PAUSE_WRITES")
    write_atomic(out / TIMESERIES_FILE, result.timeseries_csv())
    _test_pause("URBANSIM_TEST_PAUSE_WRITES")
    # metrics.json last: its presence marks a complete run
    write_atomic(out / METRICS_FILE, result.to_json())
    _test_pause("URBANSIM_TEST_PAUSE_WRITES")


def _test_pause(variable: str) -> None:
    """Test-only: sleep the seconds `variable` names, to widen the window a kill test aims at."""
    import os

    seconds = os.environ.get(variable)
    if seconds:
        time.sleep(float(seconds))
