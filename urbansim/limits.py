"""Reading the files a user hands in (city JSON, gains and experiment TOML, a sweep's JSON)
safely: bounded in size and nesting, decoded as UTF-8, parsed by `json` and `tomllib` only.

Every failure is a `ConfigError` naming the file, what was found and what is allowed, before
anything large is allocated: the size is checked before the file is read (and the read
itself stops one byte past the bound, so a device like /dev/zero cannot fill memory), the
nesting while the parsed data is walked (a parser that recurses past Python's limit is
reported the same way, not as a `RecursionError`).

The bounds, with every other size a file or flag can set, are listed in the README
("Reliability").
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any, Callable

from urbansim.errors import ConfigError

MAX_INPUT_BYTES = 32 * 1024 * 1024  # bytes in one input file: ten thousand detailed buildings fit in a tenth
MAX_NESTING = 64                    # levels of arrays and tables in one input file; ours use at most 5


def read_text(path: str | Path, what: str) -> str:
    """The UTF-8 text of `path` (a `what`: "city file", "gains file", ...), at most
    `MAX_INPUT_BYTES` long; ConfigError(path) for anything else."""
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            data = handle.read(MAX_INPUT_BYTES + 1)
    except OSError as exc:
        raise ConfigError(str(path), f"cannot read {what}: {exc.strerror or exc}") from None
    if len(data) > MAX_INPUT_BYTES:
        raise ConfigError(str(path), f"is larger than {MAX_INPUT_BYTES} bytes, the most a {what} may hold")
    return decode(data, str(path), what)


def decode(data: bytes, where: str, what: str) -> str:
    """`data` as UTF-8 text; ConfigError(where) naming the first byte that is not."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(where, f"is not UTF-8 text: byte {exc.object[exc.start]:#04x} at offset {exc.start} "
                                 f"(a {what} must be UTF-8)") from None


def _parse(text: str, where: str, loads: Callable[[str], Any], error: type[Exception], kind: str) -> Any:
    """`loads(text)`, bounded in nesting; ConfigError(where) when it is not `kind`."""
    try:
        data = loads(text)
    except error as exc:
        raise ConfigError(where, f"is not valid {kind}: {exc}") from None
    except RecursionError:
        raise _too_deep(where, None) from None
    check_nesting(data, where)
    return data


def parse_json(text: str, where: str) -> Any:
    """`json.loads(text)`, bounded in nesting; ConfigError(where) when it is not JSON."""
    return _parse(text, where, json.loads, json.JSONDecodeError, "JSON")


def parse_toml(text: str, where: str) -> dict[str, Any]:
    """`tomllib.loads(text)`, bounded in nesting; ConfigError(where) when it is not TOML."""
    return _parse(text, where, tomllib.loads, tomllib.TOMLDecodeError, "TOML")


def load_json(path: str | Path, what: str) -> Any:
    """Read and parse a JSON `what` file with every bound above."""
    return parse_json(read_text(path, what), str(path))


def load_toml(path: str | Path, what: str) -> dict[str, Any]:
    """Read and parse a TOML `what` file with every bound above."""
    return parse_toml(read_text(path, what), str(path))


def nesting(data: Any, stop: int | None = None) -> int:
    """Levels of lists and dicts in `data` (a scalar is 0), walked level by level without
    recursion; stops counting past `stop`."""
    containers = (list, tuple, dict)
    level = [data] if isinstance(data, containers) else []
    depth = 0
    while level and (stop is None or depth <= stop):
        depth += 1
        below: list[Any] = []
        for value in level:
            below.extend([v for v in (value.values() if isinstance(value, dict) else value)
                          if isinstance(v, containers)])
        level = below
    return depth


def check_nesting(data: Any, where: str) -> None:
    depth = nesting(data, stop=MAX_NESTING)
    if depth > MAX_NESTING:
        raise _too_deep(where, depth)


def _too_deep(where: str, depth: int | None) -> ConfigError:
    found = "deeper than the parser can follow" if depth is None else f"more than {MAX_NESTING} levels deep"
    return ConfigError(where, f"is nested {found}; at most {MAX_NESTING} levels of arrays and tables are allowed")
