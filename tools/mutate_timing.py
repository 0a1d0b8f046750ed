"""pytest plugin of `./dev mutate`'s baseline run: how long each test took (setup, call and
teardown together), by node id, written as JSON to the file $URBANSIM_MUTATE_DURATIONS names.
A mutant's first run takes the tests of its line fastest first, so a mutant a quick test
catches costs that test alone (tools/mutate.py, `selected_tests`)."""

from __future__ import annotations

import json
import os
from pathlib import Path

DURATIONS_ENV = "URBANSIM_MUTATE_DURATIONS"
_durations: dict[str, float] = {}


def pytest_runtest_logreport(report) -> None:
    _durations[report.nodeid] = _durations.get(report.nodeid, 0.0) + report.duration


def pytest_sessionfinish(session) -> None:
    path = os.environ.get(DURATIONS_ENV)
    if path:
        Path(path).write_text(json.dumps(_durations, sort_keys=True))
