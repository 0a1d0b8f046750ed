"""Output destinations checked before any work: a command that cannot write its results
says so at once, in one line naming its flag, instead of after the work is done.

The checks create nothing (a probe file is made and removed in the nearest folder that
exists), so a refused command leaves the disk as it found it.
"""

from __future__ import annotations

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
        fd, probe = tempfile.mkstemp(dir=existing, prefix=".urbansim-probe-")
    except OSError as exc:
        raise ConfigError(flag, f"cannot write to {str(shown)!r}: {exc.strerror or exc}") from None
    os.close(fd)
    os.unlink(probe)
