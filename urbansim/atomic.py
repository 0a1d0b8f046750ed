"""Atomic file writes: a reader (or a killed run) never sees half a file."""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomic(path: str | Path, content: str | bytes) -> None:
    """Write `content` to a temporary sibling of `path`, fsync it, then rename it over.

    The file gets the mode an ordinary write would (0666 less the umask), not the
    temporary file's private 0600.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as handle:
            handle.write(content.encode() if isinstance(content, str) else content)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# -- one commit point per output folder --------------------------------------------------
#
# A run writes its whole folder into a staging folder beside the target, `.NAME.writing`,
# and renames it into place at the end: the folder appears complete or not at all. The
# staging folder is also the lock: it is born (by renaming a private folder onto its name,
# which fails while it exists) holding `.owner`, the owner's pid, host and start time, and
# the owner keeps an exclusive flock on that file for as long as it lives. The kernel drops
# a flock when its process dies, SIGKILL included, so a staging folder whose `.owner` can be
# locked is stale: its run died, and the next run on the same target removes it and takes
# over. A dead run's staging folder is the one thing a SIGKILL can leave (no process cleans
# up after its own SIGKILL); it is hidden, names its dead owner, and holds the flight log
# flown so far, readable with `urbansim log --partial`.
#
# An existing target is replaced by exchanging the two names in one renameat2 call
# (RENAME_EXCHANGE, Linux 3.15+ on local file systems), so readers see the old folder or
# the new one, never neither; where the call is missing the old folder is renamed aside
# first, which leaves a window of two renames.

OWNER_FILE = ".owner"
STAGING_SUFFIX = ".writing"   # a staging folder is .NAME.writing
_RENAME_EXCHANGE = 2


class FolderInUse(OSError):
    """Another live run holds the output folder."""


def _host() -> str:
    import socket
    return socket.gethostname()


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _exchange(a: Path, b: Path) -> bool:
    """Swap the names `a` and `b` atomically; False where the system cannot."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd = -100
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (22, 38, 95):  # EINVAL, ENOSYS, EOPNOTSUPP: the file system cannot exchange
        return False
    raise OSError(err, os.strerror(err), str(a))


def _remove(path: Path) -> None:
    import shutil
    shutil.rmtree(path, ignore_errors=True)
    if path.exists() or path.is_symlink():
        path.unlink(missing_ok=True)


class OutputFolder:
    """A run's output folder with one commit point: `open()`, write into the folder it
    returns, then `commit()` (or `abort()`, which `with` calls on an exception).

    `replace`: an existing target is swapped for the new one; otherwise `commit()` leaves
    it and returns False (a sweep's finished run). Files and folders get the modes the
    umask gives. Raises `FolderInUse` while another live run holds the same target, and
    OSError where the parent cannot be written.
    """

    def __init__(self, target: str | Path, replace: bool = True, owned: tuple[str, ...] = ()) -> None:
        self.target = Path(target)
        self.replace = replace
        self.owned = owned   # glob patterns of the files a replaced target may hold
        self.staging = self.target.parent / f".{self.target.name}{STAGING_SUFFIX}"
        self._fd: int | None = None
        self._made: list[Path] = []   # parents this run created, removed again on abort
        self.committed = False

    # -- the lock ----------------------------------------------------------------------
    def owner(self) -> dict | None:
        """The staging folder's owner if it is alive, None if there is none or it is dead."""
        return live_owner(self.staging)

    def open(self) -> Path:
        """Take the target: create its parents, claim the staging folder; returns it.

        An existing target must be a folder that holds only files matching `owned` (an
        earlier run's results): replacing it must never delete anything else."""
        self.check_replaceable()
        parent = self.target.parent
        missing = []
        p = parent
        while not p.exists():
            missing.append(p)
            p = p.parent
        parent.mkdir(parents=True, exist_ok=True)
        self._made = missing   # deepest first
        try:
            self._claim()
        except BaseException:
            self._remove_made()
            raise
        return self.staging

    def check_replaceable(self) -> None:
        """Raise NotADirectoryError or FileExistsError where an existing target must be kept."""
        target = self.target
        if not (target.exists() or target.is_symlink()) or not self.replace:
            return
        if target.is_symlink() or not target.is_dir():
            raise NotADirectoryError(f"{target} exists and is not a folder")
        import fnmatch
        foreign = sorted(p.name for p in target.iterdir()
                         if p.name != OWNER_FILE and not (p.is_file() and not p.is_symlink()
                                                          and any(fnmatch.fnmatch(p.name, g) for g in self.owned)))
        if foreign:
            shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3 else "")
            raise FileExistsError(f"{target} holds what a run did not write ({shown}); a run replaces its "
                                  f"whole folder: choose a new or empty folder, or remove those")

    def _claim(self) -> None:
        for _ in range(5):
            self._sweep_leftovers()
            private = self.target.parent / f".{self.target.name}{STAGING_SUFFIX}-{_host()}-{os.getpid()}"
            _remove(private)
            os.mkdir(private)
            try:
                fd = os.open(private / OWNER_FILE, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o666)
                import fcntl
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                os.write(fd, json.dumps({"pid": os.getpid(), "host": _host(),
                                         "since": time.strftime("%Y-%m-%d %H:%M:%S")}).encode())
            except BaseException:
                _remove(private)
                raise
            try:
                os.rename(private, self.staging)   # fails while a non-empty staging folder exists
            except OSError:
                os.close(fd)
                _remove(private)
                owner = live_owner(self.staging)
                if owner is not None:
                    raise FolderInUse(f"{self.target} is being written by another run "
                                      f"(pid {owner.get('pid')} on {owner.get('host')}, since "
                                      f"{owner.get('since')}); wait for it to end or choose another folder")
                _take_over(self.staging)
                continue
            self._fd = fd
            return
        raise FolderInUse(f"{self.target}: could not claim its staging folder {self.staging}")

    def _sweep_leftovers(self) -> None:
        """Private folders of runs that died between creating and claiming (name carries the pid)."""
        prefix = f".{self.target.name}{STAGING_SUFFIX}-{_host()}-"
        for stale in self.target.parent.glob(f"{_glob_escape(prefix)}*"):
            pid = stale.name[len(prefix):]
            if pid.isdigit() and not pid_alive(int(pid)):
                _remove(stale)

    # -- the commit ------------------------------------------------------------------
    def commit(self) -> bool:
        """Move the staging folder into place; True unless an existing target was kept."""
        if self._fd is None:
            raise RuntimeError("commit() before open()")
        staging, target = self.staging, self.target
        for path in staging.rglob("*"):   # durable before visible: a crash cannot publish empty files
            if path.is_file() and path.name != OWNER_FILE:
                with open(path, "rb") as handle:
                    os.fsync(handle.fileno())
        _fsync_dir(staging)
        kept = False
        if target.exists() or target.is_symlink():
            if not self.replace:
                kept = True
            elif target.is_dir() and not target.is_symlink() and _exchange(staging, target):
                pass   # staging now holds the old folder
            else:
                aside = target.parent / f".{target.name}{STAGING_SUFFIX}-{_host()}-{os.getpid()}"
                _remove(aside)
                os.rename(target, aside)
                os.rename(staging, target)
                os.rename(aside, staging)
        else:
            os.rename(staging, target)
        if not kept:
            (target / OWNER_FILE).unlink(missing_ok=True)
            _fsync_dir(target.parent)
        _remove(staging)   # the old folder, or the new one the target already had
        self._release()
        self.committed = True
        return not kept

    def abort(self) -> None:
        """Drop everything written: the staging folder, and the parents this run created."""
        if self._fd is not None:
            _remove(self.staging)
            self._release()
        self._remove_made()

    def _release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def _remove_made(self) -> None:
        for folder in self._made:
            try:
                folder.rmdir()
            except OSError:
                break

    def __enter__(self) -> Path:
        return self.open()

    def __exit__(self, kind: object, value: object, tb: object) -> None:
        if not self.committed:
            self.abort()


def _glob_escape(text: str) -> str:
    import glob
    return glob.escape(text)


def live_owner(staging: Path) -> dict | None:
    """Who holds `staging`, if they are alive; None for no staging folder or a stale one."""
    import fcntl

    try:
        fd = os.open(staging / OWNER_FILE, os.O_RDONLY)
    except FileNotFoundError:
        return None   # a folder that lost its owner file: the old half of a killed exchange
    except OSError:
        return {"pid": "?", "host": "?", "since": "?"}
    try:
        try:
            raw = os.read(fd, 4096)
            info = json.loads(raw.decode() or "{}")
        except (OSError, ValueError):
            info = {}
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return info or {"pid": "?", "host": "?", "since": "?"}
        # nobody holds the flock: its owner died (the kernel dropped the lock), unless the
        # owner runs on another host, whose locks a network file system may not show here
        host = info.get("host")
        return info if host not in (None, _host()) else None
    finally:
        os.close(fd)


def _take_over(staging: Path) -> None:
    """Remove a dead run's staging folder: moved aside first, so only one taker removes it."""
    aside = staging.parent / f"{staging.name}-{_host()}-{os.getpid()}"
    _remove(aside)
    try:
        os.rename(staging, aside)
    except FileNotFoundError:
        return
    _remove(aside)
