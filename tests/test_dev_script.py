"""`./dev` on a fresh clone: the installers' output goes to a log shown only when they fail."""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

FAKE_PYTHON = """#!/usr/bin/env bash
# stands in for python3 and the venv's python: makes the venv, "installs" noisily
if [ "$1" = -m ] && [ "$2" = venv ]; then
  mkdir -p "$3/bin"; cp "$0" "$3/bin/python"; cp "$(dirname "$0")/urbansim" "$3/bin/urbansim"; exit 0
fi
echo "Collecting numpy ... Downloading 18.3 MB ... Successfully installed" "$@"
echo "WARNING: pip is noisy" >&2
[ -n "$FAIL_ON" ] && [[ "$*" == *"$FAIL_ON"* ]] && { echo "ERROR: no matching distribution" >&2; exit 1; }
exit 0
"""
FAKE_URBANSIM = """#!/usr/bin/env bash
echo "mission ran: $*"
"""
FAKE_DPKG = """#!/usr/bin/env bash
printf 'install ok installed'
"""


def _executable(path: Path, text: str) -> None:
    path.write_text(text)
    path.chmod(path.stat().st_mode | stat.S_IXUSR)


@pytest.fixture
def clone(tmp_path) -> tuple[Path, dict[str, str]]:
    repo = tmp_path / "clone"
    repo.mkdir()
    shutil.copy(ROOT / "dev", repo / "dev")
    (repo / "pyproject.toml").write_text("[project]\nname = 'x'\n")
    tools = tmp_path / "tools"
    tools.mkdir()
    _executable(tools / "python3", FAKE_PYTHON)
    _executable(tools / "urbansim", FAKE_URBANSIM)
    _executable(tools / "dpkg-query", FAKE_DPKG)  # the rendering packages count as installed
    env = {**os.environ, "PATH": f"{tools}{os.pathsep}{os.environ['PATH']}", "PYTHON": str(tools / "python3"),
           "TMPDIR": str(tmp_path)}
    return repo, env


def test_a_first_run_prints_no_installer_output_and_keeps_no_log(clone, tmp_path):
    repo, env = clone
    result = subprocess.run(["bash", "./dev", "run", "--steps", "5"], cwd=repo, env=env, capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout == "mission ran: run --steps 5\n"
    assert result.stderr.splitlines() == [
        "urbansim: installing dependencies into .venv (first run only)...",
        "urbansim: compiling the simulation's kernels (first run only, about a minute)..."]
    assert not list(tmp_path.glob("urbansim-install.*"))
    again = subprocess.run(["bash", "./dev", "run"], cwd=repo, env=env, capture_output=True, text=True, timeout=60)
    assert again.returncode == 0 and again.stderr == ""  # installed: nothing said at all


def test_a_failing_install_shows_its_log_and_stops(clone):
    repo, env = clone
    result = subprocess.run(["bash", "./dev", "run"], cwd=repo, env={**env, "FAIL_ON": "-e .[test]"},
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 1 and result.stdout == ""
    assert "ERROR: no matching distribution" in result.stderr and "Successfully installed" in result.stderr
    assert result.stderr.rstrip().endswith("urbansim: installing urbansim failed (its output is above)")
    assert not (repo / ".venv" / ".installed").exists()
