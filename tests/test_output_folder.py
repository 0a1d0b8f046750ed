"""One commit point per output folder (urbansim.atomic.OutputFolder, eval.mission.open_out_dir)."""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from urbansim.atomic import FolderInUse, OutputFolder, live_owner
from urbansim.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def _write(folder: Path, **files: str) -> None:
    for name, text in files.items():
        (folder / name).write_text(text)


def test_files_appear_only_at_the_commit(tmp_path):
    target = tmp_path / "a" / "b" / "run"
    out = OutputFolder(target)
    staging = out.open()
    _write(staging, **{"metrics.json": "{}", "timeseries.csv": "t\n"})
    assert not target.exists() and staging.parent == target.parent
    assert out.commit()
    assert sorted(os.listdir(target)) == ["metrics.json", "timeseries.csv"]
    assert os.listdir(target.parent) == ["run"]   # no staging folder, no lock left beside it


def test_a_commit_replaces_an_earlier_result_whole(tmp_path):
    target = tmp_path / "run"
    for text, names in (("old", ("metrics.json", "mission.png")), ("new", ("metrics.json",))):
        out = OutputFolder(target, owned=("*.json", "*.png"))
        staging = out.open()
        _write(staging, **{n: text for n in names})
        out.commit()
    # the old folder's extra file went with it: the folder is the new run's, nothing else
    assert os.listdir(target) == ["metrics.json"] and (target / "metrics.json").read_text() == "new"
    assert os.listdir(tmp_path) == ["run"]


def test_without_replace_an_existing_target_is_kept(tmp_path):
    target = tmp_path / "run"
    target.mkdir()
    (target / "metrics.json").write_text("first")
    out = OutputFolder(target, replace=False)
    _write(out.open(), **{"metrics.json": "second"})
    assert out.commit() is False
    assert (target / "metrics.json").read_text() == "first" and os.listdir(tmp_path) == ["run"]


def test_an_abort_leaves_nothing_not_even_the_parents_it_made(tmp_path):
    (tmp_path / "kept").mkdir()
    target = tmp_path / "kept" / "new" / "deeper" / "run"
    with pytest.raises(RuntimeError):
        with OutputFolder(target) as staging:
            _write(staging, **{"metrics.json": "{}"})
            raise RuntimeError("the run failed")
    assert os.listdir(tmp_path / "kept") == []


def test_a_folder_in_use_is_refused_and_free_again_after_commit(tmp_path):
    target = tmp_path / "run"
    first = OutputFolder(target)
    first.open()
    owner = live_owner(first.staging)
    assert owner["pid"] == os.getpid() and owner["host"]
    with pytest.raises(FolderInUse, match=f"pid {os.getpid()}"):
        OutputFolder(target).open()
    first.commit()
    second = OutputFolder(target)
    second.open()
    second.commit()


def test_a_killed_owners_lock_is_stale_and_taken_over(tmp_path):
    target = tmp_path / "run"
    # a process that claims the folder and is SIGKILLed while holding it
    code = (f"import sys, time; sys.path.insert(0, {str(ROOT)!r}); from urbansim.atomic import OutputFolder;"
            f"s = OutputFolder({str(target)!r}).open(); (s / 'run.mcap').write_text('half');"
            f"print('claimed', flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "claimed"
        staging = tmp_path / ".run.writing"
        assert live_owner(staging)["pid"] == proc.pid   # alive: in use
        with pytest.raises(FolderInUse, match=str(proc.pid)):
            OutputFolder(target).open()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert live_owner(staging) is None and (staging / "run.mcap").exists()   # dead: stale
    out = OutputFolder(target)
    assert not (out.open() / "run.mcap").exists()   # taken over: the dead run's files are gone
    out.commit()
    assert os.listdir(tmp_path) == ["run"]


def test_a_target_holding_foreign_files_is_never_replaced(tmp_path):
    target = tmp_path / "mine"
    target.mkdir()
    (target / "notes.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match="notes.txt"):
        OutputFolder(target, owned=("metrics.json",)).open()
    assert (target / "notes.txt").read_text() == "keep me" and os.listdir(tmp_path) == ["mine"]
    (tmp_path / "file").write_text("x")
    with pytest.raises(NotADirectoryError):
        OutputFolder(tmp_path / "file").open()


def test_files_and_folders_respect_the_umask(tmp_path):
    previous = os.umask(0o027)
    try:
        out = OutputFolder(tmp_path / "new" / "run")
        staging = out.open()
        from urbansim.atomic import write_atomic
        write_atomic(staging / "metrics.json", "{}")
        out.commit()
    finally:
        os.umask(previous)
    assert stat.S_IMODE((tmp_path / "new" / "run").stat().st_mode) == 0o750
    assert stat.S_IMODE((tmp_path / "new" / "run" / "metrics.json").stat().st_mode) == 0o640


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "eval.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)


def test_a_run_into_a_busy_folder_is_one_line_and_exit_2(tmp_path):
    target = tmp_path / "busy"
    holder = OutputFolder(target)
    holder.open()
    try:
        result = _cli("run", "--steps", "2", "--agents", "1", "--points", "100", "--out", str(target), "--quiet")
    finally:
        holder.abort()
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    assert lines[0].startswith("urbansim: error: out:") and f"pid {os.getpid()}" in lines[0]
    assert os.listdir(tmp_path) == []


def test_a_failing_run_leaves_no_folder(tmp_path):
    from eval.mission import MissionConfig, open_out_dir, run_mission

    out = tmp_path / "deep" / "run"
    # an option the planner rejects only once the mission is built
    with pytest.raises(ConfigError):
        run_mission(MissionConfig(agents=1, steps=2, points=100, planner="rectangular",
                                  planner_options=(("no_such_option", 1),)), out_dir=out)
    assert os.listdir(tmp_path) == []
    with pytest.raises(ConfigError, match="not a folder"):
        (tmp_path / "f").write_text("x")
        open_out_dir(tmp_path / "f")


def test_city_writes_its_four_files_at_once_and_replaces_its_own_folder(tmp_path):
    out = tmp_path / "city"
    for seed in ("1", "2"):
        result = _cli("city", "--preset", "short-sparse", "--seed", seed, "--agents", "2", "--out", str(out))
        assert result.returncode == 0, result.stderr
    assert sorted(os.listdir(out)) == ["city.glb", "city.json", "city.png", "city.xml"]
    from urbansim.citygen import preset_city
    assert (out / "city.json").read_text() == preset_city("short-sparse", 2).to_json()   # the second run's
    assert os.listdir(tmp_path) == ["city"]


def test_the_writability_check_names_no_file_in_the_folder(tmp_path, monkeypatch):
    # a run killed during its output check must not leave a stray file in an earlier result:
    # where the filesystem has unnamed files (Linux, ext4 and tmpfs) no name is ever created
    import tempfile

    from eval.outputs import check_file, check_folder

    def named_probe(*args, **kwargs):
        raise AssertionError("the check created a named file")

    monkeypatch.setattr(tempfile, "mkstemp", named_probe)
    result = tmp_path / "run"
    result.mkdir()
    (result / "metrics.json").write_text("{}")
    assert check_folder(result, "--out", files=("metrics.json",)) == result
    assert check_folder(tmp_path / "new" / "deeper", "--out") == tmp_path / "new" / "deeper"
    assert check_file(result / "log.mcap", "--log") == result / "log.mcap"
    assert sorted(os.listdir(tmp_path)) == ["run"] and os.listdir(result) == ["metrics.json"]
    monkeypatch.undo()   # procfs has no unnamed files: the named probe answers there
    with pytest.raises(ConfigError, match="cannot write"):
        check_folder("/proc/urbansim-cannot-write-here", "--out")
