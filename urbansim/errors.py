"""Errors that mean "the input is wrong", as opposed to bugs.

Every user-facing entry point (the command line, config loaders, asset loaders) raises
`ConfigError` for bad input. The command line turns it into one line on stderr and exit
code 2; library callers can catch it and read `field` to know what to fix.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A user-supplied value is out of range, malformed or inconsistent.

    `field` names the offending input (a config key, CLI flag or file path) so the
    message can say what to change and to what.
    """

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.detail = message
        super().__init__(f"{field}: {message}")


def require(condition: bool, field: str, message: str) -> None:
    """Raise `ConfigError(field, message)` unless `condition` holds."""
    if not condition:
        raise ConfigError(field, message)


def require_positive(value: float, field: str, unit: str = "") -> None:
    """Reject zero, negative and non-finite numbers."""
    import math

    suffix = f" {unit}" if unit else ""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ConfigError(field, f"must be a finite number > 0{suffix}, got {value!r}")


def require_range(value: float, field: str, low: float, high: float, unit: str = "",
                  low_open: bool = False, high_open: bool = False) -> None:
    """Reject values outside [low, high] (open ends where asked) and non-finite ones."""
    import math

    ok = isinstance(value, (int, float)) and math.isfinite(value)
    if ok:
        ok = (value > low if low_open else value >= low) and (
            value < high if high_open else value <= high)
    if not ok:
        left = "(" if low_open else "["
        right = ")" if high_open else "]"
        suffix = f" {unit}" if unit else ""
        raise ConfigError(field, f"must be in {left}{low}, {high}{right}{suffix}, got {value!r}")


def reject_unknown_keys(data: dict, dataclass_type: type, field: str) -> None:
    """Raise `ConfigError(field)` if `data` has keys that are not fields of `dataclass_type`."""
    from dataclasses import fields

    known = {f.name for f in fields(dataclass_type)}
    unknown = set(data) - known
    if unknown:
        raise ConfigError(field, f"unknown keys {sorted(unknown)}; allowed: {sorted(known)}")
