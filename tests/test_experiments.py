"""Sweeps on real Dask clusters, their tables, figures and report, and the findings' verdict code.

Missions are tiny (2-3 drones, tens of ticks, 500 points) so that the file runs in a minute
or two on two cores; what is checked is the sweep machinery, not the physics.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from eval.cli import main
from helpers import wait_for_group_gone
from eval.experiments import findings as F
from eval.experiments.gather import read_table
from eval.experiments.spec import load_experiment, trial_seed
from eval.experiments.sweep import RUNS_DIR, STAGING_GLOB, run_sweep
from eval.mission import MissionConfig, run_mission

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}

TINY = """
name = "tiny"
cities = ["tall-dense", "short-sparse"]
planners = ["lawnmower", "biased-ergodic", "voronoi"]
agents = [2, 3]
trials = 2
steps = {steps}
[set]
points = 500
log_every = 5
[[override]]
where = {{ planner = "lawnmower" }}
set = {{ planner_options = {{ overlap = 0.2 }} }}
"""
TINY_RUNS = 2 * 3 * 2 * 2


def write_experiment(folder: Path, steps: int = 30, text: str = TINY) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "tiny.toml"
    path.write_text(text.format(steps=steps))
    return path


def final_table(out: Path) -> dict[str, dict]:
    """runs.csv by run id, without the wall time (the one column that is not a function of config)."""
    rows = read_table(out / "runs.csv")
    return {r["run_id"]: {k: v for k, v in r.items() if k != "wall_time_s"} for r in rows}


def finished(out: Path) -> list[Path]:
    return [p for p in (out / RUNS_DIR).iterdir() if (p / "metrics.json").is_file() and not p.name.startswith(".")] \
        if (out / RUNS_DIR).is_dir() else []


@pytest.fixture(scope="module")
def two_worker_sweep(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("sweep2")
    path = write_experiment(folder)
    assert main(["sweep", str(path), "--out", str(folder / "out"), "--workers", "2", "--quiet"]) == 0
    return folder / "out"


def test_tiny_sweep_writes_tables_figures_and_report(two_worker_sweep, capsys):
    out = two_worker_sweep
    runs = read_table(out / "runs.csv")
    assert len(runs) == TINY_RUNS and len({r["run_id"] for r in runs}) == TINY_RUNS
    cells = {(r["city"], r["planner"], r["agents"], r["trial"]) for r in runs}
    assert len(cells) == TINY_RUNS
    # the override reached the lawnmower runs only
    for r in runs:
        options = json.loads(r["planner_options"])
        assert (options.get("overlap") == 0.2) == (r["planner"] == "lawnmower")
    # trial seeds are shared across planners, cities and team sizes
    assert {r["seed"] for r in runs if r["trial"] == 1} == {trial_seed(0, 1)}
    # a row is the run that a direct mission with the same config flies
    row = next(r for r in runs if r["planner"] == "biased-ergodic" and r["agents"] == 3)
    direct = run_mission(MissionConfig(city=row["city"], planner=row["planner"], agents=3, steps=30,
                                       seed=row["seed"], points=500, log_every=5))
    assert row["coverage_percent"] == direct.metrics["coverage_percent"]
    assert row["observing_share"] == pytest.approx(direct.metrics["time_observing_mean"] / 3.0)
    # no mission figure: a sweep draws its own
    assert not list((out / RUNS_DIR).glob("*/mission.png"))
    overtime = read_table(out / "overtime.csv.gz")
    group = [r for r in overtime if r["city"] == row["city"] and r["planner"] == row["planner"]
             and r["agents"] == 3]
    assert [r["ticks"] for r in group] == [5, 10, 15, 20, 25, 30] and all(r["runs"] == 2 for r in group)
    # the over-time mean at the last tick is the mean of the two trials' final coverage
    trials = [r["coverage_percent"] for r in runs if r["city"] == row["city"] and r["planner"] == row["planner"]
              and r["agents"] == 3]
    assert group[-1]["coverage_percent"] == pytest.approx(sum(trials) / 2)

    assert main(["plot", str(out)]) == 0
    assert main(["report", str(out)]) == 0
    for city in ("tall-dense", "short-sparse", "summary"):
        assert (out / "figures" / f"{city}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (out / "figures" / f"{city}.pdf").read_bytes()[:5] == b"%PDF-"
    report = (out / "REPORT.md").read_text()
    for number in range(1, 9):
        assert f"\n### {number}. " in report
    assert "24 of 24 planned" in report and "Table III" in report
    # findings this grid cannot test say so instead of drawing a verdict
    assert "| 5 | Revisit time" in report and "**not tested**" in report


def test_one_and_two_workers_and_flight_logs_give_identical_final_metrics(two_worker_sweep, tmp_path):
    path = write_experiment(tmp_path)
    summary = run_sweep(load_experiment(path), tmp_path / "out", workers=1, progress=False, flight_logs=True)
    assert summary.ran == TINY_RUNS and not summary.failed
    for run_dir in finished(two_worker_sweep):
        logged = tmp_path / "out" / RUNS_DIR / run_dir.name
        one = json.loads((logged / "metrics.json").read_text())
        two = json.loads((run_dir / "metrics.json").read_text())
        assert one["metrics"] == two["metrics"] and one["config"] == two["config"]
        # the flight log only on request, and it changes nothing
        assert (logged / "run.mcap").stat().st_size > 0 and not (run_dir / "run.mcap").exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def test_sweep_through_dask_scheduler_and_worker_subprocesses(two_worker_sweep, tmp_path):
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    scheduler = subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1",
                                  "--port", str(port), "--no-dashboard"], env=ENV, cwd=tmp_path,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = None
    try:
        worker = subprocess.Popen([sys.executable, "-m", "dask", "worker", address, "--nthreads", "1",
                                   "--nworkers", "1", "--host", "127.0.0.1", "--no-dashboard"], env=ENV,
                                  cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        path = write_experiment(tmp_path)
        deadline = time.monotonic() + 60
        while True:  # the scheduler takes a moment to listen
            try:
                code = main(["sweep", str(path), "--out", str(tmp_path / "out"), "--scheduler", address, "--quiet"])
                break
            except SystemExit:
                raise
            except Exception:
                if time.monotonic() > deadline:
                    raise
                time.sleep(1)
        assert code == 0
        assert final_table(tmp_path / "out") == final_table(two_worker_sweep)
    finally:
        if worker is not None:
            _stop(worker)
        _stop(scheduler)


def test_a_worker_killed_mid_sweep_leaves_every_run_present_once(tmp_path):
    from distributed import Client, LocalCluster

    path = write_experiment(tmp_path, steps=150)
    out = tmp_path / "out"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster) as client:
        result = {}
        sweeping = threading.Thread(target=lambda: result.setdefault(
            "summary", run_sweep(load_experiment(path), out, scheduler=cluster.scheduler_address, progress=False)))
        sweeping.start()
        deadline = time.monotonic() + 120
        while len(finished(out)) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        pids = client.run(os.getpid)
        done_before_kill = len(finished(out))
        os.kill(next(iter(pids.values())), signal.SIGKILL)
        sweeping.join(timeout=300)
    summary = result["summary"]
    assert done_before_kill < TINY_RUNS, "the sweep ended before a worker could be killed"
    assert not summary.failed and summary.ran == TINY_RUNS
    ids = [p.name for p in finished(out)]
    assert len(ids) == TINY_RUNS == len(set(ids))
    assert not list((out / RUNS_DIR).glob(STAGING_GLOB))
    assert {r.run_id for r in load_experiment(path).runs} == set(ids)


def test_sweep_killed_and_restarted_runs_only_unfinished_runs(tmp_path):
    path = write_experiment(tmp_path, steps=150)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "eval.cli", "sweep", str(path), "--out", str(out),
                             "--workers", "2", "--quiet"], cwd=ROOT, env=ENV, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while len(finished(out)) < 3 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    wait_for_group_gone(proc.pid, "the killed sweep")
    before = {p.name: (p / "metrics.json").stat().st_mtime_ns for p in finished(out)}
    assert 0 < len(before) < TINY_RUNS, "the kill did not land mid-sweep"

    summary = run_sweep(load_experiment(path), out, workers=2, progress=False)
    assert summary.skipped == len(before) and summary.ran == TINY_RUNS - len(before)
    assert {p.name: (p / "metrics.json").stat().st_mtime_ns for p in finished(out) if p.name in before} == before
    assert main(["gather", str(out)]) == 0

    reference = tmp_path / "reference"
    run_sweep(load_experiment(path), reference, workers=2, progress=False)
    assert main(["gather", str(reference)]) == 0
    assert final_table(out) == final_table(reference)


# -- bad input --------------------------------------------------------------------------------
GOOD = {"cities": '["tall-dense"]', "planners": '["voronoi"]', "agents": "[2]", "steps": "20"}


def _toml(**changes: str) -> str:
    entries = {**GOOD, **changes}
    return "\n".join(f"{k} = {v}" for k, v in entries.items() if v is not None) + "\n"


BAD = [
    ("colour", _toml(colour='"red"')),
    ("steps", _toml(steps='"many"')),
    ("planners", _toml(planners="[]")),
    ("planners[0]", _toml(planners='["zigzag"]')),
    ("cities[0]", _toml(cities='["atlantis"]')),
    ("agents[0]", _toml(agents="[0]")),
    ("set.hover_height", _toml() + "[set]\nhover_height = 5\n"),
    ("band", _toml() + "[set]\naltitude = 4.0\nband = 3.8\n"),
    ("set.points", _toml() + "[set]\npoints = 2.5\n"),
    ("override[0].where.colour", _toml() + '[[override]]\nwhere = {colour = "red"}\nset = {points = 10}\n'),
    ("K", _toml() + "[set]\nplanner_options = {K = 0}\n"),
]


def _bad_city(tmp_path: Path) -> str:
    from urbansim.citygen import preset_city
    data = json.loads(preset_city("tall-sparse", 0).to_json())
    data["buildings"][0]["height"] = -3.0
    (tmp_path / "broken.json").write_text(json.dumps(data))
    return "broken.json"


def _expect_bad(tmp_path: Path, text: str, field: str, capsys, *extra: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--quiet", *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"urbansim: error: {field}"), err
    assert not out.exists()


@pytest.mark.parametrize("field,text", BAD, ids=[b[0] for b in BAD])
def test_bad_experiment_files_exit_2_and_write_nothing(tmp_path, capsys, field, text):
    _expect_bad(tmp_path, text, field, capsys)


def test_a_city_file_that_does_not_validate_exits_2(tmp_path, capsys):
    _expect_bad(tmp_path, _toml(cities=f'["{_bad_city(tmp_path)}"]'), "", capsys)


def test_a_scheduler_that_does_not_answer_exits_2(tmp_path, capsys):
    _expect_bad(tmp_path, _toml(), "--scheduler", capsys, "--scheduler", f"tcp://127.0.0.1:{_free_port()}")


# -- the verdict code on synthetic tables --------------------------------------------------
def _rows(values: dict[tuple[str, str, int], float], metric: str = "coverage_percent") -> list[dict]:
    return [{"city": c, "planner": p, "agents": n, "trial": t, metric: v + 0.1 * t,
             "observing_share": 0.5, "above_band_share": 0.2}
            for (c, p, n), v in values.items() for t in range(3)]


def _finding2(biased_wins: list[bool]) -> F.Finding:
    values = {}
    for i, wins in enumerate(biased_wins):
        city = "short-dense" if i % 2 else "short-sparse"
        n = 2 + i // 2
        values[(city, "biased-ergodic", n)] = 50.0 + (5 if wins else -5)
        values[(city, "avoiding-ergodic", n)] = 50.0
    return F.finding_2(F.Cells(_rows(values)))


def test_finding_verdicts_hold_fail_and_mix_on_known_tables():
    assert _finding2([True] * 8).verdict == F.HOLDS
    assert _finding2([False] * 8).verdict == F.FAILS
    mixed = _finding2([True, False] * 4)
    assert mixed.verdict == F.MIXED and (mixed.support, mixed.tested) == (4, 8)
    # tall cities play no part in a claim about short ones
    assert _finding2([True] * 8).tested == 8


def test_a_cell_without_runs_gives_no_verdict():
    rows = _rows({("short-dense", "biased-ergodic", 2): 60.0})   # avoiding-ergodic never flew
    f = F.finding_2(F.Cells(rows))
    assert f.verdict == F.UNTESTED and f.tested == 0 and f.missing == 1
    assert F.evaluate([], [])[0].verdict == F.UNTESTED


def test_finding_8_looks_at_where_rectangular_wins():
    def run(wins_at: set[int]) -> str:
        values = {}
        for n in (4, 8, 12, 18, 22):
            values[("mixed", "voronoi", n)] = 10.0
            values[("mixed", "rectangular", n)] = 12.0 if n in wins_at else 8.0
        return F.finding_8(F.Cells(_rows(values, "time_spent_mean"))).verdict

    assert run({4, 8}) == F.HOLDS
    assert run(set()) == F.FAILS
    assert run({18, 22}) == F.MIXED


def test_finding_6_tells_a_line_from_a_saturating_curve():
    import math
    linear = {("mixed", p, n): 4.0 * n for p in F.STATIC for n in (2, 4, 6, 8, 10)}
    assert F.finding_6(F.Cells(_rows(linear)), []).verdict == F.HOLDS
    saturating = {("mixed", p, n): 100.0 * (1 - math.exp(-n / 1.5)) for p in F.STATIC for n in (2, 4, 6, 8, 10)}
    assert F.finding_6(F.Cells(_rows(saturating)), []).verdict == F.FAILS


def test_a_sweep_submits_every_cells_first_trial_before_any_second():
    from eval.experiments.sweep import submission_order

    runs = load_experiment(Path("experiments/paper.toml")).runs
    order = submission_order(list(runs))
    assert sorted(r.run_id for r in order) == sorted(r.run_id for r in runs)
    trials = [r.trial for r in order]
    assert trials == sorted(trials)
    cells = {(r.city, r.planner, r.agents) for r in runs}
    first = order[:len(cells)]
    assert {(r.city, r.planner, r.agents) for r in first} == cells and {r.trial for r in first} == {0}


def test_the_embedded_cluster_listens_on_loopback_only_and_never_on_a_fixed_port():
    # a second sweep on the machine (or anything on dask's default 8787) must neither clash
    # nor print a warning line
    import warnings
    from urllib.parse import urlparse

    from eval.experiments.sweep import connect

    holder = socket.socket()
    try:
        holder.bind(("127.0.0.1", 8787))
        holder.listen()
    except OSError:
        pass                                   # 8787 is taken already: the same situation
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            client, cluster = connect(None, 1)
        try:
            assert not [w for w in caught if "in use" in str(w.message)]
            assert urlparse(cluster.scheduler_address).hostname == "127.0.0.1"
            http = urlparse(cluster.dashboard_link)
            assert http.hostname == "127.0.0.1" and http.port != 8787
            assert all(urlparse(w).hostname == "127.0.0.1" for w in client.scheduler_info()["workers"])
        finally:
            client.close()
            cluster.close()
    finally:
        holder.close()


def test_a_results_folder_goes_on_from_its_tables_without_its_run_folders(tmp_path):
    """A grid flown in parts on different machines: each part commits its tables (no run
    folders); the next sweep flies only what they lack, and the gathered tables equal those
    of one uninterrupted sweep."""
    import gzip
    import shutil

    from eval.experiments.gather import gather

    path = write_experiment(tmp_path, steps=20)
    reference = tmp_path / "reference"
    run_sweep(load_experiment(path), reference, workers=1, progress=False)
    gather(reference)
    # the first part's commit: its tables, the first 7 runs of the manifest's order in them
    clone = tmp_path / "clone"
    clone.mkdir()
    with open(reference / "runs.csv") as handle:
        lines = handle.read().splitlines(keepends=True)
    part = {line.split(",", 1)[0] for line in lines[1:8]}
    series = gzip.open(reference / "series.csv.gz", "rt").read().splitlines(keepends=True)
    # a run of some other experiment in the tables is not carried into this one's
    stranger = lines[1].replace(lines[1].split(",", 1)[0], "feedfacefeedface", 1)
    (clone / "runs.csv").write_text("".join(lines[:8]) + stranger)
    strange_series = [s.replace(s.split(",", 1)[0], "feedfacefeedface", 1) for s in series[1:4]]
    (clone / "series.csv.gz").write_bytes(gzip.compress("".join(
        [series[0]] + [s for s in series[1:] if s.split(",", 1)[0] in part] + strange_series).encode()))
    shutil.copy(reference / "gather.json", clone / "gather.json")

    summary = run_sweep(load_experiment(path), clone, workers=1, progress=False)
    assert summary.skipped == 7 and summary.ran == TINY_RUNS - 7
    assert not any((clone / RUNS_DIR / rid).exists() for rid in part)   # held runs were not flown again
    info = gather(clone)
    assert info["finished_runs"] == TINY_RUNS and info["carried_runs"] == 7
    assert final_table(clone) == final_table(reference)
    assert "feedfacefeedface" not in (clone / "runs.csv").read_text()
    for table in ("overtime.csv.gz", "series.csv.gz"):
        assert (clone / table).read_bytes() == (reference / table).read_bytes(), table
    # a fresh clone of the finished folder: its tables alone, no manifest, no run folders;
    # gathering there loses nothing and changes nothing
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    for name in ("runs.csv", "overtime.csv.gz", "series.csv.gz", "gather.json"):
        shutil.copy(clone / name, fresh / name)
    before = {name: (fresh / name).read_bytes() for name in ("runs.csv", "overtime.csv.gz", "series.csv.gz")}
    again = gather(fresh)
    assert again["finished_runs"] == TINY_RUNS and again["planned_runs"] == TINY_RUNS
    assert {name: (fresh / name).read_bytes() for name in before} == before


@pytest.mark.parametrize("name", ["paper", "sensitivity"])
def test_the_committed_reports_come_back_from_the_committed_tables(tmp_path, name):
    """What a fresh clone holds of a results folder (its tables, no run folders, no manifest)
    is enough to write its REPORT.md again, word for word."""
    import shutil

    committed = ROOT / "results" / name
    folder = tmp_path / name
    folder.mkdir()
    for table in ("runs.csv", "overtime.csv.gz", "gather.json", "experiment.toml"):
        shutil.copy(committed / table, folder / table)
    assert main(["report", str(folder)]) == 0
    assert (folder / "REPORT.md").read_text() == (committed / "REPORT.md").read_text()
