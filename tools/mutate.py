"""Mutation testing of urbansim's core with cosmic-ray (`./dev mutate`, README "Mutation testing").

    python tools/mutate.py [MODULE ...] [--changed BASE] [--jobs N] [--out results/mutation]

For each module (default: every one in tools/mutation.toml, smallest first) this copies the
working tree into a scratch folder, so a killed run can never leave a mutant in the real
tree, and there runs cosmic-ray: init, the operator selection of tools/mutation.toml,
optionally only the lines changed since BASE, a baseline run that must pass, then every
mutant, one at a time, against the module's own tests (`python tools/mutate.py --run-tests
MODULE`). The report goes to OUT/<module>.md and OUT/<module>.json. With --jobs N, N
scratch copies each serve cosmic-ray's HTTP distributor from a worker on 127.0.0.1, so N
mutants are tested at once. A report written under the same key (`session_key`) hands its
outcomes to a fresh session, so a fresh clone goes on from the committed reports.

Numba: every kernel is `cache=True`, and numba's cache only checks the stamp of the file
that defines a cached function, not of the files its callees (inlined or not) and the
globals it froze come from; a mutant of planners/geometry.py would be served a stale
ergodic kernel. So each test run gets a NUMBA_CACHE_DIR of its own: a copy of the kernels
the unmutated tests compiled in this scratch copy (`warm_cache`), less every kernel of the
mutated module and of each module that imports it, directly or not (`kernel_dependents`),
which compile again. A mutant of a module no kernel depends on (planners/rectangular.py,
eval/mission.py, ...) then loads every kernel from the cache instead of compiling the whole
loop; NUMBA_DISABLE_JIT would make the closed-loop tests minutes each (and would test the
interpreted code, not the compiled one).

Test selection: coverage with a context per test (pytest-cov) maps each line of the module
to the tests that execute it, measured in the baseline run or, for a module with kernels
(whose machine code coverage cannot see), in one more run of its tests interpreted
(NUMBA_DISABLE_JIT). A mutant runs first against the tests that execute its line, fastest
first by the compiled baseline's durations (`tools/mutate_timing.py`), then, only
if they all pass, against the rest: a survivor is one that the module's whole test list lets
through, as without selection, and a mutant killed early costs a few tests instead of all of
them. A line run at import (a constant, a default, a decorator) or by no test runs the whole
list at once. The interpreted run only chooses which tests go first; every verdict comes
from the compiled code.
"""

from __future__ import annotations

import argparse
import ast
import difflib
import json
import math
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

from mutate_timing import DURATIONS_ENV

ROOT = Path(__file__).resolve().parent.parent
PLAN = ROOT / "tools" / "mutation.toml"
HAND_MARK = "<!-- written by hand below this line; `./dev mutate` keeps it -->"


def load_plan() -> dict:
    with open(PLAN, "rb") as f:
        return tomllib.load(f)


def slug(module: str) -> str:
    return module.removesuffix(".py").replace("/", ".")


def pytest_args(entry: dict) -> list[str]:
    args = [*entry["tests"], "-x", "-q", "-p", "no:cacheprovider", "-o", "addopts="]
    if entry.get("select"):
        args += ["-k", entry["select"]]
    return args


PACKAGES = ("urbansim", "controllers", "planners", "eval")
WARM_ENV = "URBANSIM_MUTATE_WARM_CACHE"
# in each scratch copy: the module as it was before any mutant, and which tests run each line
ORIGINAL = ".mutate-original"
SELECTION = ".mutate-selection.json"
DURATIONS = ".mutate-durations.json"
COVERAGE_DATA = ".mutate-coverage"


def module_name(path: str) -> str:
    return path.removesuffix(".py").removesuffix("/__init__").replace("/", ".")


def kernel_dependents(module: str, root: Path = ROOT) -> set[str]:
    """The project modules (as paths) whose numba kernels may hold code or frozen globals of
    `module`: itself and every module that imports it, directly or through others, and uses
    numba. Imports anywhere in a file count, and `from pkg import name` counts as importing
    both `pkg` and `pkg.name` (a submodule); importing `pkg.sub` does not count as using
    `pkg` (running a package's `__init__` lends its code to no kernel)."""
    files = {module_name(str(f.relative_to(root))): f for pkg in PACKAGES for f in (root / pkg).rglob("*.py")}
    imports: dict[str, set[str]] = {}
    for name, f in files.items():
        found: set[str] = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                found.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                found.add(node.module)
                found.update(f"{node.module}.{a.name}" for a in node.names)
        imports[name] = found
    target = module_name(module)
    reached, frontier = {target}, [target]
    while frontier:
        current = frontier.pop()
        for name, found in imports.items():
            if name not in reached and current in found:
                reached.add(name)
                frontier.append(name)
    return {str(files[name].relative_to(root)) for name in reached
            if name in files and "numba" in files[name].read_text()}


def copy_warm_cache(warm: Path, dest: Path, drop: set[str]) -> None:
    """The warm cache into `dest`, less the entries of the modules (paths) in `drop`. numba
    names an entry <folder>_<hash>/<file stem>.<function>-<line>.<python>.nbi|nbc."""
    dropped = {(Path(m).parent.name, Path(m).stem) for m in drop}
    for folder in warm.iterdir():
        kept = [f for f in folder.iterdir() if (folder.name.rsplit("_", 1)[0], f.name.split(".", 1)[0]) not in dropped]
        if kept:
            (dest / folder.name).mkdir(parents=True, exist_ok=True)
            for f in kept:
                shutil.copy2(f, dest / folder.name / f.name)


def coverage_args(module: str) -> list[str]:
    """pytest-cov flags of the baseline: the module's package measured, a context per test."""
    return [f"--cov={Path(module).parent}", "--cov-context=test", "--cov-report="]


def lines_to_tests(data_file: Path, source: Path) -> dict:
    """From the baseline's coverage data: for each line of `source` the node ids of the tests
    that executed it (in a test's setup, call or teardown), and the lines executed outside any
    test (at import or collection)."""
    from coverage import CoverageData

    data = CoverageData(basename=str(data_file))
    data.read()
    measured = [f for f in data.measured_files() if Path(f).resolve() == source.resolve()]
    lines: dict[str, list[str]] = {}
    outside: list[int] = []
    for line, contexts in (data.contexts_by_lineno(measured[0]) if measured else {}).items():
        tests = sorted({c.rsplit("|", 1)[0] for c in contexts if c})
        if "" in contexts:
            outside.append(line)
        if tests:
            lines[str(line)] = tests
    return {"lines": lines, "outside_tests": sorted(outside)}


def select_by_coverage(module: str, entry: dict, works: list[Path], limit: float) -> None:
    """The selection of a module with kernels: its tests once more, interpreted
    (NUMBA_DISABLE_JIT), so that coverage sees the kernels' lines, every test run (no -x: one
    that fails interpreted leaves its lines to the whole list). Past `limit` s, no selection."""
    work = works[0]
    args = [a for a in pytest_args(entry) if a != "-x"]
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1", "PYTHONPATH": str(work),
           "COVERAGE_FILE": str(work / COVERAGE_DATA)}
    t0 = time.monotonic()
    try:
        subprocess.run([sys.executable, "-m", "pytest", *args, *coverage_args(module)], cwd=work, env=env,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=limit)
    except subprocess.TimeoutExpired:
        print(f"mutate: {module}: the interpreted coverage run took over {limit:.0f} s; "
              "every mutant runs the whole list", file=sys.stderr, flush=True)
        return
    selection = json.dumps(lines_to_tests(work / COVERAGE_DATA, work / module))
    for w in works:
        (w / SELECTION).write_text(selection)
    print(f"mutate: {module}: interpreted coverage run {time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)


def add_durations(works: list[Path]) -> None:
    """Put the compiled baseline's test durations (`tools/mutate_timing.py`) into each scratch
    copy's selection, so that a mutant's first run takes its line's tests fastest first."""
    for work in works:
        if (work / SELECTION).exists() and (work / DURATIONS).exists():
            selection = json.loads((work / SELECTION).read_text())
            selection["durations"] = json.loads((work / DURATIONS).read_text())
            (work / SELECTION).write_text(json.dumps(selection))


def mutated_lines(original: str, mutated: str) -> set[int] | None:
    """The lines (numbered as in `original`) a mutant rewrote, when it rewrote lines one for
    one; None when it added or removed lines."""
    a, b = original.splitlines(), mutated.splitlines()
    changed: set[int] = set()
    for tag, i1, i2, j1, j2 in difflib.SequenceMatcher(None, a, b, autojunk=False).get_opcodes():
        if tag == "equal":
            continue
        if tag != "replace" or i2 - i1 != j2 - j1:
            return None
        changed.update(range(i1 + 1, i2 + 1))
    return changed


def selected_tests(selection: dict, lines: set[int] | None) -> list[str] | None:
    """The tests to run first for a mutant of `lines`, fastest first where the selection
    holds the baseline's durations; None where only the whole list will do (lines unknown,
    run outside tests, or by no test: inside a kernel or never)."""
    if not lines:
        return None
    chosen: set[str] = set()
    outside = set(selection["outside_tests"])
    for line in lines:
        tests = selection["lines"].get(str(line))
        if not tests or line in outside:
            return None
        chosen.update(tests)
    durations = selection.get("durations", {})
    return sorted(chosen, key=lambda t: (durations.get(t, math.inf), t))


def run_mutant(module: str, work: Path, args: list[str], env: dict) -> int:
    """pytest's exit code for the mutant now in `work`: the tests that run its line first (when
    the baseline left a selection), then, if they pass, the rest of `args`."""
    run = [sys.executable, "-m", "pytest"]
    first = None
    if (work / SELECTION).exists() and (work / ORIGINAL).exists():
        first = selected_tests(json.loads((work / SELECTION).read_text()),
                               mutated_lines((work / ORIGINAL).read_text(), (work / module).read_text()))
    if not first:
        return subprocess.call([*run, *args], cwd=work, env=env)
    code = subprocess.call([*run, *first, "-x", "-q", "-p", "no:cacheprovider", "-o", "addopts="], cwd=work, env=env)
    if code == 5:   # none of them collected (renamed since the baseline): the whole list
        return subprocess.call([*run, *args], cwd=work, env=env)
    if code != 0:
        return code
    code = subprocess.call([*run, *args, *(x for t in first for x in ("--deselect", t))], cwd=work, env=env)
    return 0 if code == 5 else code   # 5: the first run held every test there was


def run_tests(module: str) -> int:
    """The test command of one mutant: the module's tests in a numba cache of their own,
    warm (`copy_warm_cache`) when the mutation run made one, those that run the mutated line
    first (`run_mutant`)."""
    entry = load_plan()["modules"][module]
    cache = tempfile.mkdtemp(prefix="urbansim-numba-")
    warm = os.environ.get(WARM_ENV)
    if warm and Path(warm).is_dir():
        copy_warm_cache(Path(warm), Path(cache), kernel_dependents(module, Path.cwd()))
    try:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, "PYTHONPATH": str(Path.cwd())}
        return run_mutant(module, Path.cwd(), pytest_args(entry), env)
    finally:
        shutil.rmtree(cache, ignore_errors=True)


def scratch_copy() -> Path:
    """Tracked and untracked-but-not-ignored files of the working tree, in a fresh folder."""
    listed = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT,
                            check=True, capture_output=True).stdout.decode().split("\0")
    dest = Path(tempfile.mkdtemp(prefix="urbansim-mutate-"))
    for name in filter(None, listed):
        src = ROOT / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    return dest


def changed_lines(module: str, base: str) -> set[int]:
    """Lines of `module` added or changed since `base` (git diff -U0)."""
    diff = subprocess.run(["git", "diff", "-U0", base, "--", module], cwd=ROOT, check=True,
                          capture_output=True, text=True).stdout
    lines: set[int] = set()
    for m in re.finditer(r"^@@ -\S+ \+(\d+)(?:,(\d+))? @@", diff, re.M):
        start, count = int(m.group(1)), int(m.group(2) or 1)
        lines.update(range(start, start + count))
    return lines


def cosmic(args: list[str], cwd: Path) -> None:
    exe = Path(sys.executable).with_name("cosmic-ray")
    subprocess.run([str(exe), "--verbosity", "ERROR", *args], cwd=cwd, check=True)


def filter_session(session: Path, keep: list[str], lines: set[int] | None) -> tuple[int, int]:
    """Mark as skipped the operators not kept and, with `lines`, the mutants off those lines."""
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import WorkerOutcome, WorkResult

    kept = re.compile("|".join(f"(?:{k})$" for k in keep))
    total = selected = 0
    with use_db(str(session), WorkDB.Mode.open) as db:
        for item in list(db.work_items):
            total += 1
            m = item.mutations[0]
            if kept.match(m.operator_name) and (lines is None or m.start_pos[0] in lines):
                selected += 1
                continue
            db.set_result(item.job_id, WorkResult(worker_outcome=WorkerOutcome.SKIPPED))
    return total, selected


def collect(session: Path) -> list[dict]:
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import WorkerOutcome

    out = []
    with use_db(str(session), WorkDB.Mode.open) as db:
        results = dict(db.results)
        for item in db.work_items:
            r = results.get(item.job_id)
            if r is None or r.worker_outcome == WorkerOutcome.SKIPPED:
                continue
            m = item.mutations[0]
            if r.worker_outcome != WorkerOutcome.NORMAL:
                status = "error"
            elif r.output == "timeout":
                status = "timeout"
            else:
                status = r.test_outcome.value.lower()   # killed / survived / incompetent
            out.append({"id": item.job_id, "operator": m.operator_name.removeprefix("core/"),
                        "occurrence": m.occurrence, "line": m.start_pos[0], "col": m.start_pos[1],
                        "status": status, "diff": "\n".join(x for x in (r.diff or "").splitlines() if not x.startswith(("---", "+++")))})
    out.sort(key=lambda d: (d["line"], d["col"], d["operator"], d["occurrence"]))
    return out


def write_report(module: str, mutants: list[dict], seconds: float, out_dir: Path, base: str | None,
                 pending: int = 0, key: str | None = None) -> dict:
    """The module's report; `key` (the session's, `session_key`) lets a fresh session carry
    these outcomes instead of running them again."""
    counts = {k: sum(m["status"] == k for m in mutants) for k in ("killed", "survived", "timeout", "incompetent", "error")}
    summary = {"module": module, "mutants": len(mutants), **counts, "not_yet_run": pending,
               "seconds": round(seconds), "lines": f"changed since {base}" if base else "all", "key": key}
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / f"{slug(module)}.json").write_text(json.dumps({"summary": summary, "mutants": mutants}, indent=1) + "\n")
    md = out_dir / f"{slug(module)}.md"
    hand = ""
    if md.exists() and HAND_MARK in md.read_text():
        hand = md.read_text().split(HAND_MARK, 1)[1]
    caught = counts["killed"] + counts["timeout"]
    lines = [f"# Mutation report: `{module}`", "",
             f"cosmic-ray, operators and tests of tools/mutation.toml ({', '.join(load_plan()['modules'][module]['tests'])}; "
             "those that run a mutant's line first, then the rest); "
             f"lines: {summary['lines']}; {summary['seconds']} s this run"
             + (f"; **{pending} mutants not yet run** (the run was stopped; `./dev mutate {module}` goes on)" if pending else "")
             + ".", "",
             "| mutants | killed | survived | timeout | incompetent | error | caught |",
             "|---|---|---|---|---|---|---|",
             f"| {len(mutants)} | {counts['killed']} | {counts['survived']} | {counts['timeout']} | "
             f"{counts['incompetent']} | {counts['error']} | {100.0 * caught / max(len(mutants), 1):.1f} % |", "",
             "A timeout (the tests ran past 3x the baseline, a mutant that hangs or diverges) counts as caught.", ""]
    survivors = [m for m in mutants if m["status"] == "survived"]
    lines += [f"## Survivors ({len(survivors)})", ""]
    for m in survivors:
        lines += [f"### {m['operator']} at line {m['line']}:{m['col']} (job {m['id'][:8]})", "", "```diff", m["diff"], "```", ""]
    md.write_text("\n".join(lines) + "\n" + HAND_MARK + (hand if hand else "\n"))
    return summary


def session_key(module: str, base: str | None, plan: dict) -> str:
    """What a module's results depend on: its source, the lines asked for, its tests and the
    operators (not the other modules' entries, so adding one restarts no session)."""
    import hashlib

    lines = sorted(changed_lines(module, base)) if base else None
    mine = (lines, plan["modules"][module], plan["operators"])
    return hashlib.sha256((ROOT / module).read_bytes() + repr(mine).encode()).hexdigest()


def carry_report(session: Path, report: Path, key: str) -> int:
    """Give a fresh session the outcomes of the mutants a report written under the same key
    holds (a committed report on a fresh clone: the run goes on from it). Returns how many."""
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import TestOutcome, WorkerOutcome, WorkResult

    if not report.exists():
        return 0
    held = json.loads(report.read_text())
    if held["summary"].get("key") != key:
        return 0
    outcomes = {(m["operator"], m["occurrence"]): m for m in held["mutants"]}
    carried = 0
    with use_db(str(session), WorkDB.Mode.open) as db:
        for item in list(db.pending_work_items):
            m = item.mutations[0]
            found = outcomes.get((m.operator_name.removeprefix("core/"), m.occurrence))
            if found is None or found["line"] != m.start_pos[0] or found["col"] != m.start_pos[1]:
                continue
            status = found["status"]
            if status == "error":
                result = WorkResult(worker_outcome=WorkerOutcome.ABNORMAL, diff=found["diff"])
            else:
                test = {"killed": TestOutcome.KILLED, "timeout": TestOutcome.KILLED,
                        "survived": TestOutcome.SURVIVED, "incompetent": TestOutcome.INCOMPETENT}[status]
                result = WorkResult(worker_outcome=WorkerOutcome.NORMAL, test_outcome=test, diff=found["diff"],
                                    output="timeout" if status == "timeout" else None)
            db.set_result(item.job_id, result)
            carried += 1
    return carried


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# cosmic-ray's own http-worker listens on every interface; this one serves the same handler on
# loopback only. It mutates the files under its working directory: each has a scratch copy.
WORKER = """
import sys
from aiohttp import web
from cosmic_ray.distribution.http import handle_mutate_and_test
app = web.Application()
app.add_routes([web.post("/", handle_mutate_and_test)])
web.run_app(app, host="127.0.0.1", port=int(sys.argv[1]), print=None)
"""


def start_worker(work: Path, port: int) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", WORKER, str(port)], cwd=work, start_new_session=True,
                            env={**os.environ, WARM_ENV: str(work / ".numba-warm")})
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"mutate: a mutation worker exited at start (code {proc.returncode})")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
            return proc
        except OSError:
            time.sleep(0.2)
    os.killpg(proc.pid, 9)
    raise SystemExit(f"mutate: a mutation worker did not listen on 127.0.0.1:{port} within 60 s")


def write_config(config: Path, module: str, timeout: float, urls: list[str]) -> None:
    distributor = ('[cosmic-ray.distributor]\nname = "http"\n[cosmic-ray.distributor.http]\n'
                   f"worker-urls = {json.dumps(urls)}\n") if urls else '[cosmic-ray.distributor]\nname = "local"\n'
    config.write_text(
        "[cosmic-ray]\n"
        f'module-path = "{module}"\n'
        f"timeout = {timeout:.0f}\n"
        "excluded-modules = []\n"
        f'test-command = "{sys.executable} tools/mutate.py --run-tests {module}"\n' + distributor)


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, 9)
    proc.wait()


def mutate(module: str, base: str | None, out_dir: Path, jobs_timeout: float | None,
           budget: float | None, state_dir: Path = ROOT / "out" / "mutation", jobs: int = 1) -> dict:
    """Run (or go on with) `module`'s session; with `budget` s, stop after that long and report
    what is done: the session (out/mutation/, ignored by git) resumes where it stopped, as
    long as the module's source and the lines asked for are unchanged. With `jobs` > 1, that
    many mutants are tested at once, each worker in a scratch copy of its own."""
    plan = load_plan()
    entry = plan["modules"][module]
    state = state_dir / slug(module)
    key = session_key(module, base, plan)
    session, stamp = state / "session.sqlite", state / "key"
    if not (session.exists() and stamp.exists() and stamp.read_text() == key):
        shutil.rmtree(state, ignore_errors=True)
    state.mkdir(parents=True, exist_ok=True)
    works = [scratch_copy() for _ in range(jobs)]
    workers: list[subprocess.Popen] = []
    started = time.monotonic()
    try:
        lines = changed_lines(module, base) if base else None
        if lines is not None and not lines:
            print(f"mutate: {module}: no lines changed since {base}", file=sys.stderr)
            return write_report(module, [], 0.0, out_dir, base)
        config = state / "cosmic-ray.toml"
        # the unmutated tests, once per scratch copy (all at once, as the mutants will run):
        # they must pass, and the kernels they compile (with this copy's paths and stamps) are
        # the warm cache of every mutant's run in that copy. A module without kernels runs
        # them under coverage too; one with kernels gets a coverage run of its own (`select_by_coverage`)
        compiled = "numba" in (ROOT / module).read_text()
        t0 = time.monotonic()
        baselines = []
        for work in works:
            (work / ".numba-warm").mkdir()
            shutil.copy2(work / module, work / ORIGINAL)
            baselines.append(subprocess.Popen(
                [sys.executable, "-m", "pytest", *pytest_args(entry), *([] if compiled else coverage_args(module)),
                 "-p", "tools.mutate_timing"],
                cwd=work, stdout=subprocess.DEVNULL,
                env={**os.environ, "NUMBA_CACHE_DIR": str(work / ".numba-warm"), "PYTHONPATH": str(work),
                     "COVERAGE_FILE": str(work / COVERAGE_DATA), DURATIONS_ENV: str(work / DURATIONS)}))
        if any(b.wait() != 0 for b in baselines):
            raise SystemExit(f"mutate: {module}: the unmutated tests fail; fix them first")
        baseline = time.monotonic() - t0
        if compiled:
            select_by_coverage(module, entry, works, limit=max(10.0 * baseline, 600.0))
        else:
            for work in works:
                (work / SELECTION).write_text(json.dumps(lines_to_tests(work / COVERAGE_DATA, work / module)))
        add_durations(works)
        os.environ[WARM_ENV] = str(works[0] / ".numba-warm")   # the local distributor's test commands inherit it
        if session.exists() and config.exists():
            with open(config, "rb") as f:
                timeout = float(tomllib.load(f)["cosmic-ray"]["timeout"])
        else:
            timeout = jobs_timeout or max(3.0 * baseline, baseline + 30.0)
        if jobs > 1:
            ports = [free_port() for _ in works]
            workers = [start_worker(work, port) for work, port in zip(works, ports)]
            write_config(config, module, timeout, [f"http://127.0.0.1:{p}" for p in ports])
        else:
            write_config(config, module, timeout, [])
        if not session.exists():
            cosmic(["init", str(config), str(session)], works[0])
            total, selected = filter_session(session, plan["operators"]["keep"], lines)
            carried = carry_report(session, out_dir / f"{slug(module)}.json", key)
            stamp.write_text(key)
            if carried:
                print(f"mutate: {module}: {carried} mutants carried from {out_dir / (slug(module) + '.json')}",
                      file=sys.stderr, flush=True)
            print(f"mutate: {module}: {selected} of {total} mutants, baseline {baseline:.1f} s, "
                  f"timeout {timeout:.0f} s, {jobs} at a time", file=sys.stderr, flush=True)
        exe = Path(sys.executable).with_name("cosmic-ray")
        proc = subprocess.Popen([str(exe), "--verbosity", "ERROR", "exec", str(config), str(session)],
                                cwd=works[0], start_new_session=True)
        try:
            proc.wait(timeout=budget)
        except subprocess.TimeoutExpired:
            stop(proc)   # the mutants under test are lost with the scratch copies; they rerun next time
            print(f"mutate: {module}: stopped after {budget:.0f} s; run again to go on", file=sys.stderr)
        mutants = collect(session)
        pending = pending_count(session)
        return {**write_report(module, mutants, time.monotonic() - started, out_dir, base, pending, key),
                "pending": pending}
    finally:
        for worker in workers:
            stop(worker)
        for work in works:
            shutil.rmtree(work, ignore_errors=True)


def pending_count(session: Path) -> int:
    from cosmic_ray.work_db import WorkDB, use_db

    with use_db(str(session), WorkDB.Mode.open) as db:
        return sum(1 for _ in db.pending_work_items)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="./dev mutate", description=__doc__.split("\n\n")[0])
    ap.add_argument("modules", nargs="*", help="modules to mutate (default: all of tools/mutation.toml)")
    ap.add_argument("--changed", metavar="BASE", help="only mutants on lines changed since this git revision")
    ap.add_argument("--out", default=str(ROOT / "results" / "mutation"), help="report folder")
    ap.add_argument("--timeout", type=float, help="s per mutant (default: 3x the baseline run, at least +30 s)")
    ap.add_argument("--budget", type=float, metavar="S", help="stop each module after S seconds (resumable)")
    ap.add_argument("--jobs", type=int, default=1, metavar="N",
                    help="mutants tested at once, one per core (default 1)")
    ap.add_argument("--report", action="store_true", help="only rewrite the reports from the sessions so far")
    ap.add_argument("--state", default=str(ROOT / "out" / "mutation"), help="where the resumable sessions live")
    ap.add_argument("--run-tests", metavar="MODULE", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.run_tests:
        return run_tests(args.run_tests)
    plan = load_plan()["modules"]
    modules = args.modules or sorted(plan, key=lambda m: (ROOT / m).stat().st_size)
    unknown = [m for m in modules if m not in plan]
    if unknown:
        print(f"mutate: unknown module {unknown[0]!r}; known: {', '.join(plan)}", file=sys.stderr)
        return 2
    if not 1 <= args.jobs <= 64:
        print(f"mutate: --jobs must be 1-64, got {args.jobs}", file=sys.stderr)
        return 2
    if args.report:
        for module in modules:
            session = Path(args.state) / slug(module) / "session.sqlite"
            stamp = session.with_name("key")
            if session.exists():
                pending = pending_count(session)
                s = write_report(module, collect(session), 0.0, Path(args.out), args.changed, pending,
                                 stamp.read_text() if stamp.exists() else None)
                print(f"mutate: {module}: {s['mutants']} mutants run, {pending} not yet run", flush=True)
        return 0
    for module in modules:
        s = mutate(module, args.changed, Path(args.out), args.timeout, args.budget, Path(args.state), args.jobs)
        print(f"mutate: {module}: {s['mutants']} mutants run, {s['killed']} killed, {s['survived']} survived, "
              f"{s['timeout']} timeout, {s.get('pending', 0)} not yet run ({s['seconds']} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
