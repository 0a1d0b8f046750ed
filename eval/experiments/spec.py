"""The experiment file: a grid of missions in TOML, checked whole before anything runs.

    name = "paper"
    cities = ["tall-dense", "cities/my_city.json"]   # presets, or city JSON files (relative to this file)
    planners = ["lawnmower", "ergodic"]
    agents = { from = 2, to = 25 }                   # or a list: [2, 5, 10]
    trials = 3                                        # trial seeds derived from `seed`
    seed = 0
    steps = 15000

    [set]                                             # any MissionConfig field, for the whole grid
    points = 10000
    planner_options = { overlap = 0.2 }

    [[override]]                                      # the same, for a named part of the grid
    where = { planner = "lawnmower", agents = [2, 3] }
    set = { planner_options = { overlap = 0.3 } }

    [axis]                                            # optional: one more field varied
    field = "planner_options.K"                       # a MissionConfig field or planner_options.KEY
    values = [8, 10, 12]

    [[axes]]                                          # or: several fields, one at a time
    field = "altitude"                                # the first value is the baseline
    values = [4.0, 6.0, 8.0]
    [[axes]]
    field = "clearance"
    values = [2.0, 1.0]

With `[[axes]]` each axis is varied with every other axis at its baseline (its first value);
the run with every axis at its baseline belongs to each axis and is flown once (runs are
named by the hash of their config, and a config is flown once). A field an axis varies
cannot also be given in `[set]` or an override.

Every run's full `MissionConfig` is built and validated here, every city loaded, every
gains file read and every planner configured, so bad input fails before any run starts.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from eval.mission import MissionConfig, load_city, mission_gains, mission_spec
from urbansim.config import check_value
from urbansim.errors import ConfigError
from urbansim.world import MAX_AGENTS
from urbansim.limits import parse_toml, read_text

TOP_KEYS = ("name", "description", "cities", "planners", "agents", "trials", "seed", "steps", "set",
            "override", "axis", "axes")
GRID_FIELDS = ("city", "planner", "agents", "seed")   # decided by the grid, never by `set`
WHERE_KEYS = ("city", "planner", "agents", "trial")
RUN_FORMAT = "urbansim.sweep-run/1"
MAX_RUNS = 100_000   # missions in one experiment's grid


@dataclass(frozen=True)
class Run:
    """One mission of the grid: its labels, its full config and the hash that names its folder."""

    city: str          # as written in the experiment file (a preset name or the file's name)
    planner: str
    agents: int
    trial: int
    axis_value: Any    # None without an axis
    config: MissionConfig
    run_id: str
    axis_labels: tuple[tuple[str, Any], ...] = ()   # with [[axes]]: every axis field and its value

    def labels(self, axis_field: str | None) -> dict[str, Any]:
        out = {"run_id": self.run_id, "city": self.city, "planner": self.planner, "agents": self.agents,
               "trial": self.trial}
        if axis_field is not None:
            out[axis_field] = self.axis_value
        out.update(self.axis_labels)
        return out


@dataclass(frozen=True)
class Experiment:
    name: str
    description: str
    source: str                   # the TOML text, copied beside the results
    axis_field: str | None
    runs: tuple[Run, ...]
    axes: tuple[tuple[str, tuple[Any, ...]], ...] = ()   # [[axes]]: (field, values), values[0] the baseline

    @property
    def planners(self) -> list[str]:
        return list(dict.fromkeys(r.planner for r in self.runs))

    @property
    def cities(self) -> list[str]:
        return list(dict.fromkeys(r.city for r in self.runs))


def trial_seed(base: int, trial: int) -> int:
    """The seed of trial `trial`: drawn from `base`, the same for every planner, city and n, so
    that planners are compared on the same start poses and ground points."""
    return int(np.random.SeedSequence([base, trial]).generate_state(1, dtype=np.uint32)[0] >> 1)


def load_experiment(path: str | Path) -> Experiment:
    """Read and check an experiment file; raises ConfigError naming the offending key."""
    path = Path(path)
    text = read_text(path, "experiment file")
    data = parse_toml(text, str(path))
    return build_experiment(data, base_dir=path.resolve().parent, source=text,
                            default_name=path.stem)


def build_experiment(data: dict[str, Any], base_dir: Path, source: str = "",
                     default_name: str = "experiment") -> Experiment:
    unknown = sorted(set(data) - set(TOP_KEYS))
    if unknown:
        raise ConfigError(unknown[0], f"unknown key in the experiment file; allowed: {', '.join(TOP_KEYS)}")
    name = _typed(data.get("name", default_name), str, "name")
    description = _typed(data.get("description", ""), str, "description")
    cities = _names(data, "cities")
    planners = _names(data, "planners")
    agents = _agents(data.get("agents"))
    trials = _whole(data.get("trials", 1), "trials", 1)
    base_seed = _whole(data.get("seed", 0), "seed", 0)
    steps = data.get("steps")
    grid_set: dict[str, Any] = {}
    if steps is not None:
        grid_set["steps"] = steps
    grid_set.update(_set_table(data.get("set", {}), "set"))
    axis_field, axis_values = _axis(data.get("axis"))
    axes = _axes(data.get("axes"), axis_field, grid_set)
    axis_fields = tuple(f for f, _ in axes)
    overrides = _overrides(data.get("override", []), WHERE_KEYS + ((axis_field,) if axis_field else ()) + axis_fields)
    for where, changes, i in overrides:
        for f in axis_fields:
            if _sets(changes, f):
                raise ConfigError(f"override[{i}].set.{f}", f"is varied by [[axes]]; its baseline is the axis's "
                                                            "first value")
    points = len(axis_values) * (1 + sum(len(values) - 1 for _, values in axes))
    planned = len(cities) * len(planners) * len(agents) * trials * points
    if planned > MAX_RUNS:  # before one config is built: a typo in `trials` must not take the machine
        raise ConfigError("experiment", f"the grid holds {planned} runs ({len(cities)} cities x {len(planners)} "
                                        f"planners x {len(agents)} team sizes x {trials} trials x "
                                        f"{points} axis points); at most {MAX_RUNS}")

    from planners import resolve
    for i, planner in enumerate(planners):
        try:
            resolve(planner)
        except ConfigError as exc:
            raise ConfigError(f"planners[{i}]", exc.detail) from None
    city_refs = [_city_ref(c, base_dir, f"cities[{i}]") for i, c in enumerate(cities)]

    runs: list[Run] = []
    seen: set[str] = set()
    checked: dict[tuple, None] = {}
    for city_label, city_ref in zip(cities, city_refs):
        for planner in planners:
            for n in agents:
                for trial in range(trials):
                    for axis_value in axis_values:
                        for point in _one_at_a_time(axes):
                            labels = {"city": city_label, "planner": planner, "agents": n, "trial": trial}
                            if axis_field is not None:
                                labels[axis_field] = axis_value
                            labels.update(point)
                            values: dict[str, Any] = {"city": city_ref, "planner": planner, "agents": n,
                                                      "seed": trial_seed(base_seed, trial)}
                            _apply(values, grid_set)
                            for where, changes, _ in overrides:
                                if _matches(where, labels):
                                    _apply(values, changes)
                            for f, v in ([(axis_field, axis_value)] if axis_field is not None else []) + list(point):
                                _apply(values, _set_table({f.split(".")[0]: _axis_entry(f, v)}, "axis"))
                            config = _config(values, base_dir)
                            rid = run_id(config)
                            if rid in seen:   # e.g. the baseline of every axis: flown once
                                continue
                            seen.add(rid)
                            _check_once(config, checked)
                            runs.append(Run(city_label, planner, n, trial, axis_value, config, rid,
                                            tuple(point)))
    for where, _, i in overrides:
        if not any(_matches(where, r.labels(axis_field)) for r in runs):
            raise ConfigError(f"override[{i}].where", f"matches no run of the grid: {where}")
    if not runs:
        raise ConfigError("experiment", "the grid is empty")
    return Experiment(name, description, source, axis_field, tuple(runs), axes)


def run_id(config: MissionConfig) -> str:
    """A hash of everything that decides the run's outcome: its config, and the contents of
    the city and gains files it names, so that an edited file is a new run."""
    doc = {"format": RUN_FORMAT, "config": config.to_dict()}
    for name in ("city", "gains"):
        value = getattr(config, name, None)
        if isinstance(value, str) and Path(value).is_file():
            doc[f"{name}_sha256"] = hashlib.sha256(Path(value).read_bytes()).hexdigest()
    text = json.dumps(doc, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# -- pieces ------------------------------------------------------------------------------
def _typed(value: Any, kind: type, field: str) -> Any:
    if not isinstance(value, kind) or (kind is not bool and isinstance(value, bool)):
        raise ConfigError(field, f"must be a {kind.__name__}, got {value!r}")
    return value


def _whole(value: Any, field: str, low: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < low:
        raise ConfigError(field, f"must be a whole number >= {low}, got {value!r}")
    return value


def _names(data: dict[str, Any], key: str) -> list[str]:
    if key not in data:
        raise ConfigError(key, "is required: a list of names")
    value = data[key]
    if not isinstance(value, list) or not value:
        raise ConfigError(key, f"must be a non-empty list of names, got {value!r}")
    for i, item in enumerate(value):
        _typed(item, str, f"{key}[{i}]")
    if len(set(value)) != len(value):
        raise ConfigError(key, f"lists a name twice: {value!r}")
    return value


def _agents(value: Any) -> list[int]:
    if value is None:
        raise ConfigError("agents", "is required: a list of team sizes, or {from = A, to = B}")
    if isinstance(value, dict):
        unknown = sorted(set(value) - {"from", "to", "step"})
        if unknown:
            raise ConfigError(f"agents.{unknown[0]}", "unknown key; allowed: from, to, step")
        if "from" not in value or "to" not in value:
            raise ConfigError("agents", "a range needs both `from` and `to`")
        low = _whole(value["from"], "agents.from", 1)
        high = _whole(value["to"], "agents.to", 1)
        if high > MAX_AGENTS:  # before the range is made
            raise ConfigError("agents.to", f"must be a whole number in [1, {MAX_AGENTS}], got {high}")
        step = _whole(value.get("step", 1), "agents.step", 1)
        sizes = list(range(low, high + 1, step))
    elif isinstance(value, list):
        sizes = [_whole(v, f"agents[{i}]", 1) for i, v in enumerate(value)]
    else:
        raise ConfigError("agents", f"must be a list of team sizes or {{from, to}}, got {value!r}")
    if not sizes:
        raise ConfigError("agents", f"gives no team size: {value!r}")
    if len(set(sizes)) != len(sizes):
        raise ConfigError("agents", f"lists a team size twice: {value!r}")
    return sizes


def _field_meta() -> dict[str, dict[str, Any]]:
    """MissionConfig's declared fields and their metadata (urbansim.config)."""
    return {f.name: dict(f.metadata) for f in MissionConfig.declared()}


def _set_table(table: Any, where: str) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise ConfigError(where, f"must be a table of MissionConfig fields, got {table!r}")
    meta = _field_meta()
    out = {}
    for key, value in table.items():
        field = f"{where}.{key}"
        if key not in meta:
            raise ConfigError(field, f"unknown field; allowed: {', '.join(sorted(meta))}")
        if key in GRID_FIELDS:
            raise ConfigError(field, "is set by the grid (cities, planners, agents, trials and seed)")
        if key == "planner_options":
            if not isinstance(value, dict):
                raise ConfigError(field, f"must be a table of planner options, got {value!r}")
        else:
            check_value(field, value, meta[key])
        out[key] = value
    return out


def _overrides(value: Any, where_keys: tuple[str, ...]) -> list[tuple[dict[str, Any], dict[str, Any], int]]:
    if not isinstance(value, list):
        raise ConfigError("override", "must be an array of tables: [[override]] where = {...} set = {...}")
    out = []
    for i, entry in enumerate(value):
        if not isinstance(entry, dict):
            raise ConfigError(f"override[{i}]", f"must be a table, got {entry!r}")
        unknown = sorted(set(entry) - {"where", "set"})
        if unknown:
            raise ConfigError(f"override[{i}].{unknown[0]}", "unknown key; allowed: where, set")
        where = entry.get("where", {})
        if not isinstance(where, dict):
            raise ConfigError(f"override[{i}].where", f"must be a table, got {where!r}")
        for key in where:
            if key not in where_keys:
                raise ConfigError(f"override[{i}].where.{key}", f"unknown key; allowed: {', '.join(where_keys)}")
        if "set" not in entry:
            raise ConfigError(f"override[{i}].set", "is required: the fields to change")
        out.append((where, _set_table(entry["set"], f"override[{i}].set"), i))
    return out


def _axis(value: Any, where: str = "axis") -> tuple[str | None, list[Any]]:
    if value is None:
        return None, [None]
    if not isinstance(value, dict):
        raise ConfigError(where, f"must be a table with `field` and `values`, got {value!r}")
    unknown = sorted(set(value) - {"field", "values"})
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}", "unknown key; allowed: field, values")
    field = _typed(value.get("field"), str, f"{where}.field")
    values = value.get("values")
    if not isinstance(values, list) or not values:
        raise ConfigError(f"{where}.values", f"must be a non-empty list, got {values!r}")
    head, _, option = field.partition(".")
    hints = _field_meta()
    if head not in hints or (option and head != "planner_options") or (head == "planner_options" and not option):
        raise ConfigError(f"{where}.field", f"must be a MissionConfig field ({', '.join(sorted(hints))}) "
                                            f"or planner_options.KEY, got {field!r}")
    if head in GRID_FIELDS:
        raise ConfigError(f"{where}.field", f"{head!r} is already an axis of the grid")
    if field in WHERE_KEYS:
        raise ConfigError(f"{where}.field", f"{field!r} is a grid label")
    return field, values


def _axes(value: Any, axis_field: str | None, grid_set: dict[str, Any]) -> tuple[tuple[str, tuple[Any, ...]], ...]:
    """[[axes]]: (field, values) per axis, each value checked against its field."""
    if value is None:
        return ()
    if axis_field is not None:
        raise ConfigError("axes", "give either one [axis] or [[axes]], not both")
    if not isinstance(value, list) or not value:
        raise ConfigError("axes", "must be an array of tables: [[axes]] field = \"...\" values = [...]")
    out: list[tuple[str, tuple[Any, ...]]] = []
    meta = _field_meta()
    for i, entry in enumerate(value):
        where = f"axes[{i}]"
        field, values = _axis(entry, where)
        assert field is not None
        if any(field == f for f, _ in out):
            raise ConfigError(f"{where}.field", f"{field!r} is varied by an earlier axis")
        if len(values) < 2:
            raise ConfigError(f"{where}.values", f"needs a baseline and at least one other value, got {values!r}")
        head = field.partition(".")[0]
        for k, v in enumerate(values):
            if head != "planner_options":
                check_value(f"{where}.values[{k}]", v, meta[head])
            if any(_same(v, w) for w in values[:k]):
                raise ConfigError(f"{where}.values", f"lists {v!r} twice")
        if _sets(grid_set, field):
            raise ConfigError(f"set.{field}", f"is varied by {where}; its baseline is the axis's first value, "
                                              f"{values[0]!r}")
        out.append((field, tuple(values)))
    return tuple(out)


def _one_at_a_time(axes: tuple[tuple[str, tuple[Any, ...]], ...]) -> list[tuple[tuple[str, Any], ...]]:
    """Every axis at its baseline, then each other value of each axis with the rest at theirs."""
    if not axes:
        return [()]
    baseline = tuple((f, values[0]) for f, values in axes)
    points = [baseline]
    for i, (_, values) in enumerate(axes):
        for v in values[1:]:
            points.append(tuple((f, v if j == i else b) for j, (f, b) in enumerate(baseline)))
    return points


def _sets(table: dict[str, Any], field: str) -> bool:
    head, _, option = field.partition(".")
    return option in table.get("planner_options", {}) if option else head in table


def _same(a: Any, b: Any) -> bool:
    return type(a) is type(b) and a == b or (isinstance(a, (int, float)) and isinstance(b, (int, float))
                                             and not isinstance(a, bool) and not isinstance(b, bool) and a == b)


def _axis_entry(field: str, value: Any) -> Any:
    head, _, option = field.partition(".")
    return {option: value} if option else value


def _matches(where: dict[str, Any], labels: dict[str, Any]) -> bool:
    for key, wanted in where.items():
        allowed = wanted if isinstance(wanted, list) else [wanted]
        if labels.get(key) not in allowed:
            return False
    return True


def _apply(values: dict[str, Any], changes: dict[str, Any]) -> None:
    for key, value in changes.items():
        if key == "planner_options":
            values["planner_options"] = {**values.get("planner_options", {}), **value}
        else:
            values[key] = value


def _city_ref(city: str, base_dir: Path, field: str) -> str:
    from urbansim.citygen import PRESETS

    if city in PRESETS:
        return city
    path = Path(city)
    if not path.is_absolute():
        path = base_dir / path
    if path.suffix != ".json" and not path.exists():
        raise ConfigError(field, f"{city!r} is neither a preset ({', '.join(PRESETS.names())}) "
                                 "nor a city JSON file")
    return str(path.resolve())


def _config(values: dict[str, Any], base_dir: Path) -> MissionConfig:
    gains = values.get("gains")
    if isinstance(gains, str) and not Path(gains).is_absolute():
        values["gains"] = str((base_dir / gains).resolve())
    config = MissionConfig.from_dict(values)
    config.validate()
    return config


def _check_once(config: MissionConfig, checked: dict[tuple, None]) -> None:
    """Load each distinct city and gains file, and configure each distinct planner, once."""
    from planners import planner_config

    city_key = ("city", config.city, config.city_seed, config.height_profile)
    if city_key not in checked:
        checked[city_key] = load_city(config.city, config.city_seed, config.height_profile)
    # what the planner is checked against: all but the team, the trial and the run length
    planner_key = ("planner", json.dumps({k: v for k, v in config.to_dict().items()
                                          if k not in ("agents", "seed", "steps", "points", "log_every")},
                                         sort_keys=True, default=str))
    if planner_key not in checked:
        spec = mission_spec(config, checked[city_key], mission_gains(config))
        planner_config(config.planner, separation=config.separation, **dict(config.planner_options)).check_spec(spec)
        checked[planner_key] = None


def describe_fields() -> list[str]:
    """The MissionConfig fields an experiment may set, for help texts."""
    return [f.name for f in fields(MissionConfig) if f.name not in GRID_FIELDS]
