"""The command line as a user meets it: help, outputs, and bad input (exit 2, no files)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import pytest

from eval.cli import main
from eval.mission import MissionConfig
from helpers import help_entries, interruptible

ROOT = Path(__file__).resolve().parent.parent


def run_cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "eval.cli", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)


def help_of(capsys, *command: str) -> str:
    with pytest.raises(SystemExit) as exit_:
        main([*command, "--help"])
    assert exit_.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("command", [["city"], ["run"], ["tune"], ["bench"]])
def test_help_explains_every_flag(command, capsys):
    text = help_of(capsys, *command)
    assert text.startswith(f"usage: urbansim {command[0]}")
    entries = help_entries(text)
    flags = [f for f in entries if f.startswith("--") and f != "--help"]
    assert flags, text
    for flag in flags:
        # a sentence of meaning, and the default (or the switch's state) beside it
        assert len(entries[flag].split()) >= 3, (flag, entries[flag])
        assert "default" in entries[flag], (flag, entries[flag])


def test_run_flags_are_generated_from_the_mission_config(capsys):
    entries = help_entries(help_of(capsys, "run"))
    for info in MissionConfig.describe():
        if info.name == "planner_options":
            continue
        dashed = info.name.replace("_", "-")
        flag = f"--no-{dashed}" if info.kind == "bool" and info.default else f"--{dashed}"
        assert flag in entries, flag
        assert info.doc in entries[flag].replace("\n", " ")
        if info.kind in ("int", "float"):
            assert info.allowed in entries[flag], (flag, info.allowed, entries[flag])


def test_run_flags_reach_the_mission(tmp_path):
    out = tmp_path / "run"
    result = run_cli("run", "--steps", "20", "--agents", "2", "--planner", "rectangular", "--out", str(out),
                     "--points", "500", "--altitude", "6", "--band", "0.8", "--tick", "0.2", "--fov-deg", "80",
                     "--clearance", "3", "--no-separation", "--quiet")
    assert result.returncode == 0, result.stderr
    config = json.loads((out / "metrics.json").read_text())["config"]
    assert (config["altitude"], config["band"], config["tick"], config["fov_deg"], config["clearance"],
            config["separation"]) == (6.0, 0.8, 0.2, 80.0, 3.0, False)
    rows = (out / "timeseries.csv").read_text().strip().splitlines()
    assert rows[-1].split(",")[1] == "4.0"  # 20 ticks of 0.2 s


def test_city_command_writes_four_files(tmp_path, capsys):
    out = tmp_path / "city"
    assert main(["city", "--preset", "tall-sparse", "--seed", "4", "--out", str(out), "--agents", "3"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["city.glb", "city.json", "city.png", "city.xml"]
    model = mujoco.MjModel.from_xml_path(str(out / "city.xml"))
    assert model.njnt == 3 and all(model.joint(i).name == f"drone{i}/root" for i in range(3))
    city = json.loads((out / "city.json").read_text())
    assert len(city["buildings"]) == 16
    summary = capsys.readouterr().out
    assert "16" in summary and "56.25" in summary


BAD_INPUT = [
    (["city", "--preset", "no-such-city"], "preset"),
    (["city", "--agents", "0"], "agents"),
    (["city", "--agents", "-2"], "agents"),
    (["city", "--agents", "5000"], "agents"),
    (["city", "--extent", "-5", "10"], "extent"),
    (["city", "--extent", "20", "20", "--buildings", "500"], "buildings"),
    (["city", "--extent", "60", "60", "--heights", "1", "3"], "height"),
    (["city", "--extent", "60", "60", "--density", "-2"], "density"),
    (["run", "--planner", "no-such-planner"], "planner"),
    (["run", "--agents", "0"], "agents"),
    (["run", "--steps", "-1"], "steps"),
    (["run", "--tick", "0"], "tick"),
    (["run", "--tick", "0.005"], "tick"),
    (["run", "--timestep", "-0.01"], "timestep"),
    (["run", "--city", "nowhere/missing.json"], "missing.json"),
    (["run", "--planner", "lawnmower", "--planner-option", "overlap=1.0"], "overlap"),
    (["run", "--planner", "ergodic", "--planner-option", "K=0"], "K"),
    (["run", "--planner", "ergodic", "--planner-option", "u_max=-3"], "u_max"),
    (["run", "--planner", "rectangular", "--planner-option", "altitude=6"], "--altitude"),
    (["run", "--planner-option", "separation=true"], "--no-separation"),
    (["run", "--altitude", "0.5"], "altitude"),
    (["run", "--altitude", "4", "--band", "3.8"], "band"),
    (["run", "--fov-deg", "180"], "fov_deg"),
    (["run", "--agents", "two"], "--agents"),
    (["run", "--intruders", "--intruder-dwells", "0"], "intruder_dwells"),
    (["run", "--intruders", "--intruder-walk-speed", "0"], "intruder_walk_speed"),
    (["run", "--intruders", "--intruder-strategies", "random,lucky"], "intruder_strategies"),
    (["run", "--planner", "avoiding-ergodic", "--planner-option", "influence=0.9"], "influence"),
    (["run", "--planner", "voronoi", "--planner-option", "no_such_field=1"], "no_such_field"),
    (["run", "--planner-option", "novalue"], "planner-option"),
]


@pytest.mark.parametrize("args,field", BAD_INPUT)
def test_bad_input_one_line_exit_2_nothing_written(tmp_path, args, field):
    out = tmp_path / "out"
    result = run_cli(*args, "--out", str(out))
    assert result.returncode == 2, result.stderr
    lines = [l for l in result.stderr.strip().splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("urbansim: error:"), result.stderr
    assert field in lines[0]
    assert "Traceback" not in result.stderr
    assert not out.exists() or not any(out.iterdir())


def test_malformed_city_json(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{ not json")
    result = run_cli("run", "--city", str(bad), "--out", str(tmp_path / "o"))
    assert result.returncode == 2 and "not valid JSON" in result.stderr
    overlapping = {"extent": [30, 30], "buildings": [
        {"footprint": [[1, 1], [10, 1], [10, 10], [1, 10]], "height": 8},
        {"footprint": [[5, 5], [15, 5], [15, 15], [5, 15]], "height": 8}]}
    bad.write_text(json.dumps(overlapping))
    result = run_cli("run", "--city", str(bad), "--out", str(tmp_path / "o"))
    assert result.returncode == 2 and "buildings[1]" in result.stderr
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_unwritable_output_directory(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    result = run_cli("run", "--steps", "5", "--out", str(blocker / "sub"))
    assert result.returncode == 2 and "out" in result.stderr and "Traceback" not in result.stderr


def test_run_writes_metrics_and_timeseries(tmp_path):
    out = tmp_path / "run"
    result = run_cli("run", "--steps", "40", "--agents", "3", "--planner", "rectangular", "--out", str(out),
                     "--points", "2000", "--log-every", "10")
    assert result.returncode == 0, result.stderr
    doc = json.loads((out / "metrics.json").read_text())
    for key in ("coverage_percent", "visits_mean", "revisit_time_mean_paper", "revisit_time_mean",
                "time_spent_mean", "building_contacts", "agent_contacts", "failed_agents"):
        assert key in doc["metrics"], key
    assert doc["config"]["agents"] == 3 and "mujoco" in doc["versions"] and "wall_time_s" in doc["timing"]
    rows = (out / "timeseries.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 4 and rows[0].startswith("ticks,")
    assert "coverage" in result.stdout and "sim/wall" in result.stderr


def test_killed_run_leaves_no_partial_files(tmp_path):
    out = tmp_path / "killed"
    staging = tmp_path / ".killed.writing"
    proc = subprocess.Popen([sys.executable, "-m", "eval.cli", "run", "--steps", "100000", "--out", str(out)],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        while time.time() < deadline:  # wait until it is flying (its staging folder is claimed)
            if staging.exists() and proc.poll() is None:
                time.sleep(2.0)
                break
            time.sleep(0.2)
        assert proc.poll() is None, "run ended before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    # no result folder; the hidden staging folder keeps the flight log, streamed as the run
    # flew and readable up to its last whole chunk
    assert not out.exists() and sorted(os.listdir(staging)) == [".owner", "run.mcap"]
    from eval.logs.reader import read_log
    log = read_log(staging, allow_truncated=True)
    assert log.truncated and log.config["steps"] == 100000
    # the dead run's lock is stale: the next run on the same folder takes it over
    again = run_cli("run", "--steps", "3", "--agents", "2", "--points", "200", "--out", str(out), "--quiet")
    assert again.returncode == 0, again.stderr
    assert sorted(os.listdir(tmp_path)) == ["killed"]
    assert sorted(os.listdir(out)) == ["metrics.json", "mission.png", "run.mcap", "timeseries.csv"]


def test_city_from_explicit_parameters(tmp_path):
    out = tmp_path / "custom"
    assert main(["city", "--extent", "80", "60", "--density", "25", "--heights", "5", "18", "--street-width", "5",
                 "--seed", "2", "--out", str(out), "--agents", "4"]) == 0
    city = json.loads((out / "city.json").read_text())
    assert city["extent"] == [80.0, 60.0]
    assert len(city["buildings"]) == round(25 * 80 * 60 / 1e4)
    heights = [b["height"] for b in city["buildings"]]
    assert max(heights) == 18.0 and min(heights) >= 5.0


@pytest.mark.parametrize("sig, code, word", [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")])
def test_a_signal_stops_a_run_with_one_line_and_no_results(tmp_path, sig, code, word):
    out = tmp_path / "stopped"
    proc = subprocess.Popen([sys.executable, "-m", "eval.cli", "run", "--steps", "100000", "--out", str(out)],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=interruptible)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not ((tmp_path / ".stopped.writing").exists() and proc.poll() is None):
            time.sleep(0.2)
        time.sleep(2.0)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    lines = [line for line in err.splitlines() if line.strip() and "sim/wall" not in line and "tick/s" not in line]
    assert proc.returncode == code and lines[-1] == f"urbansim: {word}; no partial results were written", err
    # no result and no staging folder: the run unwound and removed what it had written
    assert "Traceback" not in err and os.listdir(tmp_path) == []


@pytest.mark.parametrize("args, field", [
    (["city", "--extent", "50", "50", "--buildings", "0"], "n_buildings"),
    (["city", "--buildings", "12"], "--buildings"),
    (["city", "--density", "30"], "--density"),
    (["city", "--preset", "mixed", "--extent", "60", "60"], "--preset"),
    (["city", "--preset", "no-such-city", "--extent", "60", "60"], "--preset"),
    (["run", "--out", ""], "--out"),
    (["city", "--out", " "], "--out"),
])
def test_city_and_run_refuse_what_they_used_to_ignore(tmp_path, args, field):
    result = run_cli(*args) if "--out" in args else run_cli(*args, "--out", str(tmp_path / "o"))
    lines = [l for l in result.stderr.strip().splitlines() if l.strip()]
    assert result.returncode == 2 and len(lines) == 1 and field in lines[0], result.stderr
    assert not (tmp_path / "o").exists()


def test_a_city_file_takes_no_map_seed_and_huge_cities_are_refused_before_any_work(tmp_path):
    from urbansim.city import Building, City

    small = tmp_path / "small.json"
    small.write_text(City("small", (30.0, 30.0), (Building(((5.0, 5.0), (9.0, 5.0), (9.0, 9.0), (5.0, 9.0)), 8.0),))
                     .to_json())
    result = run_cli("run", "--city", str(small), "--city-seed", "3", "--out", str(tmp_path / "o"))
    assert result.returncode == 2 and "city_seed" in result.stderr
    huge = tmp_path / "huge.json"
    huge.write_text(json.dumps({"extent": [1e5, 1e5], "buildings": []}))
    start = time.time()
    result = run_cli("run", "--city", str(huge), "--out", str(tmp_path / "o"))
    assert result.returncode == 2 and "(0, 2000] m" in result.stderr and not (tmp_path / "o").exists()


def test_results_respect_the_umask_and_one_tick_still_has_a_header(tmp_path):
    out = tmp_path / "one"
    old = os.umask(0o022)
    try:
        assert main(["run", "--steps", "1", "--agents", "2", "--points", "200", "--quiet", "--out", str(out)]) == 0
    finally:
        os.umask(old)
    for name in ("metrics.json", "timeseries.csv", "mission.png"):
        assert (out / name).stat().st_mode & 0o777 == 0o644, name
    rows = (out / "timeseries.csv").read_text().splitlines()
    assert rows[0].startswith("ticks,") and rows[1].startswith("1,")
