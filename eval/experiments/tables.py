"""The gathered tables of a sweep folder: their names, and reading back the runs they hold
(`held_runs`), which both the sweep (what is done) and `gather` (what to carry over) need."""

from __future__ import annotations

import csv
import gzip
import io
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from urbansim.errors import ConfigError

RUNS_TABLE = "runs.csv"
OVERTIME_TABLE = "overtime.csv.gz"
SERIES_TABLE = "series.csv.gz"
GATHER_FILE = "gather.json"
OVERTIME_METRICS = ("coverage_percent", "visits_mean", "revisit_time_mean_paper", "revisit_time_mean",
                    "time_spent_mean", "time_above_band_mean")


def gzip_text(text: str) -> bytes:
    return gzip.compress(text.encode(), compresslevel=9, mtime=0)   # the same bytes for the same table


def open_text(path: Path) -> io.TextIOBase:
    return gzip.open(path, "rt", newline="") if path.suffix == ".gz" else open(path, newline="")


def series_of(rows: list[dict[str, str]]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    ticks = np.array([int(r["ticks"]) for r in rows], dtype=np.int64)
    values = {m: np.array([float(r[m]) if r.get(m) not in (None, "") else math.nan for r in rows])
              for m in OVERTIME_METRICS}
    return ticks, values


def held_runs(out: Path) -> dict[str, tuple[dict[str, str], tuple[np.ndarray, dict[str, np.ndarray]]]]:
    """The runs the folder's tables hold, by run id, in runs.csv's order: (runs.csv row as
    written, its series); a run must be in both tables. Empty where either is missing."""
    runs_path, series_path = out / RUNS_TABLE, out / SERIES_TABLE
    if not (runs_path.is_file() and series_path.is_file()):
        return {}
    try:
        with open(runs_path, newline="") as handle:
            rows = list(csv.DictReader(handle))
        by_run: dict[str, list[dict[str, str]]] = defaultdict(list)
        with open_text(series_path) as handle:
            for row in csv.DictReader(handle):
                by_run[row["run_id"]].append(row)
        return {r["run_id"]: (r, series_of(by_run[r["run_id"]])) for r in rows if r["run_id"] in by_run}
    except (KeyError, ValueError, OSError, EOFError, csv.Error) as exc:   # tables edited or damaged by hand
        raise ConfigError(str(out), f"holds tables gather cannot read back ({type(exc).__name__}: {exc}); "
                                    f"restore {RUNS_TABLE} and {SERIES_TABLE} or remove both") from None
