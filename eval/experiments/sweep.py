"""Run an experiment's grid on Dask distributed: an embedded LocalCluster, or a scheduler's address.

Layout of the output folder:

    DIR/experiment.toml        the experiment file, as run
    DIR/sweep.json             every planned run: id, labels, config (what `gather` counts against)
    DIR/runs/<run_id>/         one finished run: metrics.json, timeseries.csv, run.json
    DIR/errors/<run_id>.json   a run that raised twice, with its error (removed once it succeeds)

A run the folder's gathered tables hold (`eval.experiments.tables.held_runs`) is done too,
its folder present or not: a results folder committed as tables goes on from them.

A run's folder is written whole into a staging folder beside it (`.RUN_ID.writing`, locked
by its worker: `urbansim.atomic.OutputFolder`) and renamed into place,
so it exists complete or not at all: a sweep killed at any moment loses only the runs in
flight, and a rerun skips every folder that exists. A run is a pure function of its
config, so a run that a lost worker leaves to be rescheduled gives the same folder.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import sys
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from eval.experiments.spec import Experiment, Run
from eval.experiments.tables import held_runs
from eval.mission import METRICS_FILE, MissionConfig, prepare_out_dir, write_result
from urbansim.atomic import STAGING_SUFFIX, FolderInUse, OutputFolder, live_owner, write_atomic
from urbansim.atomic import pid_alive as _alive
from urbansim.errors import ConfigError

RUNS_DIR = "runs"
ERRORS_DIR = "errors"
MANIFEST_FILE = "sweep.json"
RUN_FILE = "run.json"
STAGING_GLOB = f".*{STAGING_SUFFIX}*"   # staging folders (and their private precursors) in runs/
SCHEDULER_TIMEOUT = 5.0   # s to wait for a --scheduler to answer
ATTEMPTS = 2              # a run that raises is tried once more


@dataclass
class SweepSummary:
    total: int
    skipped: int                       # already finished before this sweep
    ran: int = 0                       # finished by this sweep
    failed: dict[str, str] = field(default_factory=dict)   # run_id -> error, after the retry
    retried: int = 0
    wall_time: float = 0.0

    def lines(self) -> list[str]:
        rate = 60.0 * self.ran / self.wall_time if self.wall_time > 0 else 0.0
        out = [f"sweep: {self.total} runs: {self.skipped} already done, {self.ran} ran now, "
               f"{len(self.failed)} failed ({self.retried} retries); {self.wall_time:.1f} s wall, "
               f"{rate:.1f} runs/min"]
        for rid, error in self.failed.items():
            out.append(f"  failed {rid}: {error}")
        return out


def is_done(out: Path, rid: str) -> bool:
    return (out / RUNS_DIR / rid / METRICS_FILE).is_file()


def execute_run(config: dict[str, Any], labels: dict[str, Any], run_dir: str,
                flight_log: bool = False) -> dict[str, Any]:
    """On a worker: fly one run and move its finished folder into place.

    Returns {"status": "done" | "exists" | "error", ...}; never raises for a failing mission,
    so the sweep decides about retries. Skips the mission figure: a sweep draws its own; the
    flight log (`flight_log`) only on request: it does not change the flight or the metrics.
    """
    from eval.logs import LOG_FILE
    from eval.mission import run_mission

    target = Path(run_dir)
    if (target / METRICS_FILE).is_file():
        return {"status": "exists", "run_id": labels["run_id"]}
    folder = OutputFolder(target, replace=False)
    try:
        try:
            staging = folder.open()
        except FolderInUse:   # another attempt of the same run is flying it
            return {"status": "exists", "run_id": labels["run_id"]}
        # the flight log streams into the staging folder and moves with it
        result = run_mission(MissionConfig.from_dict(config), log_path=staging / LOG_FILE if flight_log else None)
        write_atomic(staging / RUN_FILE, json.dumps({"labels": labels, "worker_pid": os.getpid()}, indent=2))
        write_result(result, staging)
        if not folder.commit():   # another attempt got there first
            return {"status": "exists", "run_id": labels["run_id"]}
        return {"status": "done", "run_id": labels["run_id"], "wall_time": result.wall_time}
    except Exception as exc:  # noqa: BLE001 - recorded and retried by the sweep
        return {"status": "error", "run_id": labels["run_id"], "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc()}
    finally:
        if not folder.committed:
            folder.abort()


def connect(scheduler: str | None, workers: int | None) -> tuple[Any, Any]:
    """(client, cluster or None): the scheduler at `scheduler`, or a LocalCluster on loopback."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=SCHEDULER_TIMEOUT, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError("--scheduler", f"no Dask scheduler answers at {scheduler!r} within "
                                             f"{SCHEDULER_TIMEOUT:g} s ({type(exc).__name__}); give "
                                             "tcp://HOST:PORT of a running `dask scheduler`") from None
        return client, None
    n = workers if workers is not None else (os.cpu_count() or 1)
    # no dashboard; the scheduler's own HTTP endpoints (health, metrics) take a free loopback
    # port, where dashboard_address=None would still bind 8787 and warn when another sweep has it
    # logs below CRITICAL stay quiet: a signal stops the scheduler and the workers at once, and
    # a worker whose heartbeat finds the scheduler gone logs an ERROR under the sweep's one
    # line; a task's own failure still reaches the sweep as its exception
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address="127.0.0.1:0", scheduler_kwargs={"dashboard": False},
                           silence_logs=logging.CRITICAL)
    client = Client(cluster, set_as_default=False)
    client.register_plugin(_ignore_interrupts(), name="urbansim-ignore-sigint")
    return client, cluster


def _ignore_interrupts() -> Any:
    """A worker plugin for the embedded cluster: its workers ignore SIGINT. Ctrl-C reaches the
    terminal's whole process group; the sweep itself stops the workers and says so in one
    line, where each worker left to itself would print a KeyboardInterrupt traceback.
    (Defined here, not at module level: distributed is imported lazily; cloudpickle ships the
    class by value.)"""
    from distributed.diagnostics.plugin import WorkerPlugin

    class IgnoreInterrupts(WorkerPlugin):
        idempotent = True

        def setup(self, worker: Any) -> None:
            import signal
            import threading

            if threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGINT, signal.SIG_IGN)

    return IgnoreInterrupts()


def _manifest(experiment: Experiment) -> str:
    return json.dumps({
        "format": "urbansim.sweep/1",
        "name": experiment.name,
        "axis": experiment.axis_field,
        "axes": [{"field": f, "values": list(values), "baseline": values[0]} for f, values in experiment.axes],
        "runs": [{**r.labels(experiment.axis_field), "config": r.config.to_dict()} for r in experiment.runs],
    }, indent=1, default=str)


def prepare(experiment: Experiment, out: Path) -> None:
    """Write the manifest and the experiment file; clear staging folders a killed sweep left."""
    prepare_out_dir(out)
    (out / RUNS_DIR).mkdir(exist_ok=True)
    write_atomic(out / MANIFEST_FILE, _manifest(experiment))
    if experiment.source:
        write_atomic(out / "experiment.toml", experiment.source)
    clear_staging(out)


def clear_staging(out: Path) -> None:
    """Remove the staging folders of runs whose worker died (each holds a partial flight log);
    those of live workers (another sweep through the same --scheduler) are left alone."""
    for stale in (out / RUNS_DIR).glob(STAGING_GLOB):
        if stale.name.endswith(STAGING_SUFFIX) and live_owner(stale) is not None:
            continue
        if not stale.name.endswith(STAGING_SUFFIX) and stale.name.rsplit("-", 1)[-1].isdigit() \
                and _alive(int(stale.name.rsplit("-", 1)[-1])):
            continue
        shutil.rmtree(stale, ignore_errors=True)


def submission_order(runs: list[Run]) -> list[Run]:
    """Every cell's first trial before any cell's second: a sweep cut short still covers the grid."""
    return sorted(runs, key=lambda r: r.trial)   # stable: city, planner and n keep the file's order


def run_sweep(experiment: Experiment, out: str | Path, workers: int | None = None,
              scheduler: str | None = None, progress: bool = True, flight_logs: bool = False) -> SweepSummary:
    """Run every unfinished run of `experiment` into `out`; returns what happened. With
    `flight_logs`, each run also writes its flight log (run.mcap)."""
    from distributed import as_completed

    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise ConfigError("--workers", f"must be a whole number >= 1, got {workers!r}")
    out = Path(out)
    client, cluster = connect(scheduler, workers)   # a dead scheduler fails before anything is written
    start = time.perf_counter()
    try:
        prepare(experiment, out)
        held = held_runs(out)   # runs a results folder's tables hold, their folders gone
        pending = submission_order([r for r in experiment.runs if not (is_done(out, r.run_id) or r.run_id in held)])
        summary = SweepSummary(total=len(experiment.runs), skipped=len(experiment.runs) - len(pending))
        bar = _Bar(summary, enabled=progress)
        by_id = {r.run_id: r for r in pending}
        attempts = {r.run_id: 0 for r in pending}

        def submit(run: Run) -> Any:
            attempts[run.run_id] += 1
            return client.submit(execute_run, run.config.to_dict(), run.labels(experiment.axis_field),
                                 str(out / RUNS_DIR / run.run_id), flight_logs, pure=False,
                                 key=f"run-{run.run_id}-{attempts[run.run_id]}-{uuid.uuid4().hex[:6]}")

        futures = as_completed([submit(r) for r in pending], loop=client.loop)
        for future in futures:
            try:
                outcome = future.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: the run's worker kept dying
                rid = _run_of(future.key)
                outcome = {"status": "error", "run_id": rid, "error": f"{type(exc).__name__}: {exc}",
                           "traceback": ""}
            future.release()
            rid = outcome["run_id"]
            if outcome["status"] == "error":
                if attempts[rid] < ATTEMPTS:
                    summary.retried += 1
                    futures.add(submit(by_id[rid]))
                    continue
                summary.failed[rid] = outcome["error"]
                (out / ERRORS_DIR).mkdir(exist_ok=True)
                write_atomic(out / ERRORS_DIR / f"{rid}.json",
                             json.dumps({**by_id[rid].labels(experiment.axis_field), "attempts": attempts[rid],
                                         "error": outcome["error"], "traceback": outcome["traceback"]},
                                        indent=2))
            else:
                summary.ran += 1
                (out / ERRORS_DIR / f"{rid}.json").unlink(missing_ok=True)
            bar.update(start)
        clear_staging(out)  # every run has ended: no staging folder is still in use
        bar.close()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()   # its workers are gone: the staging folders of runs in flight are stale
            if (out / RUNS_DIR).is_dir():
                clear_staging(out)
    summary.wall_time = time.perf_counter() - start
    return summary


def _run_of(key: Any) -> str:
    return str(key).split("-")[1]


class _Bar:
    """runs done / total, failures, runs per minute and the ETA, on stderr."""

    def __init__(self, summary: SweepSummary, enabled: bool) -> None:
        self.summary = summary
        self.bar = None
        if enabled:
            from tqdm import tqdm
            self.bar = tqdm(total=summary.total, initial=summary.skipped, unit="run", file=sys.stderr,
                            dynamic_ncols=True, mininterval=0.5, smoothing=0.05,
                            bar_format="{l_bar}{bar}| {n}/{total} runs [{elapsed}<{remaining}{postfix}]")
            self.bar.set_postfix_str("failed 0", refresh=True)

    def update(self, start: float) -> None:
        if self.bar is None:
            return
        s = self.summary
        elapsed = time.perf_counter() - start
        rate = 60.0 * s.ran / elapsed if elapsed > 0 else 0.0
        self.bar.set_postfix_str(f"failed {len(s.failed)}, {rate:.1f} runs/min", refresh=False)
        self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
