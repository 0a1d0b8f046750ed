"""Small helpers shared by the test modules."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest


def interruptible() -> None:
    """`preexec_fn` for a child that a test stops with SIGINT: a shell that starts the test
    run in the background leaves SIGINT ignored, and Python installs its handler only over
    the default, so restore the default before the child's Python starts."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def wait_for_group_gone(pgid: int, what: str, timeout: float = 30.0) -> None:
    """Wait until no process of group `pgid` is left (a sweep's workers follow their
    parent); kill what remains and fail the test if they outlive `timeout`."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    os.killpg(pgid, signal.SIGKILL)
    pytest.fail(f"worker processes outlived {what}")


def help_entries(text: str) -> dict[str, str]:
    """Parse argparse's `--help` output into {flag: its help text}, as a reader sees it.

    An entry starts on a line indented by two spaces with `-x` or `--name` (its aliases
    and metavar on the same line); its help runs on until the next entry or section.
    """
    entries: dict[str, str] = {}
    current: list[str] | None = None
    for line in text.splitlines():
        start = re.match(r"^  (-{1,2}[\w-]+)", line)
        if start:
            flags = re.findall(r"(?:^|[ ,])(-{1,2}[\w-]+)", line.split("  ", 2)[1] if line.count("  ") > 1 else line)
            rest = re.split(r"\s{2,}", line.strip(), maxsplit=1)
            current = [rest[1]] if len(rest) > 1 else []
            for flag in flags or [start.group(1)]:
                entries[flag] = current  # type: ignore[assignment]
        elif current is not None and line.startswith("    ") and line.strip():
            current.append(line.strip())
        elif not line.strip() or not line.startswith(" "):
            current = None
    return {flag: " ".join(parts) for flag, parts in entries.items()}  # type: ignore[arg-type]


def assert_documented_ranges(config_type: type, ranges: dict) -> None:
    """Each numeric field of `config_type` (an `urbansim.config.Config`) takes the range and
    default `ranges` gives it, as (left, low, high, right, default): "[" / "]" a bound that
    is allowed, "(" / ")" one that is not, None for no bound; (default,) alone for a field
    whose range depends on another's (tested with that rule). A field missing from `ranges`
    fails, so a new option must be given its range."""
    from urbansim.errors import ConfigError

    numeric = [info for info in config_type.describe() if info.kind in ("int", "float")]
    assert numeric and {info.name for info in numeric} <= set(ranges), \
        sorted({info.name for info in numeric} - set(ranges))
    for info in numeric:
        if len(ranges[info.name]) == 1:
            assert info.default == ranges[info.name][0], info.name
            continue
        left, low, high, right, default = ranges[info.name]
        assert info.default == default, info.name
        span = max(1.0, abs(high - low)) if low is not None and high is not None else 1.0
        step = 1 if info.kind == "int" else 1e-6 * span
        cases = []
        if low is not None:
            cases += [(low, left == "["), (low - step, False), (low + step, True)]
        if high is not None:
            cases += [(high, right == "]"), (high + step, False), (high - step, True)]
        for value, allowed in cases:
            if allowed:
                assert getattr(config_type(**{info.name: value}).validate(), info.name) == value
            else:
                with pytest.raises(ConfigError) as err:
                    config_type(**{info.name: value}).validate()
                assert err.value.field.split(".")[-1] == info.name, (info.name, value)


def run_under_boundscheck(module: str, function: str):
    """`module.function()` (a test module's, returning JSON) run in a fresh interpreter with
    NUMBA_BOUNDSCHECK and a numba cache of its own: numba checks no index, so one out of
    bounds reads garbage, or crashes, or seems fine; under the check a stray one raises."""
    here = Path(__file__).resolve().parent
    script = (f"import json, sys; sys.path[:0] = sys.argv[1:]; from {module} import {function}; "
              f"print(json.dumps({function}()))")
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_BOUNDSCHECK": "1", "NUMBA_CACHE_DIR": cache}
        run = subprocess.run([sys.executable, "-c", script, str(here), str(here.parent)], env=env,
                             capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout.strip().splitlines()[-1])
