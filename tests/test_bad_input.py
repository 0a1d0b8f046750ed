"""Every command refuses bad input the same way: one line, exit 2, nothing written.

One table of malformed inputs and faults across every command (`city`, `run`, `tune`,
`bench`, `sweep`, `gather`, `plot`, `report`, `log`, `render`, `figure`, `view`,
`check-planner`) and every file the project reads (city JSON, gains TOML, experiment TOML,
MCAP logs, a sweep folder's files). Each case runs the command line in-process inside a
fresh folder (its working directory, so a default output path lands there too) and checks:

* exit code 2;
* stderr is one line `urbansim: error: ...` naming the field or flag, the value and what is
  allowed (the case's `expect` substrings), and no traceback;
* the folder holds exactly what it held before: nothing created, changed or removed.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import pytest

from eval.cli import main
from urbansim.city import MAX_CITY_BUILDINGS, MAX_CITY_EXTENT
from urbansim.limits import MAX_INPUT_BYTES, MAX_NESTING

NOT_UTF8 = b"\xff\xfe\xfa not text \xe9\xe8"
DEEP_JSON = "[" * 100_000 + "]" * 100_000
DEEP_TOML = "a = " + "[" * 100_000 + "]" * 100_000 + "\n"
DEEP_TOML_TABLES = "a = " + "{ b = " * 50_000 + "1" + " }" * 50_000 + "\n"
# nested beyond the bound, though shallow enough for the parsers: the bound refuses it
NESTED_JSON = json.dumps({"extent": [30, 30], "buildings": [], "name": "x",
                          "params": functools.reduce(lambda inner, _: {"k": inner}, range(MAX_NESTING + 5), {})})


def square(x0: float, y0: float, side: float) -> list[list[float]]:
    return [[x0, y0], [x0 + side, y0], [x0 + side, y0 + side], [x0, y0 + side]]


def circle(vertices: int, centre: float = 20.0, radius: float = 10.0) -> list[list[float]]:
    """A convex, counter-clockwise footprint of `vertices` corners."""
    step = 2 * math.pi / vertices
    return [[centre + radius * math.cos(k * step), centre + radius * math.sin(k * step)] for k in range(vertices)]


def city_json(buildings: list[dict] | None = None, extent: Any = (40.0, 40.0), **extra: Any) -> str:
    doc = {"format": "urbansim.city/1", "name": "t", "extent": list(extent) if isinstance(extent, tuple) else extent,
           "buildings": [{"footprint": square(5, 5, 6), "height": 9.0}] if buildings is None else buildings}
    doc.update(extra)
    return json.dumps(doc)


def many_buildings(count: int) -> str:
    """`count` 1 m squares on a 3 m pitch, compact JSON (302,500 of them fit a 1650 m map)."""
    side = int(count ** 0.5)
    rows = [f'{{"footprint":[[{x},{y}],[{x + 1},{y}],[{x + 1},{y + 1}],[{x},{y + 1}]],"height":5}}'
            for x in range(1, 3 * side, 3) for y in range(1, 3 * side, 3)]
    return f'{{"extent":[{3 * side + 1},{3 * side + 1}],"buildings":[{",".join(rows)}]}}'


GAINS_OK = "[attitude]\nroll_p = 8.0\n"
EXPERIMENT = """name = "t"
cities = ["tall-dense"]
planners = ["ergodic"]
agents = [2]
steps = 5
"""


def experiment(**replace: str) -> str:
    """The small experiment above with some top-level lines replaced (key = TOML value)."""
    lines = dict(line.split(" = ", 1) for line in EXPERIMENT.strip().splitlines())
    lines.update(replace)
    return "".join(f"{k} = {v}\n" for k, v in lines.items() if v is not None)


@functools.lru_cache(maxsize=1)
def good_log() -> bytes:
    """A short run's flight log (two drones, 20 ticks), flown once for every log case."""
    from eval.logs import LOG_FILE
    from eval.mission import MissionConfig, run_mission

    with tempfile.TemporaryDirectory() as folder:
        run_mission(MissionConfig(agents=2, steps=20, points=200, planner="lawnmower"), folder)
        return (Path(folder) / LOG_FILE).read_bytes()


def truncated_log() -> bytes:
    data = good_log()
    return data[: len(data) // 2]


def corrupted_log() -> bytes:
    data = bytearray(good_log())
    middle = len(data) // 2
    data[middle:middle + 64] = bytes(64)
    return bytes(data)


def sparse(size: int) -> Callable[[Path], None]:
    """A file of `size` bytes that takes no disk (a hole), so a size bound can be tried cheaply."""
    def make(path: Path) -> None:
        with open(path, "wb") as handle:
            handle.truncate(size)
    return make


def folder_named(*names: str) -> Callable[[Path], None]:
    """An output folder where each of `names` is already a folder, not a file."""
    def make(path: Path) -> None:
        for name in names:
            (path / name).mkdir(parents=True)
    return make


def sweep_folder(manifest: bytes | str | None = None, run_json: bytes | str | None = None,
                 metrics: bytes | str | None = None) -> Callable[[Path], None]:
    """A sweep folder with one finished run whose files are as given (None: left out)."""
    def make(path: Path) -> None:
        run = path / "runs" / "0123456789abcdef"
        run.mkdir(parents=True)
        for target, content in ((path / "sweep.json", manifest), (run / "run.json", run_json),
                                (run / "metrics.json", metrics)):
            if content is not None:
                target.write_bytes(content.encode() if isinstance(content, str) else content)
        (run / "timeseries.csv").write_text("ticks,coverage_percent\n1,0.0\n")
    return make


MANIFEST = json.dumps({"format": "urbansim.sweep/1", "name": "t", "axis": None, "runs": []})
RUN_JSON = json.dumps({"labels": {"run_id": "0123456789abcdef", "city": "tall-dense", "planner": "ergodic",
                                  "agents": 2, "trial": 0}})


@dataclass
class Case:
    """argv with {tmp} for the case's folder; `files` made there first (content, or a maker
    given the path); `expect`: substrings the one error line must hold."""

    id: str
    argv: list[str]
    expect: tuple[str, ...]
    files: dict[str, Any] = field(default_factory=dict)


def C(id: str, argv: str | list[str], *expect: str, **files: Any) -> Case:
    args = argv.split() if isinstance(argv, str) else argv
    return Case(id, args, expect, {name.replace("__", "/").replace("_DOT_", "."): v for name, v in files.items()})


# the folder's name on this machine stands in for {tmp}; /proc takes no new files, even from root
UNWRITABLE = "/proc/urbansim-cannot-write-here"

CASES = [
    # -- urbansim city --------------------------------------------------------------------------
    C("city-unknown-preset", "city --preset no-such-city", "preset", "no-such-city", "tall-dense"),
    C("city-agents-0", "city --agents 0", "agents", "0", "[1, 1000]"),
    C("city-agents-huge", "city --agents 5000", "agents", "5000", "[1, 1000]"),
    C("city-agents-not-a-number", "city --agents two", "--agents", "'two'", "whole number"),
    C("city-seed-negative", "city --seed -1", "--seed", "-1", ">= 0"),
    C("city-extent-negative", "city --extent -5 10", "extent", "-5", "2000"),
    C("city-extent-1e5", "city --extent 1e5 1e5", "extent", "100000", "2000"),
    C("city-extent-nan", "city --extent nan 50", "extent", "nan", "2000"),
    C("city-extent-inf", "city --extent inf 50", "extent", "inf", "2000"),
    C("city-extent-one-number", "city --extent 50", "--extent", "2 arguments"),
    C("city-buildings-0", "city --extent 50 50 --buildings 0", "n_buildings", "0", ">= 1"),
    C("city-buildings-negative", "city --extent 50 50 --buildings -3", "n_buildings", "-3", ">= 1"),
    C("city-buildings-too-many-for-map", "city --extent 20 20 --buildings 500", "buildings", "500", "at most"),
    C("city-buildings-302500", "city --extent 2000 2000 --buildings 302500", "buildings", "302500",
      str(MAX_CITY_BUILDINGS)),
    C("city-buildings-without-extent", "city --buildings 12", "--buildings", "--extent"),
    C("city-density-without-extent", "city --density 30", "--density", "--extent"),
    C("city-heights-without-extent", "city --heights 3 9", "--heights", "--extent"),
    C("city-preset-and-extent", "city --preset mixed --extent 60 60", "--preset", "not both"),
    C("city-bogus-preset-and-extent", "city --preset bogus --extent 60 60", "--preset", "not both"),
    C("city-buildings-and-density", "city --extent 60 60 --buildings 5 --density 3", "--density", "--buildings"),
    C("city-density-negative", "city --extent 60 60 --density -2", "density", "-2"),
    C("city-density-huge", "city --extent 60 60 --density 1e9", "density", "1e+09"),
    C("city-heights-reversed", "city --extent 60 60 --heights 9 3", "height_range", "9", "3"),
    C("city-heights-negative", "city --extent 60 60 --heights -1 10", "height_range", "-1"),
    C("city-street-too-narrow", "city --extent 60 60 --street-width 1", "street_width", "1", "4"),
    C("city-out-empty", ["city", "--out", ""], "--out", "empty path"),
    C("city-out-blank", ["city", "--out", "  "], "--out", "empty path"),
    C("city-out-under-a-file", "city --out {tmp}/file/sub", "--out", "file/sub", "not a folder",
      file="x"),
    C("city-out-unwritable", f"city --out {UNWRITABLE}", "--out", UNWRITABLE, "cannot write"),
    C("city-out-is-a-file", "city --out {tmp}/file", "--out", "file", "not a folder", file="x"),
    C("city-png-is-a-folder", "city --out {tmp}/o", "--out", "city.png", "folder",
      o=folder_named("city.png")),
    C("city-json-is-a-folder", "city --out {tmp}/o", "--out", "city.json", "folder",
      o=folder_named("city.json")),
    C("city-from-not-utf8", "city --from {tmp}/f.geojson", "f.geojson", "JSON", f_DOT_geojson=b"{" + NOT_UTF8),
    C("city-from-deeply-nested", "city --from {tmp}/f.geojson", "f.geojson", "nested", str(MAX_NESTING),
      f_DOT_geojson=DEEP_JSON),
    C("city-from-dev-zero", "city --from /dev/zero", "/dev/zero", "larger than 256 MiB"),
    C("city-from-xml-entities", "city --from {tmp}/f.osm", "f.osm", "refused",
      f_DOT_osm='<?xml version="1.0"?><!DOCTYPE osm [<!ENTITY a "aaaa"><!ENTITY b "&a;&a;&a;">]><osm>&b;</osm>'),
    C("city-from-and-preset", "city --from {tmp}/f.geojson --preset mixed", "--preset", "--from",
      f_DOT_geojson='{"type": "FeatureCollection", "features": []}'),
    # -- urbansim run: flags ------------------------------------------------------------------
    C("run-unknown-planner", "run --planner no-such-planner", "planner", "no-such-planner", "ergodic"),
    C("run-empty-planner", ["run", "--planner", ""], "planner", "''"),
    C("run-agents-0", "run --agents 0", "agents", "0", "[1, 1000]"),
    C("run-agents-huge", "run --agents 1001", "agents", "1001", "[1, 1000]"),
    C("run-steps-0", "run --steps 0", "steps", "0", "[1, 10000000]"),
    C("run-steps-huge", "run --steps 100000000000", "steps", "100000000000", "[1, 10000000]"),
    C("run-steps-float", "run --steps 1.5", "--steps", "'1.5'", "whole number"),
    C("run-tick-0", "run --tick 0", "tick", "0", "(0, 60]"),
    C("run-tick-not-whole-steps", "run --tick 0.005", "tick", "0.005", "whole number"),
    C("run-timestep-1e-9", "run --timestep 1e-9", "timestep", "1e-09", "[1e-05, 0.1]"),
    C("run-timestep-negative", "run --timestep -0.01", "timestep", "-0.01", "[1e-05, 0.1]"),
    C("run-steps-per-tick-huge", "run --tick 60 --timestep 0.001", "tick", "60000", "10000"),
    C("run-tick-nan", "run --tick nan", "tick", "nan", "(0, 60]"),
    C("run-points-0", "run --points 0", "points", "0", "[1, 1000000]"),
    C("run-points-huge", "run --points 100000000", "points", "100000000", "[1, 1000000]"),
    C("run-altitude-low", "run --altitude 0.5", "altitude", "0.5", "[1, 100]"),
    C("run-band-too-wide", "run --altitude 4 --band 3.8", "band", "3.8", "0.5 m"),
    C("run-fov-180", "run --fov-deg 180", "fov_deg", "180", "(0, 170]"),
    C("run-clearance-low", "run --clearance 0.1", "clearance", "0.1", "[0.5, 50]"),
    C("run-log-every-0", "run --log-every 0", "log_every", "0", ">= 1"),
    C("run-seed-negative", "run --seed -4", "seed", "-4", ">= 0"),
    C("run-unknown-city", "run --city atlantis", "city", "atlantis", "tall-dense"),
    C("run-missing-city-file", "run --city {tmp}/missing.json", "missing.json", "cannot read"),
    C("run-city-seed-with-file", "run --city {tmp}/c.json --city-seed 3", "city_seed", "3", "leave city_seed at 0",
      c_DOT_json=city_json()),
    C("run-out-empty", ["run", "--out", ""], "--out", "empty path"),
    C("run-out-under-a-file", "run --out {tmp}/file/sub", "--out", "file/sub", "not a folder", file="x"),
    C("run-out-unwritable", f"run --out {UNWRITABLE}", "--out", UNWRITABLE, "cannot write"),
    C("run-metrics-is-a-folder", "run --out {tmp}/o", "--out", "metrics.json", "folder",
      o=folder_named("metrics.json")),
    C("run-log-is-a-folder", "run --out {tmp}/o", "--out", "run.mcap", "folder", o=folder_named("run.mcap")),
    C("run-log-grid-too-fine", "run --log-grid-cell 0.05", "log_grid_cell", "0.05", "[0.1, 100]"),
    C("run-log-grid-cells-too-many", "run --city {tmp}/big.json --log-grid-cell 0.1", "log_grid_cell", "0.1",
      "cells", big_DOT_json=city_json(extent=(2000.0, 2000.0))),
    C("run-intruder-dwells-0", "run --intruders --intruder-dwells 0", "intruder_dwells", "0"),
    C("run-intruder-strategy-unknown", "run --intruders --intruder-strategies random,lucky",
      "intruder_strategies", "lucky", "informed"),
    C("run-intruder-walk-speed-0", "run --intruders --intruder-walk-speed 0", "intruder_walk_speed", "0",
      "(0, 20]"),
    C("run-intruder-count-huge", "run --intruders --intruder-count 10000000", "intruder_count", "10000000",
      "1000000"),
    # -- urbansim run: planner options ---------------------------------------------------------
    C("run-option-separation", "run --planner-option separation=true", "separation", "--no-separation"),
    C("run-option-separation-conflict", "run --no-separation --planner-option separation=true", "separation",
      "--no-separation"),
    C("run-option-no-value", "run --planner-option novalue", "--planner-option", "'novalue'", "KEY=VALUE"),
    C("run-option-no-key", "run --planner-option =3", "--planner-option", "'=3'", "KEY=VALUE"),
    C("run-option-overlap-1", "run --planner lawnmower --planner-option overlap=1.0", "overlap", "1.0"),
    C("run-option-K-0", "run --planner ergodic --planner-option K=0", "K", "0"),
    C("run-option-unknown", "run --planner voronoi --planner-option no_such_field=1", "no_such_field", "allowed"),
    C("run-option-wrong-type", "run --planner ergodic --planner-option K=many", "K", "'many'"),
    C("run-option-altitude", "run --planner rectangular --planner-option altitude=6", "altitude", "--altitude"),
    # -- city JSON files ----------------------------------------------------------------------
    C("cityfile-not-utf8", "run --city {tmp}/c.json", "c.json", "UTF-8", c_DOT_json=NOT_UTF8),
    C("cityfile-deeply-nested", "run --city {tmp}/c.json", "c.json", "nested", str(MAX_NESTING),
      c_DOT_json=DEEP_JSON),
    C("cityfile-nested-past-bound", "run --city {tmp}/c.json", "c.json", "nested", str(MAX_NESTING),
      c_DOT_json=NESTED_JSON),
    C("cityfile-too-big", "run --city {tmp}/c.json", "c.json", "bytes", str(MAX_INPUT_BYTES),
      c_DOT_json=sparse(MAX_INPUT_BYTES + 1)),
    C("cityfile-not-json", "run --city {tmp}/c.json", "c.json", "not valid JSON", c_DOT_json="{ not json"),
    C("cityfile-empty", "run --city {tmp}/c.json", "c.json", "not valid JSON", c_DOT_json=""),
    C("cityfile-a-list", "run --city {tmp}/c.json", "c.json", "JSON object", c_DOT_json="[1, 2]"),
    C("cityfile-a-folder", "run --city {tmp}/c.json", "c.json", "cannot read", c_DOT_json=folder_named(".")),
    C("cityfile-extent-1e5", "run --city {tmp}/c.json", "extent", "100000", "(0, 2000] m",
      c_DOT_json=city_json(extent=(1e5, 1e5))),
    C("cityfile-extent-three", "run --city {tmp}/c.json", "extent", "3", "two", c_DOT_json=city_json(extent=[1, 2, 3])),
    C("cityfile-extent-text", "run --city {tmp}/c.json", "extent", "'wide'", "[L1, L2]",
      c_DOT_json=city_json(extent=["wide", 3])),
    C("cityfile-extent-nan", "run --city {tmp}/c.json", "extent", "nan", "(0, 2000] m",
      c_DOT_json='{"extent": [NaN, 40], "buildings": []}'),
    C("cityfile-302500-buildings", "run --city {tmp}/c.json", "buildings", "302500", str(MAX_CITY_BUILDINGS),
      c_DOT_json=many_buildings(302_500)),
    C("cityfile-touching", "run --city {tmp}/c.json", "buildings[1]", "0.000 m", "disjoint",
      c_DOT_json=city_json([{"footprint": square(5, 5, 6), "height": 9}, {"footprint": square(11, 5, 6), "height": 9}])),
    C("cityfile-overlapping", "run --city {tmp}/c.json", "buildings[1]", "overlaps", "disjoint",
      c_DOT_json=city_json([{"footprint": square(5, 5, 6), "height": 9}, {"footprint": square(8, 8, 6), "height": 9}])),
    C("cityfile-clockwise", "run --city {tmp}/c.json", "buildings[0].footprint", "counter-clockwise",
      c_DOT_json=city_json([{"footprint": square(5, 5, 6)[::-1], "height": 9}])),
    C("cityfile-not-convex", "run --city {tmp}/c.json", "buildings[0].footprint", "convex",
      c_DOT_json=city_json([{"footprint": [[5, 5], [15, 5], [10, 7], [15, 15], [5, 15]], "height": 9}])),
    C("cityfile-outside-map", "run --city {tmp}/c.json", "buildings[0].footprint", "inside the map",
      c_DOT_json=city_json([{"footprint": square(35, 35, 10), "height": 9}])),
    C("cityfile-height-0", "run --city {tmp}/c.json", "buildings[0].height", "0.0", "> 0",
      c_DOT_json=city_json([{"footprint": square(5, 5, 6), "height": 0}])),
    C("cityfile-height-nan", "run --city {tmp}/c.json", "buildings[0].height", "nan", "> 0",
      c_DOT_json=city_json([{"footprint": square(5, 5, 6), "height": float("nan")}])),
    C("cityfile-height-text", "run --city {tmp}/c.json", "buildings[0]", "'tall'", "height",
      c_DOT_json=city_json([{"footprint": square(5, 5, 6), "height": "tall"}])),
    C("cityfile-two-vertices", "run --city {tmp}/c.json", "buildings[0].footprint", "at least 3",
      c_DOT_json=city_json([{"footprint": [[1, 1], [2, 2]], "height": 9}])),
    C("cityfile-vertex-three-coordinates", "run --city {tmp}/c.json", "buildings[0]", "footprint",
      c_DOT_json=city_json([{"footprint": [[1, 1, 1], [2, 1, 1], [2, 2, 1]], "height": 9}])),
    C("cityfile-building-not-object", "run --city {tmp}/c.json", "buildings[0]", "object",
      c_DOT_json=city_json([7])),
    C("cityfile-buildings-not-list", "run --city {tmp}/c.json", "buildings", "list",
      c_DOT_json=city_json(extent=(40.0, 40.0)).replace('"buildings": [', '"buildings": {"a": [').replace("]}", "]}}")),
    C("cityfile-wrong-format", "run --city {tmp}/c.json", "format", "'urbansim.city/9'", "urbansim.city/1",
      c_DOT_json=city_json(format="urbansim.city/9")),
    C("cityfile-seed-text", "run --city {tmp}/c.json", "seed", "'x'", "integer", c_DOT_json=city_json(seed="x")),
    C("cityfile-complex-id-bool", "run --city {tmp}/c.json", "complex_id", "True", "integer",
      c_DOT_json=city_json([{"footprint": square(5, 5, 6), "height": 9, "complex_id": True}])),
    C("cityfile-params-malformed", "run --city {tmp}/c.json", "params", "extent",
      c_DOT_json=city_json(params={"n_buildings": 3})),
    C("cityfile-unknown-key", "run --city {tmp}/c.json", "c.json", "'colour'", "allowed",
      c_DOT_json=city_json(colour="red")),
    C("cityfile-full-of-buildings", "run --city {tmp}/c.json", "agents", "free ground",
      c_DOT_json=city_json([{"footprint": [[0, 0], [40, 0], [40, 40], [0, 40]], "height": 9}])),
    C("cityfile-no-room-for-the-team", "run --city {tmp}/c.json --agents 1000", "agents", "1000", "at most",
      c_DOT_json=city_json([], extent=(30.0, 30.0))),
    C("cityfile-dev-zero", "run --city /dev/zero", "/dev/zero", "bytes", str(MAX_INPUT_BYTES)),
    C("cityfile-too-many-vertices", "run --city {tmp}/c.json", "buildings[0].footprint", "1000", "5000",
      c_DOT_json=city_json([{"footprint": circle(5000), "height": 9}])),
    # -- gains TOML files ---------------------------------------------------------------------
    C("gains-missing", "run --gains {tmp}/missing.toml", "missing.toml", "cannot read"),
    C("gains-not-utf8", "run --gains {tmp}/g.toml", "g.toml", "UTF-8", g_DOT_toml=NOT_UTF8),
    C("gains-deeply-nested", "run --gains {tmp}/g.toml", "g.toml", "nested", str(MAX_NESTING),
      g_DOT_toml=DEEP_TOML),
    C("gains-deeply-nested-tables", "run --gains {tmp}/g.toml", "g.toml", "nested", str(MAX_NESTING),
      g_DOT_toml=DEEP_TOML_TABLES),
    C("gains-too-big", "run --gains {tmp}/g.toml", "g.toml", "bytes", str(MAX_INPUT_BYTES),
      g_DOT_toml=sparse(MAX_INPUT_BYTES + 1)),
    C("gains-not-toml", "run --gains {tmp}/g.toml", "g.toml", "not valid TOML", g_DOT_toml="[attitude\n"),
    C("gains-a-folder", "run --gains {tmp}/g", "g", "cannot read", g=folder_named(".")),
    C("gains-unknown-section", "run --gains {tmp}/g.toml", "[wings]", "allowed", g_DOT_toml="[wings]\nspan = 1\n"),
    C("gains-unknown-key", "run --gains {tmp}/g.toml", "attitude.wobble_p", "allowed",
      g_DOT_toml="[attitude]\nwobble_p = 1\n"),
    C("gains-text-value", "run --gains {tmp}/g.toml", "attitude.roll_p", "'high'", "number",
      g_DOT_toml='[attitude]\nroll_p = "high"\n'),
    C("gains-nan", "run --gains {tmp}/g.toml", "roll_p", "nan", "finite", g_DOT_toml="[attitude]\nroll_p = nan\n"),
    C("gains-inf", "run --gains {tmp}/g.toml", "roll_p", "inf", "finite", g_DOT_toml="[attitude]\nroll_p = inf\n"),
    C("gains-negative", "run --gains {tmp}/g.toml", "roll_p", "-8", "finite number",
      g_DOT_toml="[attitude]\nroll_p = -8.0\n"),
    C("gains-section-not-table", "run --gains {tmp}/g.toml", "[attitude]", "table", g_DOT_toml="attitude = 3\n"),
    # -- urbansim tune --------------------------------------------------------------------------
    C("tune-unknown-manoeuvre", "tune --manoeuvres loop", "--manoeuvres", "'loop'", "hover"),
    C("tune-no-manoeuvre", ["tune", "--manoeuvres", ","], "--manoeuvres", "','", "at least one"),
    C("tune-gains-missing", "tune --gains {tmp}/missing.toml", "missing.toml", "cannot read"),
    C("tune-gains-not-utf8", "tune --gains {tmp}/g.toml", "g.toml", "UTF-8", g_DOT_toml=NOT_UTF8),
    C("tune-gains-deeply-nested", "tune --gains {tmp}/g.toml", "g.toml", "nested", g_DOT_toml=DEEP_TOML),
    C("tune-iterations-0", "tune --optimize --iterations 0", "--iterations", "0", "[1, 100000]"),
    C("tune-iterations-huge", "tune --optimize --iterations 1000000000", "--iterations", "1000000000", "100000"),
    C("tune-out-is-a-file", "tune --out {tmp}/file", "--out", "file", "not a folder", file="x"),
    C("tune-out-under-a-file", "tune --out {tmp}/file/sub", "--out", "file/sub", "not a folder", file="x"),
    C("tune-out-unwritable", f"tune --out {UNWRITABLE}", "--out", UNWRITABLE, "cannot write"),
    C("tune-out-empty", ["tune", "--out", ""], "--out", "empty path"),
    C("tune-save-unwritable", f"tune --optimize --save {UNWRITABLE}/g.toml", "--save", UNWRITABLE, "cannot write"),
    C("tune-save-under-a-file", "tune --optimize --save {tmp}/file/g.toml", "--save", "file/g.toml",
      "not a folder", file="x"),
    C("tune-save-is-a-folder", "tune --optimize --save {tmp}/g", "--save", "g", "folder", g=folder_named(".")),
    C("tune-save-empty", ["tune", "--optimize", "--save", ""], "--save", "empty path"),
    C("tune-unknown-objective", "tune --optimize --objective speed", "--objective", "'speed'", "manoeuvres"),
    C("tune-save-without-optimize", "tune --save {tmp}/g.toml", "--save", "--optimize"),
    C("tune-iterations-without-optimize", "tune --iterations 50", "--iterations", "50", "--optimize"),
    C("tune-objective-without-optimize", "tune --objective flight-task", "--objective", "--optimize"),
    # -- urbansim bench -----------------------------------------------------------------------
    C("bench-planners-comma", ["bench", "--planners", ","], "--planners", "','", "at least one"),
    C("bench-planners-empty", ["bench", "--planners", ""], "--planners", "''", "at least one"),
    C("bench-planners-unknown", "bench --planners ergodic,nope", "--planners", "'nope'", "ergodic"),
    C("bench-json-unwritable", f"bench --json {UNWRITABLE}/b.json", "--json", UNWRITABLE, "cannot write"),
    C("bench-json-under-a-file", "bench --json {tmp}/file/b.json", "--json", "file/b.json", "not a folder",
      file="x"),
    C("bench-json-is-a-folder", "bench --json {tmp}/b", "--json", "b", "folder", b=folder_named(".")),
    C("bench-json-empty", ["bench", "--json", ""], "--json", "empty path"),
    # -- urbansim sweep: experiment TOML files ------------------------------------------------------
    C("sweep-missing-file", "sweep {tmp}/missing.toml --out {tmp}/o", "missing.toml", "cannot read"),
    C("sweep-not-utf8", "sweep {tmp}/e.toml --out {tmp}/o", "e.toml", "UTF-8", e_DOT_toml=NOT_UTF8),
    C("sweep-deeply-nested", "sweep {tmp}/e.toml --out {tmp}/o", "e.toml", "nested", str(MAX_NESTING),
      e_DOT_toml=EXPERIMENT + DEEP_TOML),
    C("sweep-too-big", "sweep {tmp}/e.toml --out {tmp}/o", "e.toml", "bytes", str(MAX_INPUT_BYTES),
      e_DOT_toml=sparse(MAX_INPUT_BYTES + 1)),
    C("sweep-not-toml", "sweep {tmp}/e.toml --out {tmp}/o", "e.toml", "not valid TOML", e_DOT_toml="cities = [\n"),
    C("sweep-unknown-key", "sweep {tmp}/e.toml --out {tmp}/o", "colour", "allowed",
      e_DOT_toml=experiment(colour='"red"')),
    C("sweep-no-cities", "sweep {tmp}/e.toml --out {tmp}/o", "cities", "[]", "non-empty",
      e_DOT_toml=experiment(cities="[]")),
    C("sweep-city-twice", "sweep {tmp}/e.toml --out {tmp}/o", "cities", "twice",
      e_DOT_toml=experiment(cities='["mixed", "mixed"]')),
    C("sweep-city-file-missing", "sweep {tmp}/e.toml --out {tmp}/o", "nowhere.json", "cannot read",
      e_DOT_toml=experiment(cities='["nowhere.json"]')),
    C("sweep-city-file-not-utf8", "sweep {tmp}/e.toml --out {tmp}/o", "c.json", "UTF-8",
      e_DOT_toml=experiment(cities='["c.json"]'), c_DOT_json=NOT_UTF8),
    C("sweep-unknown-planner", "sweep {tmp}/e.toml --out {tmp}/o", "planners[0]", "'nope'",
      e_DOT_toml=experiment(planners='["nope"]')),
    C("sweep-agents-reversed", "sweep {tmp}/e.toml --out {tmp}/o", "agents", "no team size",
      e_DOT_toml=experiment(agents="{ from = 5, to = 2 }")),
    C("sweep-agents-0", "sweep {tmp}/e.toml --out {tmp}/o", "agents[0]", "0", ">= 1",
      e_DOT_toml=experiment(agents="[0]")),
    C("sweep-agents-huge", "sweep {tmp}/e.toml --out {tmp}/o", "agents", "5000", "[1, 1000]",
      e_DOT_toml=experiment(agents="[5000]")),
    C("sweep-trials-0", "sweep {tmp}/e.toml --out {tmp}/o", "trials", "0", ">= 1", e_DOT_toml=experiment(trials="0")),
    C("sweep-grid-too-big", "sweep {tmp}/e.toml --out {tmp}/o", "experiment", "1000000000", "100000",
      e_DOT_toml=experiment(trials="1000000000")),
    C("sweep-steps-negative", "sweep {tmp}/e.toml --out {tmp}/o", "steps", "-1", "[1, 10000000]",
      e_DOT_toml=experiment(steps="-1")),
    C("sweep-set-grid-field", "sweep {tmp}/e.toml --out {tmp}/o", "set.agents", "grid",
      e_DOT_toml=EXPERIMENT + "[set]\nagents = 3\n"),
    C("sweep-set-unknown-field", "sweep {tmp}/e.toml --out {tmp}/o", "set.wings", "allowed",
      e_DOT_toml=EXPERIMENT + "[set]\nwings = 3\n"),
    C("sweep-set-timestep-1e-9", "sweep {tmp}/e.toml --out {tmp}/o", "set.timestep", "1e-09", "[1e-05, 0.1]",
      e_DOT_toml=EXPERIMENT + "[set]\ntimestep = 1e-9\n"),
    C("sweep-set-separation-twice", "sweep {tmp}/e.toml --out {tmp}/o", "separation", "once",
      e_DOT_toml=EXPERIMENT + "[set]\nplanner_options = { separation = true }\n"),
    C("sweep-city-seed-with-file", "sweep {tmp}/e.toml --out {tmp}/o", "city_seed", "3", "leave city_seed at 0",
      e_DOT_toml=experiment(cities='["c.json"]') + "[set]\ncity_seed = 3\n", c_DOT_json=city_json()),
    C("sweep-axis-unknown-field", "sweep {tmp}/e.toml --out {tmp}/o", "axis.field", "'wings'", "planner_options.KEY",
      e_DOT_toml=EXPERIMENT + '[axis]\nfield = "wings"\nvalues = [1]\n'),
    C("sweep-override-unknown-where", "sweep {tmp}/e.toml --out {tmp}/o", "override[0].where.colour", "allowed",
      e_DOT_toml=EXPERIMENT + '[[override]]\nwhere = { colour = "red" }\nset = { points = 100 }\n'),
    C("sweep-override-matches-nothing", "sweep {tmp}/e.toml --out {tmp}/o", "override[0].where", "matches no run",
      e_DOT_toml=EXPERIMENT + '[[override]]\nwhere = { planner = "voronoi" }\nset = { points = 100 }\n'),
    C("sweep-name-not-text", "sweep {tmp}/e.toml --out {tmp}/o", "name", "5", "str", e_DOT_toml=experiment(name="5")),
    C("sweep-workers-0", "sweep {tmp}/e.toml --out {tmp}/o --workers 0", "--workers", "0", ">= 1",
      e_DOT_toml=EXPERIMENT),
    C("sweep-out-under-a-file", "sweep {tmp}/e.toml --out {tmp}/file/o", "--out", "file/o", "not a folder",
      e_DOT_toml=EXPERIMENT, file="x"),
    C("sweep-out-unwritable", f"sweep {{tmp}}/e.toml --out {UNWRITABLE}", "--out", UNWRITABLE, "cannot write",
      e_DOT_toml=EXPERIMENT),
    C("sweep-out-empty", ["sweep", "{tmp}/e.toml", "--out", ""], "--out", "empty path", e_DOT_toml=EXPERIMENT),
    # -- urbansim gather / plot / report: a sweep folder's files ---------------------------------------
    C("gather-missing-folder", "gather {tmp}/nowhere", "DIR", "nowhere", "sweep folder"),
    C("gather-not-a-sweep", "gather {tmp}/o", "DIR", "sweep folder", o=folder_named("x")),
    C("gather-manifest-not-json", "gather {tmp}/o", "sweep.json", "not valid JSON", o=sweep_folder("{ no")),
    C("gather-manifest-not-utf8", "gather {tmp}/o", "sweep.json", "UTF-8", o=sweep_folder(NOT_UTF8)),
    C("gather-manifest-deeply-nested", "gather {tmp}/o", "sweep.json", "nested", o=sweep_folder(DEEP_JSON)),
    C("gather-manifest-a-list", "gather {tmp}/o", "sweep.json", "runs", o=sweep_folder("[1]")),
    C("gather-run-json-missing", "gather {tmp}/o", "run.json", "cannot read", o=sweep_folder(MANIFEST, None, "{}")),
    C("gather-metrics-not-json", "gather {tmp}/o", "metrics.json", "not valid JSON",
      o=sweep_folder(MANIFEST, RUN_JSON, "{ no")),
    C("gather-metrics-without-metrics", "gather {tmp}/o", "metrics.json", "config",
      o=sweep_folder(MANIFEST, RUN_JSON, "{}")),
    C("plot-not-a-sweep", "plot {tmp}/o", "DIR", "sweep folder", o=folder_named("x")),
    C("plot-manifest-not-json", "plot {tmp}/o", "sweep.json", "not valid JSON", o=sweep_folder("{ no")),
    C("report-not-a-sweep", "report {tmp}/o", "DIR", "sweep folder", o=folder_named("x")),
    C("report-metrics-not-utf8", "report {tmp}/o", "metrics.json", "UTF-8",
      o=sweep_folder(MANIFEST, RUN_JSON, NOT_UTF8)),
    # -- urbansim log / render: MCAP logs ----------------------------------------------------------
    C("log-missing", "log {tmp}/nowhere", "run", "nowhere", "neither a run folder nor a log file"),
    C("log-folder-without-log", "log {tmp}/o", "run", "holds no run.mcap", o=folder_named("x")),
    C("log-empty-file", "log {tmp}/run.mcap", "log", "run.mcap", "not a readable MCAP log", run_DOT_mcap=b""),
    C("log-garbage", "log {tmp}/run.mcap", "log", "run.mcap", "not a readable MCAP log", run_DOT_mcap=NOT_UTF8 * 100),
    C("log-truncated", "log {tmp}/run.mcap", "log", "truncated", "--partial", run_DOT_mcap=truncated_log),
    C("log-corrupted", "log {tmp}/run.mcap", "log", "run.mcap", "MCAP log", run_DOT_mcap=corrupted_log),
    C("log-beside-bad-metrics", "log {tmp}/o", "run", "metrics.json", o=folder_named("x"),
      o__run_DOT_mcap=good_log, o__metrics_DOT_json="{ no"),
    C("render-garbage-log", "render {tmp}/run.mcap --out {tmp}/v.mp4", "log", "not a readable MCAP log",
      run_DOT_mcap=NOT_UTF8 * 100),
    C("render-truncated-log", "render {tmp}/run.mcap --out {tmp}/v.mp4", "log", "truncated", "--partial",
      run_DOT_mcap=truncated_log),
    C("render-width-0", "render {tmp}/run.mcap --out {tmp}/v.mp4 --width 0", "width", "0", "[16, 7680]",
      run_DOT_mcap=good_log),
    C("render-fps-huge", "render {tmp}/run.mcap --out {tmp}/v.mp4 --fps 1e6", "fps", "1000000", "[1, 240]",
      run_DOT_mcap=good_log),
    C("render-out-unwritable", f"render {{tmp}}/run.mcap --out {UNWRITABLE}/v.mp4", "--out", UNWRITABLE,
      "cannot write", run_DOT_mcap=good_log),
    C("render-out-is-a-folder", "render {tmp}/run.mcap --out {tmp}/v.mp4", "--out", "v.mp4", "folder",
      run_DOT_mcap=good_log, v_DOT_mp4=folder_named(".")),
    # -- urbansim figure / view / check-planner -------------------------------------------------------
    C("figure-agents-0", "figure --out {tmp}/o --agents 0", "agents", "0", "[1, 1000]"),
    C("figure-out-empty", ["figure", "--out", ""], "--out", "empty path"),
    C("figure-out-unwritable", f"figure --out {UNWRITABLE}", "--out", UNWRITABLE, "cannot write"),
    C("view-agents-0", "view --agents 0", "agents", "0", "[1, 1000]"),
    C("view-timestep-1e-9", "view --timestep 1e-9", "timestep", "1e-09", "[1e-05, 0.1]"),
    C("view-port-without-foxglove", "view --port 9000", "--port", "9000", "--foxglove"),
    C("check-planner-unknown", "check-planner nope", "planner", "'nope'", "ergodic"),
    C("check-planner-seed-negative", "check-planner ergodic --seed -1", "--seed", "-1", ">= 0"),
    C("check-planner-option-K-0", "check-planner ergodic --planner-option K=0", "K", "0"),
    C("check-planner-missing-module", "check-planner no_such_module_xyz:Planner", "planner", "no_such_module_xyz",
      "does not import"),
    C("unknown-command", "fly", "'fly'", "choose from"),
    C("unknown-flag", "run --wings 4", "--wings", "unrecognized"),
]


def snapshot(root: Path) -> dict[str, Any]:
    """Every path under `root` with its kind, mode and content (a digest; size and mtime for
    big files), so that any file created, changed or removed shows."""
    out: dict[str, Any] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames:
            path = Path(dirpath, name)
            out[str(path.relative_to(root))] = ("dir", path.stat().st_mode)
        for name in filenames:
            path = Path(dirpath, name)
            st = path.lstat()
            if st.st_size > 1 << 20:
                out[str(path.relative_to(root))] = ("file", st.st_mode, st.st_size, st.st_mtime_ns)
            else:
                out[str(path.relative_to(root))] = ("file", st.st_mode, hashlib.sha256(path.read_bytes()).hexdigest())
    return out


def make_files(root: Path, files: dict[str, Any]) -> None:
    """Each entry: text, bytes, a maker `f(path)` that makes the path itself, or a zero-argument
    function giving the bytes (for content that is costly to build, made once)."""
    import inspect

    for name, content in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if callable(content):
            if inspect.signature(content).parameters:
                content(path)
            else:
                path.write_bytes(content())
        elif isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)


def run_in_process(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code if isinstance(exc.code, int) else 1
    return code, capsys.readouterr().err


def test_the_table_is_large_and_names_unique():
    assert len(CASES) >= 80
    assert len({c.id for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_is_refused_in_one_line_with_exit_2_and_nothing_written(case: Case, tmp_path, capsys, monkeypatch):
    work = tmp_path / "work"
    work.mkdir()
    make_files(work, case.files)
    argv = [a.replace("{tmp}", str(work)) for a in case.argv]
    monkeypatch.chdir(work)  # default output folders (out/run, ...) land here, inside the snapshot
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    before = snapshot(work)
    code, err = run_in_process(argv, capsys)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, err
    assert "Traceback" not in err, err
    assert len(lines) == 1 and lines[0].startswith("urbansim: error: "), err
    line = lines[0].replace(str(work) + "/", "")
    for part in case.expect:
        assert part in line or part in lines[0], f"{part!r} missing from: {lines[0]}"
    assert snapshot(work) == before, "the refused command created, changed or removed files"
    assert not Path(UNWRITABLE).exists()


# -- safety ---------------------------------------------------------------------------------------
SOURCES = [p for package in ("urbansim", "eval", "planners", "controllers")
           for p in (Path(__file__).resolve().parents[1] / package).rglob("*.py")]
UNSAFE = ("import pickle", "pickle.load", "marshal", "shelve", "yaml", "allow_pickle=True", "eval(", "exec(",
          "xml.dom", "minidom", "xml.sax", "lxml", "literal_eval", "shell=True")


@pytest.mark.parametrize("pattern", UNSAFE)
def test_input_files_are_parsed_by_safe_parsers_only(pattern):
    """json, tomllib, the mcap reader and numpy without pickles: nothing read is evaluated."""
    def calls_builtin(line: str) -> bool:  # evaluate(...) and model.eval(...) are not eval(...)
        return pattern not in ("eval(", "exec(") or any(
            line[i - 1:i] not in "_." and not line[:i].endswith("def ") and not line[i - 1:i].isalnum()
            for i in range(1, len(line)) if line.startswith(pattern, i)) or line.startswith(pattern)

    hits = [f"{p.name}:{i}" for p in SOURCES for i, line in enumerate(p.read_text().splitlines(), 1)
            if pattern in line and not line.lstrip().startswith("#") and calls_builtin(line)]
    assert not hits, f"{pattern!r} in {hits}"


def test_xml_is_parsed_only_through_defusedxml():
    """The standard library's XML parsers expand entities (billion laughs); an OSM file goes
    through defusedxml, and the stdlib module is used for its exception class only."""
    import re

    for path in SOURCES:
        text = path.read_text()
        if "xml.etree" not in text:
            continue
        assert "defusedxml" in text, path.name
        assert not re.search(r"\bET\.(fromstring|parse|XML|iterparse|XMLParser|XMLPullParser)\(", text), path.name


def test_paths_from_an_experiment_file_stay_inside_the_sweep_folder(tmp_path, capsys):
    """Names, city paths and axis values that climb out (../) or are absolute give files only
    under the chosen --out: run folders are hashes, figures take a sanitised name."""
    from eval.experiments.spec import load_experiment
    from eval.experiments.sweep import RUNS_DIR, execute_run, prepare

    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "c.json").write_text(city_json())
    (tmp_path / "g.toml").write_text("[attitude]\nroll_p = 9.5\n")
    inputs = tmp_path / "inputs"
    inputs.mkdir()
    source = inputs / "exp.toml"
    source.write_text(f'''name = "../../escaped"
description = "/etc/escaped"
cities = ["../elsewhere/c.json", "{tmp_path}/elsewhere/../elsewhere/c.json"]
planners = ["lawnmower"]
agents = [2]
steps = 4
[set]
points = 100
[axis]
field = "gains"
values = ["../g.toml", "{tmp_path}/g.toml"]
''')
    out = tmp_path / "sweeps" / "mine"
    experiment = load_experiment(source)
    before = {p for p in tmp_path.rglob("*")}
    prepare(experiment, out)
    for run in experiment.runs:
        result = execute_run(run.config.to_dict(), run.labels(experiment.axis_field), str(out / RUNS_DIR / run.run_id))
        assert result["status"] in ("done", "exists"), result  # two spellings of one city: one run
    for command in ("gather", "plot", "report"):
        assert main([command, str(out)]) == 0, capsys.readouterr().err
    created = {p for p in tmp_path.rglob("*")} - before
    assert created, "the sweep wrote nothing"
    outside = sorted(str(p) for p in created if out.resolve() not in p.resolve().parents and p.resolve() != out.resolve()
                     and p.resolve() not in out.resolve().parents)
    assert not outside, outside
    assert len(list((out / "figures").iterdir())) >= 1


def test_the_cameras_point_index_stays_bounded_for_a_narrow_view_of_a_large_map():
    """A 0.5 deg field of view over a 2000 m map would want 10^10 index cells at the footprint's
    scale; the index is capped, and what the camera sees is still exact (checked by brute force)."""
    import numpy as np

    from urbansim.city import City
    from urbansim.sensing import MAX_GRID_CELLS, DownwardCamera
    from urbansim.spec import MissionSpec, SensingSpec

    city = City("big", (2000.0, 2000.0), ())
    spec = MissionSpec(city=city, sensing=SensingSpec(fov_deg=0.5))
    rng = np.random.default_rng(0)
    points = rng.uniform(0, 2000, size=(5000, 2))
    camera = DownwardCamera(spec, points)
    assert camera._grid[2] * camera._grid[3] <= MAX_GRID_CELLS
    # with no buildings a camera sees exactly the points within its disc, whatever the index
    cams = np.column_stack([rng.uniform(0, 2000, size=(20, 2)), np.full(20, 5.0)])
    radii = rng.uniform(1.0, 150.0, size=20)
    distance = np.hypot(points[None, :, 0] - cams[:, None, 0], points[None, :, 1] - cams[:, None, 1])
    matrix = camera.visibility(cams, radii)
    assert matrix.sum() > 20
    assert np.array_equal(matrix, distance <= radii[:, None])
