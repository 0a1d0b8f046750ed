"""The tidy tables of a sweep folder, readable by pandas (`pandas.read_csv`) or the csv module.

    DIR/runs.csv          a row per finished run: labels, every config field, the final scalar
                          metrics, and the shares of drone time observing and above the band
    DIR/overtime.csv.gz   per city, planner, team size (and axis value) and logged tick: the
                          mean and spread (population std) over trials of the paper's metrics
    DIR/series.csv.gz     per run and logged tick, the metrics the over-time table averages
    DIR/gather.json       how many of the planned runs the tables hold

The tables are what a results folder commits (the run folders are too large), and they are
enough to go on from: a run that runs.csv and series.csv.gz hold counts as done for the
sweep even where its folder is gone (a fresh clone), and the next gather carries its rows
over unchanged beside the runs flown since. So a grid too long for one sitting can be flown
in parts on different machines, each part committed as tables. Only runs the folder's
manifest plans are carried; without a manifest, all are.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from eval.experiments.sweep import MANIFEST_FILE, RUN_FILE, RUNS_DIR
from eval.experiments.tables import (GATHER_FILE, OVERTIME_METRICS, OVERTIME_TABLE, RUNS_TABLE, SERIES_TABLE,
                                     gzip_text, held_runs, open_text, series_of)
from eval.intruders import flat_columns
from eval.mission import METRICS_FILE, TIMESERIES_FILE
from urbansim.atomic import write_atomic
from urbansim.errors import ConfigError
from urbansim.limits import load_json

LABELS = ("run_id", "city", "planner", "agents", "trial")


def sweep_dir(path: str | Path) -> Path:
    out = Path(path)
    if not any((out / name).exists() for name in (MANIFEST_FILE, RUNS_DIR, RUNS_TABLE)):
        raise ConfigError("DIR", f"{str(out)!r} is not a sweep folder (no {MANIFEST_FILE} or {RUNS_DIR}/); "
                                 "give the --out of `urbansim sweep`")
    return out


def manifest(out: Path) -> dict[str, Any]:
    path = out / MANIFEST_FILE
    if not path.is_file():
        return {"runs": [], "axis": None}
    doc = load_json(path, "sweep manifest")
    runs = doc.get("runs") if isinstance(doc, dict) else None
    if not isinstance(runs, list) or not all(isinstance(r, dict) and "run_id" in r for r in runs):
        raise ConfigError(str(path), "is not a sweep manifest: needs an object whose 'runs' lists "
                                     "{run_id, ...} entries (rerun `urbansim sweep` to rewrite it)")
    return doc


def _run_files(folder: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """(labels, metrics.json document) of a finished run's folder, each checked for what gather reads."""
    run = load_json(folder / RUN_FILE, "run file")
    if not isinstance(run, dict) or not isinstance(run.get("labels"), dict):
        raise ConfigError(str(folder / RUN_FILE), "is not a sweep run file: needs an object with 'labels'")
    doc = load_json(folder / METRICS_FILE, "metrics file")
    if not (isinstance(doc, dict) and isinstance(doc.get("config"), dict) and isinstance(doc.get("metrics"), dict)):
        raise ConfigError(str(folder / METRICS_FILE), "is not a metrics.json: needs an object with 'config' "
                                                      "and 'metrics'")
    return run["labels"], doc


def finished_runs(out: Path) -> Iterable[tuple[dict[str, Any], dict[str, Any], Path]]:
    """(labels, metrics.json document, folder) of every finished run, in the manifest's order."""
    order = {r["run_id"]: i for i, r in enumerate(manifest(out)["runs"])}
    # a hidden staging folder (a run killed before its commit) is no finished run
    folders = [p for p in (out / RUNS_DIR).iterdir() if (p / METRICS_FILE).is_file() and not p.name.startswith(".")] \
        if (out / RUNS_DIR).is_dir() else []
    folders.sort(key=lambda p: (order.get(p.name, len(order)), p.name))
    for folder in folders:
        labels, doc = _run_files(folder)
        yield labels, doc, folder


def run_row(labels: dict[str, Any], doc: dict[str, Any]) -> dict[str, Any]:
    config = doc["config"]
    metrics = doc["metrics"]
    row: dict[str, Any] = dict(labels)
    if config.get("city") != labels.get("city"):
        row["city_file"] = config["city"]
    for key, value in config.items():
        if key in row:
            continue
        row[key] = json.dumps(value, sort_keys=True) if isinstance(value, (dict, list)) else value
    for key, value in metrics.items():
        if isinstance(value, (int, float, bool)) or value is None:
            row[key] = value
    if metrics.get("intruders"):
        row.update(flat_columns(metrics["intruders"]))
    duration = config["steps"] * config["tick"]
    row["duration_s"] = duration
    row["observing_share"] = metrics["time_observing_mean"] / duration
    row["above_band_share"] = metrics["time_above_band_mean"] / duration
    row["failed_drones"] = len(metrics.get("failed_agents") or [])
    row["wall_time_s"] = doc.get("timing", {}).get("wall_time_s")
    return row


def _csv(rows: list[dict[str, Any]], columns: list[str]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: "" if row.get(k) is None else (repr(row[k]) if isinstance(row[k], float) else row[k])
                         for k in columns})
    return buffer.getvalue()


def _read_timeseries(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    with open(path, newline="") as handle:
        return series_of(list(csv.DictReader(handle)))


def gather(path: str | Path) -> dict[str, Any]:
    """Write runs.csv, overtime.csv.gz, series.csv.gz and gather.json into the sweep folder, from
    its run folders and the runs its tables already hold (module docstring); returns
    gather.json's content."""
    out = sweep_dir(path)
    info = manifest(out)
    axis = info.get("axis")
    axis_fields = [a["field"] for a in info.get("axes") or []]
    group_keys = ["city", "planner", "agents"] + ([axis] if axis else []) + axis_fields
    held = held_runs(out)
    # (row, its series, its group) per run: flown ones from their folders, the rest carried
    # over from the tables as written
    entries: dict[str, tuple[dict[str, Any], tuple[np.ndarray, dict[str, np.ndarray]], tuple]] = {}
    for labels, doc, folder in finished_runs(out):
        try:
            entries[labels["run_id"]] = (run_row(labels, doc), _read_timeseries(folder / TIMESERIES_FILE),
                                         tuple(labels.get(k) for k in group_keys))
        except (KeyError, TypeError, ValueError, OSError) as exc:  # a run folder edited or damaged by hand
            raise ConfigError(str(folder), f"is not a complete sweep run ({type(exc).__name__}: {exc}); "
                                           "remove it and rerun `urbansim sweep` to fly it again") from None
    flown = len(entries)
    planned = [r["run_id"] for r in info["runs"]] if (out / MANIFEST_FILE).is_file() else list(held)
    wanted = set(planned)
    for rid, (row, ts) in held.items():
        if rid not in entries and rid in wanted:
            entries[rid] = (row, ts, tuple(_parse(row.get(k, "")) for k in group_keys))
    order = {rid: i for i, rid in enumerate(planned)}
    ids = sorted(entries, key=lambda rid: (order.get(rid, len(order)), rid))
    rows = [entries[rid][0] for rid in ids]
    series: dict[tuple, list[tuple[np.ndarray, dict[str, np.ndarray]]]] = defaultdict(list)
    for rid in ids:
        series[entries[rid][2]].append(entries[rid][1])
    columns: list[str] = list(LABELS) + ([axis] if axis else []) + axis_fields
    for row in rows:
        columns.extend(k for k in row if k not in columns)
    write_atomic(out / RUNS_TABLE, _csv(rows, columns))
    series_rows = [{"run_id": rid, "ticks": int(t), **{m: float(entries[rid][1][1][m][k]) for m in OVERTIME_METRICS}}
                   for rid in ids for k, t in enumerate(entries[rid][1][0])]
    for row in series_rows:   # a metric not yet defined at a tick (no revisit yet) is an empty cell
        for m in OVERTIME_METRICS:
            if not math.isfinite(row[m]):
                row[m] = None
    write_atomic(out / SERIES_TABLE, gzip_text(_csv(series_rows, ["run_id", "ticks", *OVERTIME_METRICS])))

    over_rows: list[dict[str, Any]] = []
    for key, items in series.items():
        common = items[0][0]
        for ticks, _ in items[1:]:
            common = np.intersect1d(common, ticks)
        for i, tick in enumerate(common):
            row = dict(zip(group_keys, key))
            row["ticks"] = int(tick)
            row["runs"] = len(items)
            for m in OVERTIME_METRICS:
                vals = np.array([values[m][np.searchsorted(ticks, tick)] for ticks, values in items])
                vals = vals[np.isfinite(vals)]
                row[f"{m}"] = float(vals.mean()) if len(vals) else None
                row[f"{m}_trials_std"] = float(vals.std()) if len(vals) else None
            over_rows.append(row)
    over_columns = group_keys + ["ticks", "runs"] + [c for m in OVERTIME_METRICS for c in (m, f"{m}_trials_std")]
    write_atomic(out / OVERTIME_TABLE, gzip_text(_csv(over_rows, over_columns)))
    planned_count = len(info["runs"]) if (out / MANIFEST_FILE).is_file() else _planned_before(out, len(rows))
    summary = {"planned_runs": planned_count, "finished_runs": len(rows), "carried_runs": len(rows) - flown,
               "axis": axis, "axes": info.get("axes") or [], "tables": [RUNS_TABLE, OVERTIME_TABLE, SERIES_TABLE]}
    write_atomic(out / GATHER_FILE, json.dumps(summary, indent=2))
    return summary


# -- reading the tables back (no pandas needed) --------------------------------------------
def _parse(value: str) -> Any:
    if value == "":
        return None
    for kind in (int, float):
        try:
            return kind(value)
        except ValueError:
            pass
    if value in ("True", "False"):
        return value == "True"
    return value


def _planned_before(out: Path, finished: int) -> int:
    """Planned runs as the last gather.json said (a folder whose manifest is not there)."""
    try:
        return max(int(json.loads((out / GATHER_FILE).read_text())["planned_runs"]), finished)
    except (OSError, ValueError, KeyError, TypeError):
        return finished


def read_table(path: str | Path) -> list[dict[str, Any]]:
    """A gathered CSV (gzipped where it ends in .gz) as a list of rows, numbers parsed."""
    with open_text(Path(path)) as handle:
        return [{k: _parse(v) for k, v in row.items()} for row in csv.DictReader(handle)]


def load_tables(path: str | Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]], dict[str, Any]]:
    """(runs, overtime, gather.json) of a sweep folder, gathering first if the tables are missing
    or older than the newest finished run."""
    out = sweep_dir(path)
    runs_table = out / RUNS_TABLE
    stale = not runs_table.is_file() or not (out / GATHER_FILE).is_file()
    if not stale and (out / RUNS_DIR).is_dir():
        newest = max((p.stat().st_mtime for p in (out / RUNS_DIR).iterdir()), default=0.0)
        stale = newest > runs_table.stat().st_mtime
    if stale:
        gather(out)
    return (read_table(runs_table), read_table(out / OVERTIME_TABLE),
            json.loads((out / GATHER_FILE).read_text()))
