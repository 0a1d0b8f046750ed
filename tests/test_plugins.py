"""Outside planners: by import path, by installed entry point, and the contract check."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from eval.contract import check_planner
from planners import make_planner, planner_names, resolve
from urbansim.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent
TESTS = Path(__file__).resolve().parent
EXAMPLE = ROOT / "examples" / "custom_planner"


def cli(*args: str, path: Path | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(path) if path else "", str(TESTS), str(ROOT),
                                                    env.get("PYTHONPATH", "")) if p)
    return subprocess.run([sys.executable, "-m", "eval.cli", *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize("name", planner_names())
def test_the_built_in_planners_honour_the_contract(name):
    checks = check_planner(name)
    assert len(checks) == 9 and all(c.passed for c in checks), [c for c in checks if not c.passed]


@pytest.mark.parametrize("name, broken", [("bad_planners:WrongShape", "runs"),
                                          ("bad_planners:Raises", "runs"),
                                          ("bad_planners:GlobalRandom", "no global randomness")])
def test_the_contract_check_names_what_is_broken(name, broken):
    checks = check_planner(name, flight=False)
    failed = [c.name for c in checks if not c.passed]
    assert failed == [broken], checks
    assert make_planner("bad_planners:Hold") is not None


def test_check_planner_command_exit_codes():
    good = cli("check-planner", "bad_planners:Hold", "--no-flight")
    assert good.returncode == 0 and "every contract holds" in good.stdout, good.stderr
    bad = cli("check-planner", "bad_planners:GlobalRandom", "--no-flight")
    assert bad.returncode == 1 and "broken: no global randomness" in bad.stdout
    assert cli("check-planner", "nowhere:Planner").returncode == 2


@pytest.mark.parametrize("name, words", [
    ("nosuchmodule:Planner", "does not import"),
    ("bad_planners:Missing", "no attribute"),
    ("bad_planners:NOT_A_PLANNER", "not a planner class"),
    ("bad_planners:NoPlan", "does not implement the Planner protocol"),
    ("bad_planners:WrongShape", "shape (3, 2); the contract is (3, 3)"),
    ("bad_planners:Raises", "raised in plan"),
    ("spiral", "unknown planner"),
])
def test_a_broken_outside_planner_is_one_line_exit_2(tmp_path, name, words):
    out = tmp_path / "out"
    result = cli("run", "--planner", name, "--agents", "3", "--steps", "10", "--points", "200", "--quiet",
                 "--out", str(out))
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    assert lines[0].startswith("urbansim: error: planner:") and words in lines[0], lines[0]
    assert not out.exists() or not any(out.iterdir())


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """examples/custom_planner pip-installed into a folder of its own, as a user would."""
    target = tmp_path_factory.mktemp("site")
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--target", str(target), str(EXAMPLE)], check=True, capture_output=True, timeout=600)
    assert list(target.glob("urbansim_random_waypoint-*.dist-info"))
    return target


def test_an_installed_planner_runs_checks_and_sweeps_beside_the_built_ins(installed, tmp_path):
    run = cli("run", "--planner", "random-waypoint", "--agents", "3", "--steps", "200", "--points", "1000",
              "--city", "tall-sparse", "--quiet", "--out", str(tmp_path / "run"), path=installed)
    assert run.returncode == 0, run.stderr
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())["metrics"]
    assert metrics["coverage_percent"] > 0 and metrics["building_contacts"] == 0
    check = cli("check-planner", "random-waypoint", path=installed)
    assert check.returncode == 0, check.stdout + check.stderr
    experiment = tmp_path / "two.toml"
    experiment.write_text('cities = ["tall-sparse"]\nplanners = ["random-waypoint", "rectangular"]\n'
                          'agents = [2]\ntrials = 1\nsteps = 60\n[set]\npoints = 300\n')
    sweep = cli("sweep", str(experiment), "--out", str(tmp_path / "sweep"), "--workers", "1", "--quiet",
                path=installed)
    assert sweep.returncode == 0, sweep.stderr
    report = cli("report", str(tmp_path / "sweep"), path=installed)
    assert report.returncode == 0, report.stderr
    text = (tmp_path / "sweep" / "REPORT.md").read_text()
    assert "random-waypoint" in text and "rectangular" in text
    own = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(EXAMPLE / "tests")],
                         cwd=ROOT, env={**os.environ, "PYTHONPATH": os.pathsep.join([str(installed), str(ROOT)])},
                         capture_output=True, text=True, timeout=300)
    assert own.returncode == 0, own.stdout + own.stderr


def test_an_installed_name_that_clashes_with_a_built_in_is_refused(tmp_path, monkeypatch):
    dist = tmp_path / "clash-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: clash\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[urbansim.planners]\nvoronoi = bad_planners:Hold\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ConfigError) as err:
        resolve("voronoi")
    assert "built-in" in err.value.detail and "clash" in err.value.detail
