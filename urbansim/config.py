"""One way to declare a config field: its unit, range, default and meaning.

Every config in urbansim (the mission, the world, the camera, each planner, the controller
gains) is a frozen dataclass deriving from `Config` whose fields are declared with
`param(...)`. From that one declaration come

* `validate()`: every field checked against its type and range, then the class's
  cross-field `check()`; the first problem raises `ConfigError(field, "must be ..., got ...")`,
  the one line the command line prints with exit code 2;
* `describe()`: (name, default, unit, allowed, meaning) rows for docs, tables and help text;
* `to_dict()` / `from_dict()`: plain data for JSON and TOML, unknown keys refused.

The allowed range is written once, in the field, so the error message, the docs and the
command line's help always say the same thing.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, field, fields, replace
from typing import Any, ClassVar, Iterator, TypeVar

import numpy as np

from urbansim.errors import ConfigError

C = TypeVar("C", bound="Config")

_INTEGRAL = (int, np.integer)
_REAL = (int, float, np.integer, np.floating)
_BOOLEAN = (bool, np.bool_)


def param(default: Any = MISSING, unit: str = "", *, low: float | None = None, high: float | None = None,
          low_open: bool = False, high_open: bool = False, choices: tuple[Any, ...] | None = None,
          optional: bool = False, kind: str | None = None, doc: str = "", section: str | None = None,
          default_factory: Any = MISSING) -> Any:
    """A config field with its unit, allowed range and one-line meaning.

    `kind` (bool, int, float, str) is taken from the default's type unless given; `optional`
    fields also accept None; `choices` restricts a value to a fixed set; `section` groups
    the field in a file with sections (the gains TOML).
    """
    if kind is None:
        probe = default if default is not MISSING else None
        kind = ("bool" if isinstance(probe, bool) else "int" if isinstance(probe, int)
                else "float" if isinstance(probe, float) else "str" if isinstance(probe, str) else "any")
    meta = {"unit": unit, "low": low, "high": high, "low_open": low_open, "high_open": high_open,
            "choices": choices, "optional": optional, "kind": kind, "doc": doc, "section": section}
    if default_factory is not MISSING:
        return field(default_factory=default_factory, metadata=meta)
    return field(default=default, metadata=meta)


def same_as(config_type: type, name: str) -> Any:
    """A field declared like `config_type`'s field `name` (same default, unit, range and
    meaning): a config that exposes another's field declares it once, where it lives."""
    for f in fields(config_type):
        if f.name == name:
            if f.default_factory is not MISSING:
                return field(default_factory=f.default_factory, metadata=f.metadata)
            return field(default=f.default, metadata=f.metadata)
    raise KeyError(f"{config_type.__name__} has no field {name!r}")


@dataclass(frozen=True)
class FieldInfo:
    """What `describe()` says of one field."""

    name: str
    default: Any
    unit: str
    allowed: str
    doc: str
    kind: str
    section: str | None


def allowed_text(meta: dict[str, Any]) -> str:
    """The allowed values of a field as the error message and the help text say them."""
    kind = meta.get("kind", "any")
    unit = meta.get("unit") or ""
    unit = "" if unit in ("", "-") else f" {unit}"
    none = " or none" if meta.get("optional") else ""
    if meta.get("choices"):
        return f"one of {', '.join(str(c) for c in meta['choices'])}{none}"
    if kind == "bool":
        return f"true or false{none}"
    if kind == "str":
        return f"a text{none}"
    low, high = meta.get("low"), meta.get("high")
    noun = "a whole number" if kind == "int" else "a finite number"
    if low is None and high is None:
        return f"{noun}{unit}{none}"
    if kind == "int" and high is None and not meta.get("low_open"):
        return f"{noun} >= {_num(low)}{unit}{none}"
    left = "(" if meta.get("low_open") or low is None else "["
    right = ")" if meta.get("high_open") or high is None else "]"
    span = f"{left}{'-inf' if low is None else _num(low)}, {'inf' if high is None else _num(high)}{right}"
    return f"{noun} in {span}{unit}{none}"


def _num(value: float) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def check_value(label: str, value: Any, meta: dict[str, Any]) -> Any:
    """`value` if it is allowed by the field metadata `meta`, else `ConfigError(label)`.

    Integers given for a float field come back as floats.
    """
    kind = meta.get("kind", "any")
    if value is None and meta.get("optional"):
        return None

    def bad() -> ConfigError:
        return ConfigError(label, f"must be {allowed_text(meta)}, got {value!r}")

    choices = meta.get("choices")
    if choices:
        if isinstance(value, _BOOLEAN) and not any(isinstance(c, bool) for c in choices):
            raise bad()
        if value not in choices:
            raise bad()
        return value
    if kind == "bool":
        if not isinstance(value, _BOOLEAN):
            raise bad()
        return bool(value)
    if kind == "str":
        if not isinstance(value, str):
            raise bad()
        return value
    if kind == "any":
        return value
    if kind == "int":
        if isinstance(value, _BOOLEAN) or not isinstance(value, _INTEGRAL):
            raise bad()
        number = float(value)
        value = int(value)
    else:
        if isinstance(value, _BOOLEAN) or not isinstance(value, _REAL):
            raise bad()
        number = float(value)
        if not math.isfinite(number):
            raise bad()
        value = number
    low, high = meta.get("low"), meta.get("high")
    if low is not None and (number <= low if meta.get("low_open") else number < low):
        raise bad()
    if high is not None and (number >= high if meta.get("high_open") else number > high):
        raise bad()
    return value


class Config:
    """Base of every frozen config dataclass: validation, description and dict round trip."""

    #: prefix of every field name in messages (e.g. "camera" gives "camera.fov_deg")
    field_prefix: ClassVar[str] = ""

    @classmethod
    def label(cls, name: str) -> str:
        """The name a message uses for field `name`."""
        meta = cls._meta(name)
        section = meta.get("section")
        base = f"{section}.{name}" if section else name
        return f"{cls.field_prefix}.{base}" if cls.field_prefix else base

    @classmethod
    def _meta(cls, name: str) -> dict[str, Any]:
        for f in fields(cls):  # type: ignore[arg-type]
            if f.name == name:
                return dict(f.metadata)
        raise KeyError(name)

    @classmethod
    def declared(cls) -> Iterator[Any]:
        """The dataclass fields declared with `param`."""
        return (f for f in fields(cls) if "kind" in f.metadata)  # type: ignore[arg-type]

    def validate(self: C) -> C:
        """Raise `ConfigError` naming the first field out of range; returns self."""
        for f in self.declared():
            check_value(self.label(f.name), getattr(self, f.name), dict(f.metadata))
        self.check()
        return self

    def check(self) -> None:
        """Rules between fields; subclasses extend and raise `ConfigError`."""

    @classmethod
    def describe(cls) -> list[FieldInfo]:
        """One row per field: name, default, unit, allowed values, meaning."""
        rows = []
        for f in cls.declared():
            m = f.metadata
            default = f.default if f.default is not MISSING else (
                f.default_factory() if f.default_factory is not MISSING else None)
            rows.append(FieldInfo(f.name, default, m.get("unit") or "", allowed_text(dict(m)), m.get("doc", ""),
                                  m.get("kind", "any"), m.get("section")))
        return rows

    def to_dict(self) -> dict[str, Any]:
        """The declared fields as plain data."""
        return {f.name: getattr(self, f.name) for f in self.declared()}

    @classmethod
    def from_dict(cls: type[C], data: Any, where: str = "config") -> C:
        """Build and validate from a mapping; unknown keys and bad values are `ConfigError`s."""
        if not isinstance(data, dict):
            raise ConfigError(where, f"must be a table of key = value, got {type(data).__name__}")
        known = {f.name: f for f in cls.declared()}
        unknown = sorted(str(k) for k in data if k not in known)
        if unknown:
            raise ConfigError(where, f"unknown key {unknown[0]!r}; allowed: {', '.join(sorted(known))}")
        values = {k: check_value(cls.label(k), v, dict(known[k].metadata)) for k, v in data.items()}
        return cls(**values).validate()  # type: ignore[call-arg]

    def replace(self: C, **values: Any) -> C:
        """A validated copy with some fields replaced; unknown names are `ConfigError`s."""
        known = {f.name for f in self.declared()}
        for key in values:
            if key not in known:
                raise ConfigError(key, f"unknown field of {type(self).__name__}; allowed: {', '.join(sorted(known))}")
        return replace(self, **values).validate()  # type: ignore[type-var]


def require(condition: bool, field_name: str, message: str) -> None:
    """Raise `ConfigError(field_name, message)` unless `condition` holds (cross-field rules)."""
    if not condition:
        raise ConfigError(field_name, message)


def reject_unknown(data: dict[str, Any], known: Any, where: str) -> None:
    """Raise `ConfigError(where)` if `data` has a key that is not in `known`."""
    allowed = sorted(known)
    unknown = sorted(str(k) for k in data if k not in allowed)
    if unknown:
        raise ConfigError(where, f"unknown keys {unknown}; allowed: {allowed}")


def check_count(label: str, value: Any, low: int = 1, high: int | None = None) -> int:
    """A whole number in [low, high]; the check for counts handed to functions directly."""
    return check_value(label, value, {"kind": "int", "low": low, "high": high})
