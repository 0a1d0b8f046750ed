"""The mutation-testing tool (tools/mutate.py): which numba kernels a mutant may find stale,
the warm cache without them, the tests a mutant runs first, and one real run of the tool over a
small module with kernels."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

from mutate import (copy_warm_cache, coverage_args, kernel_dependents, mutated_lines,  # noqa: E402
                    select_by_coverage, selected_tests, run_mutant, lines_to_tests)


def _tree(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(text)
    return root


def test_kernel_dependents_follow_imports_to_the_modules_with_kernels(tmp_path):
    root = _tree(tmp_path, {
        "urbansim/__init__.py": "",
        "urbansim/consts.py": "LIMIT = 3.0\n",                                   # no kernels
        "urbansim/kernels.py": "import numba\nfrom urbansim.consts import LIMIT\n",
        "urbansim/user.py": "import numba\nimport urbansim.kernels\n",            # through kernels.py
        "urbansim/plain.py": "from urbansim.consts import LIMIT\n",              # imports, no numba
        "urbansim/late.py": "import numba\ndef f():\n    from urbansim.plain import LIMIT\n",  # via plain, in a function
        "planners/__init__.py": "from planners.lanes import make\n",
        "planners/lanes.py": "def make():\n    pass\n",
        "planners/other.py": "import numba\nfrom planners.shared import g\n",   # a sibling: not lanes' user
        "planners/shared.py": "def g():\n    pass\n",
        "eval/__init__.py": "",
        "eval/uses_package.py": "import numba\nfrom planners import make\n",      # lanes through the package
        "controllers/__init__.py": "",
    })
    assert kernel_dependents("urbansim/consts.py", root) == {"urbansim/kernels.py", "urbansim/user.py",
                                                             "urbansim/late.py"}
    assert kernel_dependents("urbansim/kernels.py", root) == {"urbansim/kernels.py", "urbansim/user.py"}
    assert kernel_dependents("planners/lanes.py", root) == {"eval/uses_package.py"}
    assert kernel_dependents("planners/shared.py", root) == {"planners/other.py"}
    assert kernel_dependents("urbansim/user.py", root) == {"urbansim/user.py"}


def test_on_the_project_a_kernel_module_and_its_importers_are_dropped():
    assert {"planners/geometry.py", "planners/ergodic.py", "planners/flyover.py"} <= kernel_dependents(
        "planners/geometry.py")
    assert "urbansim/sensing.py" in kernel_dependents("urbansim/world.py")   # it imports world's geom group
    assert {"planners/base.py", "controllers/guard.py"} <= kernel_dependents("urbansim/bounds.py")
    assert not {"urbansim/sensing.py", "controllers/cascade.py"} & kernel_dependents("planners/rectangular.py")


def test_the_warm_cache_is_copied_without_the_dropped_modules_entries(tmp_path):
    warm = _tree(tmp_path / "warm", {
        "urbansim_0a1b/bounds.keep-30.py311.nbi": "i", "urbansim_0a1b/bounds.keep-30.py311.1.nbc": "c",
        "urbansim_0a1b/sensing.cast-99.py311.nbi": "i",
        "planners_77ff/bounds.other-3.py311.nbi": "i",    # the same stem in another package stays
        "planners_77ff/base.clip-12.py311.nbi": "i",
    })
    dest = tmp_path / "dest"
    copy_warm_cache(warm, dest, {"urbansim/bounds.py", "planners/base.py"})
    kept = sorted(str(f.relative_to(dest)) for f in dest.rglob("*") if f.is_file())
    assert kept == ["planners_77ff/bounds.other-3.py311.nbi", "urbansim_0a1b/sensing.cast-99.py311.nbi"]


@pytest.mark.slow
def test_a_mutation_run_over_the_bounds_module_leaves_only_explained_survivors(tmp_path):
    # CI's mutation run: urbansim/bounds.py, whose kernels planners and the controller inline,
    # against its own tests, two mutants at a time (each in a scratch copy with its own worker);
    # every survivor must be one the committed report explains
    out, state = tmp_path / "report", tmp_path / "state"
    run = subprocess.run([sys.executable, "tools/mutate.py", "urbansim/bounds.py", "--out", str(out),
                          "--state", str(state), "--jobs", "2"], cwd=ROOT, capture_output=True, text=True,
                         timeout=900)
    assert run.returncode == 0, run.stderr[-2000:]
    report = json.loads((out / "urbansim.bounds.json").read_text())
    summary = report["summary"]
    assert summary["mutants"] >= 40 and summary["not_yet_run"] == 0
    assert summary["error"] == 0 and summary["incompetent"] == 0
    committed = (ROOT / "results" / "mutation" / "urbansim.bounds.md").read_text()
    explained = {(int(line), op) for line, op in
                 re.findall(r"^\| (\d+) \| `?([A-Za-z_]+)`? \| equivalent", committed, flags=re.M)}
    survivors = {(m["line"], m["operator"]) for m in report["mutants"] if m["status"] == "survived"}
    assert survivors <= explained, f"survivors no report explains: {sorted(survivors - explained)}"
    assert summary["killed"] + summary["timeout"] >= 0.9 * summary["mutants"]
    # the committed report came from one mutant at a time: the same mutants are caught (a
    # timeout is a catch: on a loaded machine a killed mutant may become one)
    def caught(mutants: list[dict]) -> dict[tuple, bool]:
        return {(m["line"], m["col"], m["operator"], m["occurrence"]): m["status"] in ("killed", "timeout")
                for m in mutants}

    committed_json = json.loads((ROOT / "results" / "mutation" / "urbansim.bounds.json").read_text())
    assert caught(report["mutants"]) == caught(committed_json["mutants"])


def test_a_fresh_session_carries_the_outcomes_of_a_report_written_under_its_key(tmp_path):
    # a fresh clone has the committed report, not the session: a run goes on from the report
    from mutate import carry_report, collect, pending_count

    (tmp_path / "tiny.py").write_text("def f(x):\n    return x + 1 if x > 0 else x - 1\n")
    config = tmp_path / "cr.toml"
    config.write_text('[cosmic-ray]\nmodule-path = "tiny.py"\ntimeout = 10\nexcluded-modules = []\n'
                      'test-command = "true"\n[cosmic-ray.distributor]\nname = "local"\n')
    session = tmp_path / "session.sqlite"
    cosmic_ray = Path(sys.executable).with_name("cosmic-ray")
    subprocess.run([str(cosmic_ray), "init", str(config), str(session)], cwd=tmp_path, check=True)
    from cosmic_ray.work_db import WorkDB, use_db

    with use_db(str(session), WorkDB.Mode.open) as db:
        items = [i.mutations[0] for i in db.work_items]
    total = len(items)
    assert total >= 6
    statuses = ["killed", "survived", "timeout", "incompetent"]
    held = [{"operator": m.operator_name.removeprefix("core/"), "occurrence": m.occurrence,
             "line": m.start_pos[0], "col": m.start_pos[1], "status": statuses[k % 4], "diff": f"d{k}"}
            for k, m in enumerate(items[: total // 2])]
    report = tmp_path / "tiny.json"
    report.write_text(json.dumps({"summary": {"key": "K"}, "mutants": held}))
    assert carry_report(session, report, "another key") == 0 and pending_count(session) == total
    moved = dict(held[0], line=held[0]["line"] + 1)   # the same operator elsewhere: not carried
    report.write_text(json.dumps({"summary": {"key": "K"}, "mutants": [moved, *held[1:]]}))
    assert carry_report(session, report, "K") == len(held) - 1
    assert pending_count(session) == total - len(held) + 1
    got = {(m["operator"], m["occurrence"]): (m["status"], m["diff"]) for m in collect(session)}
    assert got == {(h["operator"], h["occurrence"]): (h["status"], h["diff"]) for h in held[1:]}


def test_a_mutant_is_located_by_the_lines_it_rewrote():
    original = "a = 1\nb = a + 2\nc = b * 3\n"
    assert mutated_lines(original, original) == set()
    assert mutated_lines(original, "a = 1\nb = a - 2\nc = b * 3\n") == {2}
    assert mutated_lines(original, "a = 0\nb = a + 2\nc = b / 3\n") == {1, 3}
    assert mutated_lines(original, "a = 1\nb = a + 2\n") is None          # a line gone
    assert mutated_lines(original, original + "d = c\n") is None


def test_only_lines_that_tests_alone_run_narrow_the_first_run():
    selection = {"lines": {"3": ["t.py::a"], "5": ["t.py::b", "t.py::a"], "1": ["t.py::a"]},
                 "outside_tests": [1]}
    assert selected_tests(selection, {3}) == ["t.py::a"]
    assert selected_tests(selection, {3, 5}) == ["t.py::a", "t.py::b"]
    assert selected_tests(selection, {1}) is None        # run at import: every test may see it
    assert selected_tests(selection, {3, 7}) is None     # line 7: run by no test (or compiled)
    assert selected_tests(selection, None) is None and selected_tests(selection, set()) is None
    # with the baseline's durations, the fastest first (a test without one last)
    timed = {**selection, "durations": {"t.py::b": 0.2, "t.py::a": 3.0}}
    assert selected_tests(timed, {3, 5}) == ["t.py::b", "t.py::a"]
    assert selected_tests({**selection, "lines": {"5": ["t.py::c", "t.py::b", "t.py::a"]},
                           "durations": {"t.py::c": 0.1, "t.py::a": 0.5}}, {5}) == ["t.py::c", "t.py::a", "t.py::b"]


def test_the_baseline_records_each_tests_duration_by_node_id(tmp_path):
    work = _tree(tmp_path, {"tests/test_timed.py": "import time\n\n\ndef test_quick():\n    pass\n\n\n"
                                                   "def test_slow():\n    time.sleep(0.3)\n"})
    out = tmp_path / "durations.json"
    env = {**__import__("os").environ, "PYTHONPATH": str(ROOT / "tools"), "URBANSIM_MUTATE_DURATIONS": str(out)}
    assert subprocess.call([sys.executable, "-m", "pytest", "tests", "-q", "-p", "no:cacheprovider",
                            "-p", "mutate_timing"], cwd=work, env=env, stdout=subprocess.DEVNULL) == 0
    durations = json.loads(out.read_text())
    assert set(durations) == {"tests/test_timed.py::test_quick", "tests/test_timed.py::test_slow"}
    assert durations["tests/test_timed.py::test_slow"] >= 0.3 > durations["tests/test_timed.py::test_quick"]


CALC = """LIMIT = 3


def double(x):
    return 2 * x


def clamp(x):
    return min(x, LIMIT)
"""
CALC_TESTS = """import pytest
from tinypkg.calc import clamp, double


@pytest.fixture(scope="module")
def clamped():
    return clamp(10)


def test_double():
    assert double(3) == 6


def test_clamp_is_not_negative(clamped):
    assert clamped >= 0


def test_clamp_holds_the_limit(clamped):
    assert clamped == 3
"""


def test_a_mutant_runs_the_tests_of_its_line_first_and_survives_only_all_of_them(tmp_path):
    # real coverage of a real pytest run over a tiny package: the fixture's clamp(10) runs once,
    # in the first test that asks for it, so coverage credits that (weak) test alone with the
    # clamp line; a mutant there that only the second test catches must still be killed
    work = _tree(tmp_path, {"tinypkg/__init__.py": "", "tinypkg/calc.py": CALC,
                            "tests/test_calc.py": CALC_TESTS})
    module, args = "tinypkg/calc.py", ["tests/test_calc.py", "-x", "-q", "-p", "no:cacheprovider"]
    env = {**__import__("os").environ, "PYTHONPATH": str(work), "COVERAGE_FILE": str(work / ".cov")}
    assert subprocess.call([sys.executable, "-m", "pytest", *args, *coverage_args(module)], cwd=work, env=env,
                           stdout=subprocess.DEVNULL) == 0
    selection = lines_to_tests(work / ".cov", work / module)
    assert selection["lines"]["5"] == ["tests/test_calc.py::test_double"]
    assert selection["lines"]["9"] == ["tests/test_calc.py::test_clamp_is_not_negative"]
    assert 1 in selection["outside_tests"] and "1" not in selection["lines"]
    (work / ".mutate-original").write_text(CALC)
    (work / ".mutate-selection.json").write_text(json.dumps(selection))

    def outcome(mutant: str) -> int:
        (work / module).write_text(mutant)
        return run_mutant(module, work, args, env)

    assert outcome(CALC) == 0
    assert outcome(CALC.replace("2 * x", "2 + x")) != 0                # caught by the test of its line
    assert outcome(CALC.replace("min(x, LIMIT)", "min(x, LIMIT + 1)")) != 0   # only by the rest
    assert outcome(CALC.replace("2 * x", "x + x")) == 0                # equivalent: survives all
    assert outcome(CALC.replace("LIMIT = 3", "LIMIT = 4")) != 0        # run at import: the whole list


KERNEL = """import numba


@numba.njit(cache=True)
def scaled(x, k):
    return x * k


def outside(x):
    return scaled(x, 2.0)
"""
KERNEL_TESTS = """from tinypkg.kern import outside, scaled


def test_scaled():
    assert scaled(2.0, 3.0) == 6.0


def test_outside():
    assert outside(1.0) == 2.0
"""


def test_a_kernels_lines_are_mapped_to_the_tests_that_run_them_interpreted(tmp_path):
    # compiled, the kernel's body is invisible to coverage; the interpreted run sees it
    work = _tree(tmp_path, {"tinypkg/__init__.py": "", "tinypkg/kern.py": KERNEL,
                            "tests/test_kern.py": KERNEL_TESTS})
    select_by_coverage("tinypkg/kern.py", {"tests": ["tests/test_kern.py"]}, [work], limit=120.0)
    selection = json.loads((work / ".mutate-selection.json").read_text())
    assert selection["lines"]["6"] == ["tests/test_kern.py::test_outside", "tests/test_kern.py::test_scaled"]
    assert selection["lines"]["10"] == ["tests/test_kern.py::test_outside"]
    assert 5 in selection["outside_tests"]   # the def line runs at import
