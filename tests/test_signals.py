"""SIGTERM and SIGINT stop a sweep and a render with one line, no traceback, no partial result.

(`urbansim run` is covered in test_cli.py.) Ctrl-C reaches a terminal's whole process group,
so SIGINT is sent to the group; SIGTERM, as a service manager or `kill` sends it, to the
command's own process.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from helpers import interruptible, wait_for_group_gone

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
SIGNALS = [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")]

EXPERIMENT = """
name = "signals"
cities = ["short-sparse"]
planners = ["rectangular", "voronoi"]
agents = [2, 3]
trials = 3
steps = 400
[set]
points = 300
"""


def _stop(proc: subprocess.Popen, sig: int, ready) -> tuple[str, str]:
    try:
        deadline = time.monotonic() + 180
        while not ready() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert proc.poll() is None, "it ended before the signal"
        time.sleep(1.0)
        if sig == signal.SIGINT:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        return proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.strip()]


@pytest.mark.parametrize("sig, code, word", SIGNALS)
def test_a_signal_stops_a_sweep_with_one_line_and_no_partial_run(tmp_path, sig, code, word):
    experiment = tmp_path / "e.toml"
    experiment.write_text(EXPERIMENT)
    out = tmp_path / "sweep"
    runs = out / "runs"
    proc = subprocess.Popen([sys.executable, "-m", "eval.cli", "sweep", str(experiment), "--out", str(out),
                             "--workers", "2", "--quiet"], cwd=ROOT, env=ENV, start_new_session=True,
                            preexec_fn=interruptible, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # signalled while runs are in flight: their staging folders exist
    _, err = _stop(proc, sig, lambda: runs.is_dir() and any(p.name.startswith(".") for p in runs.iterdir()))
    assert proc.returncode == code, err
    assert _lines(err) == [f"urbansim: {word}; no partial results were written"], err
    # every run folder is whole; no staging folder of a run in flight is left
    for run in runs.iterdir():
        assert not run.name.startswith("."), run.name
        assert set(os.listdir(run)) == {"metrics.json", "timeseries.csv", "run.json"}
    # the worker processes went with it
    wait_for_group_gone(proc.pid, "the stopped sweep")


@pytest.fixture(scope="module")
def logged_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("signals") / "run"
    result = subprocess.run([sys.executable, "-m", "eval.cli", "run", "--city", "short-sparse", "--agents", "3",
                             "--steps", "600", "--points", "300", "--quiet", "--out", str(out)],
                            cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    return out


@pytest.mark.parametrize("sig, code, word", SIGNALS)
def test_a_signal_stops_a_render_with_one_line_and_no_video(tmp_path, logged_run, sig, code, word):
    video = tmp_path / "v" / "run.mp4"
    proc = subprocess.Popen([sys.executable, "-m", "eval.cli", "render", str(logged_run), "--out", str(video),
                             "--quality", "fast", "--speed", "1"], cwd=ROOT, env={**ENV, "MUJOCO_GL": "egl"},
                            start_new_session=True, preexec_fn=interruptible, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    # signalled while frames are encoded: the hidden video is growing
    _, err = _stop(proc, sig, lambda: video.parent.is_dir() and any(p.suffix == ".mp4" for p in video.parent.iterdir()))
    lines = [line for line in _lines(err) if "frame/s" not in line]   # the progress bar's own lines
    assert proc.returncode == code, err
    assert lines == [f"urbansim: {word}; no partial results were written"], err
    assert os.listdir(video.parent) == []
