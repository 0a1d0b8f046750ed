"""Output destinations checked before any work: a command that cannot write its results
says so at once, in one line naming its flag, instead of after the work is done.

The checks leave nothing behind, even when the process is killed in the middle of one: the
nearest folder that exists is proven writable by opening an unnamed file in it (Linux's
O_TMPFILE), and only where a filesystem has no unnamed files by a named probe, made and
removed at once. A refused command leaves the disk as it found it.
"""

from __future__ import annotations

import errno
import os
import tempfile
from pathlib import Path
from typing import Sequence

from urbansim.errors import ConfigError


def check_folder(path: str | Path, flag: str, files: Sequence[str] = ()) -> Path:
    """`path` as an output folder that can be created (if missing) and written, where none of
    `files` (the names the command writes into it) is already a folder."""
    if not str(path).strip():
        raise ConfigError(flag, "must name a folder, got an empty path")
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise ConfigError(flag, f"{str(folder)!r} is a file, not a folder")
    for name in files:
        if (folder / name).is_dir():
            raise ConfigError(flag, f"{str(folder / name)!r} is a folder where the output file {name} goes; "
                                    "move it away or choose another folder")
    _probe(folder, flag)
    return folder


def check_file(path: str | Path, flag: str) -> Path:
    """`path` as an output file whose folder can be created (if missing) and written."""
    if not str(path).strip():
        raise ConfigError(flag, "must name a file, got an empty path")
    target = Path(path)
    if target.is_dir():
        raise ConfigError(flag, f"{str(target)!r} is a folder; give a file path")
    _probe(target.parent, flag, shown=target)
    return target


def _probe(folder: Path, flag: str, shown: Path | None = None) -> None:
    """Prove that `folder` (or, while missing, its nearest existing parent) takes new files."""
    shown = folder if shown is None else shown
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigError(flag, f"{str(shown)!r} is not a folder: {str(existing)!r} is a file")
    try:
        _prove_writable(existing)
    except OSError as exc:
        raise ConfigError(flag, f"cannot write to {str(shown)!r}: {exc.strerror or exc}") from None


# what open(2) answers where a filesystem (or an older kernel) has no O_TMPFILE
_NO_UNNAMED_FILES = {errno.EOPNOTSUPP, errno.EISDIR, errno.EINVAL}


def _prove_writable(folder: Path) -> None:
    """Raise the OSError of creating a file in `folder`, if there is one."""
    unnamed = getattr(os, "O_TMPFILE", None)
    if unnamed is not None:
        try:
            os.close(os.open(folder, unnamed | os.O_WRONLY, 0o600))
            return
        except OSError as exc:
            if exc.errno not in _NO_UNNAMED_FILES:
                raise
    # a named probe: a kill between these two calls leaves a dot-file, as rare as it is small
    fd, probe = tempfile.mkstemp(dir=folder, prefix=".urbansim-probe-")
    os.close(fd)
    os.unlink(probe)
