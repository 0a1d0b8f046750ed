"""`urbansim run` SIGKILLed at 100+ seeded moments leaves a complete result or nothing.

The moments span start-up (the real entry point, importing), building the mission, the
flight, and the final writes (figure, time series, metrics, the commit), which the
test-only URBANSIM_TEST_PAUSE_WRITES widens. To keep 100+ kills affordable on two cores,
most runs are forked from a warmed-up `eval.cli` (the same `main()` the `urbansim` script
calls, minus ~1.5 s of imports per run); a few are real `python -m eval.cli` processes.
After each kill the output folder must be absent or hold every result file with a
metrics.json that parses and names a run that was committed; beside it there may be only
the dead run's hidden, stale staging folder, which the next run takes over.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from urbansim.atomic import live_owner

ROOT = Path(__file__).resolve().parents[1]
RESULT = ["metrics.json", "mission.png", "run.mcap", "timeseries.csv"]
FORKED_KILLS = 100
REAL_KILLS = 8
TARGETS = 6          # kills rotate over these folders, so most kills hit a folder holding a result
PAUSE = "0.04"       # s slept before, between and after the final writes (three pauses)

ARGS = ["run", "--steps", "12", "--agents", "2", "--points", "300", "--city", "short-sparse", "--quiet"]

ZYGOTE = r"""
import os, sys, time
os.environ["URBANSIM_TEST_PAUSE_WRITES"] = sys.argv[1]
from eval.cli import main
import contextlib, io, tempfile
args = sys.argv[2:]
with contextlib.redirect_stdout(io.StringIO()):   # warm: imports, numba caches, matplotlib's fonts
    os.environ["URBANSIM_TEST_PAUSE_WRITES"] = "0"
    main([*args, "--out", tempfile.mkdtemp() + "/warm"])
    os.environ["URBANSIM_TEST_PAUSE_WRITES"] = sys.argv[1]
print("ready", flush=True)
for line in sys.stdin:
    out, seed = line.split()
    pid = os.fork()
    if pid == 0:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1); os.dup2(devnull, 2)
        os._exit(main([*args, "--out", out, "--seed", seed]))
    print(pid, flush=True)
    _, status = os.waitpid(pid, 0)
    print(status, flush=True)
"""


def _check(target: Path, prior: int | None, seed: int) -> int | None:
    """Assert the folder is whole or absent after run `seed` was killed, `prior` being the
    seed of the result it held before (None: none); returns the seed it holds now."""
    parent = target.parent
    beside = sorted(p for p in os.listdir(parent) if p.startswith(f".{target.name}."))
    for name in beside:   # a dead run's staging folder (or its private precursor), nothing else
        assert name.startswith(f".{target.name}.writing"), beside
        if name == f".{target.name}.writing":
            assert live_owner(parent / name) is None, "a dead run's lock must read as stale"
    if not target.exists():
        assert prior is None, f"{target} lost the result of run {prior}"
        return None
    names = sorted(os.listdir(target))
    assert [n for n in names if not n.startswith(".")] == RESULT, names
    assert set(names) - set(RESULT) <= {".owner"}, names
    doc = json.loads((target / "metrics.json").read_text())
    assert doc["metrics"]["ticks"] == 12
    now = doc["config"]["seed"]
    assert now in {prior, seed}, f"{target} holds run {now}: neither its earlier result nor the killed run"
    return now


@pytest.mark.slow   # ~100 s on two busy cores: 108 runs, each killed or finished
def test_sigkill_at_seeded_moments_leaves_whole_results_or_nothing(tmp_path):
    rng = np.random.default_rng(14)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    zygote = subprocess.Popen([sys.executable, "-c", ZYGOTE, PAUSE, *ARGS], cwd=ROOT, env=env,
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    targets = [tmp_path / f"run{k}" for k in range(TARGETS)]
    held: dict[Path, int | None] = {t: None for t in targets}
    found = {"nothing": 0, "earlier result": 0, "new result": 0}
    in_writes = 0

    def record(target: Path, seed: int) -> None:
        now = _check(target, held[target], seed)
        found["nothing" if now is None else "new result" if now == seed else "earlier result"] += 1
        held[target] = now

    try:
        assert zygote.stdout.readline().strip() == "ready"

        def fly(out: Path, seed: int, kill_after: float | None = None,
                kill_in_writes: float | None = None) -> tuple[int, float, float | None]:
            """Run into `out`; SIGKILL it `kill_after` s after its start, or `kill_in_writes` s
            after its final writes began (its figure is in the staging folder), or never."""
            zygote.stdin.write(f"{out} {seed}\n")
            zygote.stdin.flush()
            pid = int(zygote.stdout.readline())
            start = time.monotonic()
            writes_at = None
            staging = out.parent / f".{out.name}.writing"
            while True:
                now = time.monotonic() - start
                if writes_at is None and (staging / "mission.png").exists():
                    writes_at = now
                if kill_after is not None and now >= kill_after:
                    break
                if kill_in_writes is not None and writes_at is not None and now >= writes_at + kill_in_writes:
                    break
                if _gone(pid):
                    break
                time.sleep(0.001)
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            status = int(zygote.stdout.readline())
            return status, time.monotonic() - start, writes_at

        # calibration: one whole run, timing where its final writes begin and end
        status, total, writes_at = fly(targets[0], 1000)
        assert status == 0 and writes_at is not None
        assert _check(targets[0], None, 1000) == 1000
        held[targets[0]] = 1000
        writes = total - writes_at
        # a third of the moments anywhere in a run, two thirds inside its final writes (measured
        # from when they begin in that run, so a busy machine does not shift them)
        anywhere = rng.uniform(0.0, total, FORKED_KILLS // 3)
        in_final = rng.uniform(0.0, writes * 1.2, FORKED_KILLS - FORKED_KILLS // 3)
        plan = [("after", t) for t in anywhere] + [("in writes", t) for t in in_final]
        order = rng.permutation(len(plan))
        for k, j in enumerate(order):
            kind, moment = plan[j]
            # every other run goes to a new folder (it must end whole or absent), the rest
            # replace the result a folder already holds (it must keep the old or the new one)
            target = tmp_path / f"new{k}" if k % 2 else targets[k % TARGETS]
            held.setdefault(target, None)
            if kind == "after":
                fly(target, k, kill_after=float(moment))
            else:
                fly(target, k, kill_in_writes=float(moment))
                in_writes += 1
            record(target, k)
    finally:
        zygote.stdin.close()
        zygote.wait(timeout=30)

    # the real entry point, killed while importing, building or flying
    for k, moment in enumerate(np.sort(rng.uniform(0.2, 3.0, REAL_KILLS))):
        target, seed = targets[k % TARGETS], 500 + k
        proc = subprocess.Popen([sys.executable, "-m", "eval.cli", *ARGS, "--out", str(target),
                                 "--seed", str(seed)], cwd=ROOT, env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(float(moment))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        record(target, seed)

    kills = FORKED_KILLS + REAL_KILLS
    assert sum(found.values()) == kills >= 100
    # the moments really spanned every outcome, and many fell inside the final writes
    assert min(found.values()) >= 5 and in_writes >= FORKED_KILLS // 2, found
    # the next run on each folder takes the dead runs' staging folders over: nothing stray stays
    for target in targets:
        assert subprocess.run([sys.executable, "-m", "eval.cli", *ARGS, "--out", str(target)], cwd=ROOT, env=env,
                              capture_output=True).returncode == 0
    # beside the rotating folders nothing stray is left; the new folders killed before their
    # commit keep only their dead run's stale staging folder, which no later run took over
    fresh = {t.name for t in held if t not in targets}
    for name in os.listdir(tmp_path):
        if name.startswith("."):
            owner = name[1:].split(".writing")[0]
            assert owner in fresh and live_owner(tmp_path / name) is None, name
        else:
            assert name in fresh or name in {t.name for t in targets}, name
    print(f"{kills} kills: {found}, {in_writes} inside the final writes (calibrated run: "
          f"{total:.2f} s, writes from {writes_at:.2f} s)")


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # a zombie awaiting the zygote's waitpid still answers: look at its state
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] == "Z"
    except OSError:
        return True
