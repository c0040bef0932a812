"""YAML in -> validated, typed, frozen objects.

Every loader validates once at the edge with the helpers below, so the core never sees raw dicts
and every mistake produces one ConfigError naming the file, the field and the fix.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from swarmctl.errors import SwarmctlError
from swarmctl.schema import SchemaError, describe, parse_yaml, suggest

__all__ = [
    "ConfigError",
    "read_yaml",
    "require",
    "optional",
    "check_keys",
    "as_mapping",
    "as_list",
    "as_number",
    "as_int",
    "as_str",
    "as_bool",
    "as_vector",
    "as_matrix",
]


class ConfigError(SwarmctlError, SchemaError):
    """A configuration mistake: `source: field: what is wrong; how to fix it`.

    Built as ``ConfigError(source, field, problem, fix)``; the schema validator
    (swarmctl/schema.py) raises it through ``load(..., error=ConfigError)``.
    """


def read_yaml(path: str | Path) -> Any:
    """Parse a YAML file (YAML 1.2 floats: ``1e-3`` is a number, see schema.parse_yaml); a missing
    file or a syntax error becomes a ConfigError."""
    import yaml

    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), "", "file not found", "give the path of an existing YAML file")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(str(p), f"byte {exc.start}", "not a text file (not UTF-8)",
                          "give the YAML file, not a binary one") from None
    except OSError as exc:
        raise ConfigError(str(p), "", f"cannot read it ({exc.strerror})",
                          "check the path and its permissions") from None
    if "\x00" in text:
        raise ConfigError(str(p), "", "not a text file (it holds NUL bytes)",
                          "give the YAML file, not a binary one")
    try:
        return parse_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "?"
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(str(p), where, f"invalid YAML ({problem})",
                          "fix the syntax (indentation, colons, brackets)") from None


def as_mapping(value: Any, source: str, field: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(source, field, f"expected a mapping (key: value), got {describe(value)}",
                          "write it as indented `key: value` lines")
    return value


def as_list(value: Any, source: str, field: str, length: int | None = None) -> list[Any]:
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Sequence):
        raise ConfigError(source, field, f"expected a list, got {describe(value)}",
                          "write it as [a, b, ...] or as `- item` lines")
    if length is not None and len(value) != length:
        raise ConfigError(source, field, f"expected {length} entries, got {len(value)}",
                          f"give exactly {length} values")
    return list(value)


def as_number(value: Any, source: str, field: str, *, positive: bool = False,
              nonnegative: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(source, field, f"expected a number, got {describe(value)}",
                          "write a plain number such as 1 or -0.5")
    x = float(value)
    if not math.isfinite(x):
        raise ConfigError(source, field, f"expected a finite number, got {value}",
                          "replace it by a finite number")
    if positive and x <= 0:
        raise ConfigError(source, field, f"must be > 0, got {value}", "give a positive number")
    if nonnegative and x < 0:
        raise ConfigError(source, field, f"must be >= 0, got {value}", "give a number >= 0")
    return x


def as_int(value: Any, source: str, field: str, *, lo: int | None = None,
           hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise ConfigError(source, field, f"expected a whole number, got {describe(value)}",
                              "write an integer such as 3")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        rng = f"{lo}..{hi}" if lo is not None and hi is not None else (
            f">= {lo}" if lo is not None else f"<= {hi}")
        raise ConfigError(source, field, f"{value} is out of range", f"use a value in {rng}")
    return int(value)


def as_str(value: Any, source: str, field: str, choices: Sequence[str] | None = None) -> str:
    if not isinstance(value, str):
        raise ConfigError(source, field, f"expected text, got {describe(value)}", "write a word")
    if choices is not None and value not in choices:
        raise ConfigError(source, field, f"unknown value {value!r}",
                          f"use one of: {', '.join(choices)}")
    return value


def as_bool(value: Any, source: str, field: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(source, field, f"expected true or false, got {describe(value)}",
                          "write true or false")
    return value


def as_vector(value: Any, source: str, field: str, length: int | None = None) -> list[float]:
    items = as_list(value, source, field, length)
    return [as_number(x, source, f"{field}[{k}]") for k, x in enumerate(items)]


def as_matrix(value: Any, source: str, field: str, rows: int | None = None,
              cols: int | None = None) -> list[list[float]]:
    items = as_list(value, source, field, rows)
    return [as_vector(row, source, f"{field}[{k}]", cols) for k, row in enumerate(items)]


def require(data: Mapping[str, Any], key: str, source: str, field: str, hint: str) -> Any:
    """data[key], or a ConfigError saying the field is missing and what to put there."""
    if key not in data or data[key] is None:
        where = f"{field}.{key}" if field else key
        raise ConfigError(source, where, "missing", f"add `{key}:` ({hint})")
    return data[key]


def optional(data: Mapping[str, Any], key: str, default: Any = None) -> Any:
    value = data.get(key, default)
    return default if value is None else value


def check_keys(data: Mapping[str, Any], allowed: Sequence[str], source: str, field: str) -> None:
    """Reject unknown keys (typos), suggesting the closest allowed one."""
    for key in data:
        if key not in allowed:
            where = f"{field}.{key}" if field else str(key)
            raise ConfigError(source, where, "unknown field", suggest(str(key), list(allowed)))
