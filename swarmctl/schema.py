"""Settings declared once: frozen dataclasses whose fields carry type, default, bounds and doc.

A settings class is written once and everything else comes from that declaration::

    @settings
    class Control:
        rate_hz: float = setting(50.0, ge=1, le=400, units="Hz", doc="control rate")
        stale_after: float = setting(0.5, gt=0, units="s", doc="neighbour age that holds")

        def __post_init__(self) -> None:  # cross-field rules only; the fields are checked before
            if self.stale_after < 3 / self.rate_hz:
                raise invalid("stale_after", "under 3 control periods", "raise it")

* ``load(Control, raw, "swarm.yaml", path="control")`` turns a mapping read from YAML or JSON into
  the frozen object, recursing into nested settings, or raises one :class:`SchemaError`
  ``swarm.yaml: control.rate_hz: must be >= 1, got 0.5; give a number in [1, 400] Hz (control
  rate)`` — the file, the dotted field, the problem and the fix. It refuses unknown keys (with the
  closest known one), missing required keys, wrong types (a boolean is not a number, a number is
  not text), non-finite numbers, values outside their range and values outside their choices.
  A key that is absent or written as null takes the default.
* ``check(obj)`` applies the same field rules to an object built in code (``@settings`` calls it
  before the class's own ``__post_init__``), so a declared bound holds for every instance.
* ``to_dict(obj)`` is the inverse of ``load``: ``load(cls, to_dict(x)) == x``.
* ``docs_table(cls)`` is the Markdown table of the fields (field, type, default, range, units,
  doc); ``python -m swarmctl.schema [--check] FILE.md...`` regenerates (or checks) the tables
  between ``<!-- schema: module:Class -->`` and ``<!-- /schema -->`` in the docs.

Field types: ``bool``, ``int``, ``float``, ``str``, ``Path``, an ``enum.Enum``, ``X | None``,
``tuple[X, ...]`` (any length), ``tuple[X, Y, Z]`` (that length, e.g. ``[x, y, z]``),
``dict[str, X]`` and nested settings classes; a field of any other class names a ``parse`` hook.

This module uses the standard library only (PyYAML is imported by :func:`parse_yaml` when it is
called) and nothing else of swarmctl, so the emulator (sim/) can use it too. Each layer converts
:class:`SchemaError` into its own error type through ``load(..., error=LayerError)``.
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import functools
import importlib
import json
import math
import numbers
import re
import sys
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "Field",
    "SchemaError",
    "Spec",
    "settings",
    "setting",
    "internal",
    "invalid",
    "load",
    "check",
    "to_dict",
    "declared_fields",
    "docs_table",
    "update_docs",
    "describe",
    "suggest",
    "parse_yaml",
]

_KEY = "swarmctl.schema"  # the field-metadata key that holds a field's Spec
MISSING = dataclasses.MISSING


class SchemaError(ValueError):
    """``source: field: problem; fix`` — a settings value that is wrong, where, and how to fix it.

    ``source`` is the file (empty while the error travels up through nested objects, each level
    prefixing its key to ``field``); ``field`` is the dotted path (``vehicles.scatter.radius``,
    ``phases[2].until``).
    """

    def __init__(self, source: str, field: str, problem: str, fix: str = "") -> None:
        self.source, self.field, self.problem, self.fix = source, field, problem, fix
        head = ": ".join(part for part in (source, field) if part)
        text = f"{head}: {problem}" if head else problem
        super().__init__(f"{text}; {fix}" if fix else text)

    def within(self, name: str) -> SchemaError:
        """The same error seen from the object that holds this one under ``name``."""
        if self.source or not name:
            return self
        return type(self)("", join(name, self.field), self.problem, self.fix)


def invalid(field: str, problem: str, fix: str = "") -> SchemaError:
    """The error a cross-field rule or a ``check`` hook raises; ``field`` is relative to the
    object being checked ("" = the object or the value itself)."""
    return SchemaError("", field, problem, fix)


def join(prefix: str, name: str) -> str:
    """``vehicles`` + ``scatter`` -> ``vehicles.scatter``; ``phases`` + ``[2]`` -> ``phases[2]``."""
    if not prefix or not name:
        return prefix or name
    return f"{prefix}{name}" if name.startswith("[") else f"{prefix}.{name}"


# --------------------------------------------------------------------------- declaring fields
@dataclasses.dataclass(frozen=True)
class Spec:
    """What a field accepts beyond its type. Bounds apply to numbers (to each entry of a list, to
    each value of a mapping); ``choices`` to each scalar value; ``keys`` to a mapping's keys."""

    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    choices: tuple[Any, ...] | None = None
    keys: tuple[str, ...] | None = None
    empty: bool | None = None  # is "" / [] accepted? None: lists yes, text no
    lone: bool = False  # a lone value stands for a one-entry list
    check: Callable[[Any], None] | None = None  # raises invalid(...) for a bad converted value
    parse: Callable[[Any, Mapping[str, Any]], Any] | None = None  # raw, earlier fields -> value
    dump: Callable[[Any], Any] | None = None  # value -> JSON-able (the inverse of parse)
    units: str = ""
    doc: str = ""
    internal: bool = False  # not read from nor written to files (e.g. the source path)


_PLAIN = Spec()
_MARK = "__swarmctl_settings__"  # set on the @settings classes (documented field by field)


def setting(default: Any = MISSING, *, factory: Callable[[], Any] | Any = MISSING,
            gt: float | None = None, ge: float | None = None, lt: float | None = None,
            le: float | None = None, choices: Sequence[Any] | None = None,
            keys: Sequence[str] | None = None, empty: bool | None = None, lone: bool = False,
            check: Callable[[Any], None] | None = None,
            parse: Callable[[Any, Mapping[str, Any]], Any] | None = None,
            dump: Callable[[Any], Any] | None = None, units: str = "", doc: str = "") -> Any:
    """A settings field: its default (none = required; ``factory`` for mutable or nested
    defaults), bounds ``gt``/``ge``/``lt``/``le``, ``choices``, allowed mapping ``keys``, units
    and a one-line doc. ``check(value)`` adds a rule the declaration cannot say (raise
    :func:`invalid`); ``parse(raw, earlier)`` / ``dump(value)`` read and write a field of a class
    the schema does not know (``earlier``: the fields declared before it, already converted)."""
    spec = Spec(gt=gt, ge=ge, lt=lt, le=le, choices=None if choices is None else tuple(choices),
                keys=None if keys is None else tuple(keys), empty=empty, lone=lone, check=check,
                parse=parse, dump=dump, units=units, doc=doc)
    return dataclasses.field(default=default, default_factory=factory, metadata={_KEY: spec})


def internal(default: Any = MISSING, *, factory: Callable[[], Any] | Any = MISSING) -> Any:
    """A field that is not part of the file format (e.g. where the object was read from)."""
    return dataclasses.field(default=default, default_factory=factory,
                             metadata={_KEY: Spec(internal=True)})


@typing.dataclass_transform(frozen_default=True, field_specifiers=(setting, internal,
                                                                    dataclasses.field))
def settings(cls: type) -> type:
    """Make ``cls`` a frozen dataclass whose construction checks the declared field rules
    (:func:`check`) before the class's own ``__post_init__`` (its cross-field rules) runs."""
    own = cls.__dict__.get("__post_init__")

    def __post_init__(self) -> None:
        check(self)
        if own is not None:
            own(self)

    cls.__post_init__ = __post_init__
    setattr(cls, _MARK, True)
    return dataclasses.dataclass(frozen=True)(cls)


@dataclasses.dataclass(frozen=True)
class Field:
    """One declared field: its name, resolved type and :class:`Spec`."""

    name: str
    type: Any
    spec: Spec
    field: dataclasses.Field

    @property
    def required(self) -> bool:
        return self.field.default is MISSING and self.field.default_factory is MISSING

    def default(self) -> Any:
        if self.field.default is not MISSING:
            return self.field.default
        return self.field.default_factory()


@functools.cache
def declared_fields(cls: type) -> dict[str, Field]:
    """The file-format fields of a dataclass, in declaration order (resolved type hints)."""
    module = sys.modules.get(cls.__module__)
    hints = typing.get_type_hints(cls, vars(module) if module else None)
    out = {}
    for f in dataclasses.fields(cls):
        spec = f.metadata.get(_KEY, _PLAIN)
        if f.init and not spec.internal:
            out[f.name] = Field(f.name, hints[f.name], spec, f)
    return out


# --------------------------------------------------------------------------- messages
def describe(value: Any) -> str:
    """What a value is, for an error message ("the text 'fast'", "a list of 2")."""
    if value is None:
        return "nothing (null)"
    if isinstance(value, bool):
        return f"a boolean ({str(value).lower()})"
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, str):
        return f"the text {value!r}"
    if isinstance(value, Sequence):
        return f"a list of {len(value)}"
    return f"{type(value).__name__} {value!r}"


def suggest(key: str, allowed: Sequence[str]) -> str:
    """The fix for an unknown key: the closest allowed one, or the list of allowed keys."""
    close = difflib.get_close_matches(str(key), list(allowed), n=1)
    return f"did you mean `{close[0]}`?" if close else f"allowed: {', '.join(allowed)}"


def _num(x: float) -> str:
    if isinstance(x, int) or float(x).is_integer() and abs(x) < 1e15:
        return str(int(x))
    short = f"{x:g}"
    return short if float(short) == x else repr(float(x))


def _about(spec: Spec) -> str:
    return f" ({spec.doc})" if spec.doc else ""


def _interval(spec: Spec) -> str:
    lo = spec.gt if spec.gt is not None else spec.ge
    hi = spec.lt if spec.lt is not None else spec.le
    if lo is not None and hi is not None:
        return (f"{'(' if spec.gt is not None else '['}{_num(lo)}, {_num(hi)}"
                f"{')' if spec.lt is not None else ']'}")
    if lo is not None:
        return f"{'>' if spec.gt is not None else '>='} {_num(lo)}"
    if hi is not None:
        return f"{'<' if spec.lt is not None else '<='} {_num(hi)}"
    return ""


def _bounded(value: float, spec: Spec, integer: bool) -> None:
    rules = ((spec.gt, ">", lambda b: value > b), (spec.ge, ">=", lambda b: value >= b),
             (spec.lt, "<", lambda b: value < b), (spec.le, "<=", lambda b: value <= b))
    for bound, op, holds in rules:
        if bound is not None and not holds(bound):
            kind = "a whole number" if integer else "a number"
            span = _interval(spec)
            span = f"in {span}" if span[0] in "([" else span
            units = f" {spec.units}" if spec.units else ""
            raise invalid("", f"must be {op} {_num(bound)}, got {_num(value)}",
                          f"give {kind} {span}{units}{_about(spec)}")


def _chosen(value: Any, spec: Spec) -> None:
    if spec.choices is not None and value not in spec.choices:
        names = ", ".join(str(c) for c in spec.choices)
        raise invalid("", f"unknown value {value!r}", f"use one of: {names}")


# --------------------------------------------------------------------------- conversion
def _optional(tp: Any) -> tuple[Any, bool]:
    """(X, True) for ``X | None``, (tp, False) otherwise."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) != 1:
            raise TypeError(f"schema: only `X | None` unions are supported, not {tp!r}")
        return args[0], len(args) != len(typing.get_args(tp))
    return tp, False


def _convert(tp: Any, value: Any, spec: Spec, earlier: Mapping[str, Any]) -> Any:
    """One value read from a file (or given in code) -> the declared type, or SchemaError."""
    tp, nullable = _optional(tp)
    if value is None and nullable:
        return None
    if spec.parse is not None and not (isinstance(tp, type) and isinstance(value, tp)):
        return spec.parse(value, earlier)
    origin = typing.get_origin(tp)
    if origin is tuple:
        return _sequence(tp, value, spec, earlier)
    if origin is dict:
        return _mapping(tp, value, spec, earlier)
    if tp is bool:
        if not isinstance(value, bool):
            raise invalid("", f"expected true or false, got {describe(value)}",
                          f"write true or false{_about(spec)}")
        return value
    if tp is int:
        if isinstance(value, numbers.Real) and not isinstance(value, bool) and (
                isinstance(value, numbers.Integral) or float(value).is_integer()):
            value = int(value)
        else:
            raise invalid("", f"expected a whole number, got {describe(value)}",
                          f"write an integer such as 3{_about(spec)}")
        _chosen(value, spec)
        _bounded(value, spec, integer=True)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise invalid("", f"expected a number, got {describe(value)}",
                          f"write a plain number such as 1 or -0.5{_about(spec)}")
        if not math.isfinite(value):
            raise invalid("", f"expected a finite number, got {value}",
                          "replace it by a finite number")
        value = float(value)
        _chosen(value, spec)
        _bounded(value, spec, integer=False)
        return value
    if tp is str or tp is Path:
        if isinstance(value, Path) and tp is Path:
            return value
        if not isinstance(value, str):
            raise invalid("", f"expected text, got {describe(value)}",
                          f"write it as text{_about(spec)}")
        if not value and not spec.empty:
            raise invalid("", "is empty", f"write a value{_about(spec)}")
        _chosen(value, spec)
        return Path(value) if tp is Path else value
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        if isinstance(value, tp):
            return value
        try:
            return tp(value)
        except ValueError:
            names = ", ".join(str(m.value) for m in tp)
            raise invalid("", f"unknown value {value!r}", f"use one of: {names}") from None
    if dataclasses.is_dataclass(tp):
        return value if isinstance(value, tp) else _build(tp, value)
    if isinstance(tp, type) and isinstance(value, tp):
        return value
    raise TypeError(f"schema: a field of type {tp!r} needs a parse hook")


def _sequence(tp: Any, value: Any, spec: Spec, earlier: Mapping[str, Any]) -> tuple:
    args = typing.get_args(tp)
    variable = len(args) == 2 and args[1] is Ellipsis
    if spec.lone and not isinstance(value, list | tuple):
        value = [value]
    if isinstance(value, str | bytes | Mapping) or not isinstance(value, Sequence):
        raise invalid("", f"expected a list, got {describe(value)}",
                      f"write it as [a, b, ...]{_about(spec)}")
    if not variable and len(value) != len(args):
        raise invalid("", f"expected {len(args)} entries, got {len(value)}",
                      f"give exactly {len(args)} values{_about(spec)}")
    if variable and not value and spec.empty is False:
        raise invalid("", "must be a non-empty list", f"give at least one entry{_about(spec)}")
    out = []
    for k, item in enumerate(value):
        try:
            out.append(_convert(args[0] if variable else args[k], item, spec, earlier))
        except SchemaError as exc:
            raise exc.within(f"[{k}]") from None
    return tuple(out)


def _mapping(tp: Any, value: Any, spec: Spec, earlier: Mapping[str, Any]) -> dict:
    if not isinstance(value, Mapping):
        raise invalid("", f"expected a mapping (key: value), got {describe(value)}",
                      f"write it as key: value pairs{_about(spec)}")
    key_type, value_type = typing.get_args(tp)
    out = {}
    for key, item in value.items():
        name = str(key) if key_type is str else key
        if spec.keys is not None and name not in spec.keys:
            raise invalid(str(name), "unknown key", suggest(str(name), spec.keys))
        try:
            out[name] = _convert(value_type, item, spec, earlier)
        except SchemaError as exc:
            raise exc.within(str(name)) from None
    return out


def _value(f: Field, value: Any, earlier: Mapping[str, Any]) -> Any:
    out = _convert(f.type, value, f.spec, earlier)
    if f.spec.check is not None and out is not None:
        f.spec.check(out)
    return out


def _build(cls: type, raw: Any) -> Any:
    fields = declared_fields(cls)
    if not isinstance(raw, Mapping):
        raise invalid("", f"expected a mapping (key: value), got {describe(raw)}",
                      f"write it as key: value pairs with the fields {', '.join(fields)}")
    for key in raw:
        if key not in fields:
            raise invalid(str(key), "unknown field", suggest(str(key), list(fields)))
    values: dict[str, Any] = {}
    for name, f in fields.items():
        value = raw.get(name)
        if value is None:  # absent or null: the default
            if f.required:
                raise invalid(name, "missing", f"add `{name}`{_about(f.spec)}")
            values[name] = f.default()
            continue
        try:
            values[name] = _value(f, value, values)
        except SchemaError as exc:
            raise exc.within(name) from None
    return cls(**values)


def load(cls: type, raw: Any, source: str = "", *, path: str = "",
         error: type[Exception] | None = None) -> Any:
    """Validate ``raw`` (a mapping read from YAML/JSON) into a ``cls`` object.

    ``source`` names the file and ``path`` where the object sits in it (e.g. ``bus``); both
    appear in the error. ``error`` is the caller's layer error: a SchemaError subclass is built
    from the parts (source, field, problem, fix), any other class from the one-line message.
    """
    try:
        return _build(cls, raw)
    except SchemaError as exc:
        exc = exc.within(path)
        full = SchemaError(exc.source or source, exc.field, exc.problem, exc.fix)
        if error is None:
            raise full from None
        if issubclass(error, SchemaError):
            raise error(full.source, full.field, full.problem, full.fix) from None
        raise error(str(full)) from None


def check(obj: Any) -> None:
    """Apply the declared field rules to ``obj`` and normalise its values in place (a list
    becomes a tuple, an integer a float where the field is a float)."""
    done: dict[str, Any] = {}
    for name, f in declared_fields(type(obj)).items():
        value = getattr(obj, name)
        try:
            out = _value(f, value, done)
        except SchemaError as exc:
            raise exc.within(name) from None
        if out is not value:
            object.__setattr__(obj, name, out)
        done[name] = out


def to_dict(obj: Any) -> dict[str, Any]:
    """The object as a JSON-able mapping that :func:`load` reads back to an equal object."""
    return {name: _dump(getattr(obj, name), f.spec)
            for name, f in declared_fields(type(obj)).items()}


def _dump(value: Any, spec: Spec = _PLAIN) -> Any:
    if value is None:
        return None
    if spec.dump is not None:
        return spec.dump(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_dict(value)
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, list | tuple):
        return [_dump(v) for v in value]
    if isinstance(value, Mapping):
        return {k: _dump(v) for k, v in value.items()}
    return value


# --------------------------------------------------------------------------- documentation
def _type_name(tp: Any) -> str:
    tp, nullable = _optional(tp)
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            name = f"list of {_type_name(args[0])}"
        else:
            name = "[" + ", ".join(_type_name(a) for a in args) + "]"
    elif origin is dict:
        name = f"mapping {_type_name(args[0])} → {_type_name(args[1])}"
    else:
        name = {bool: "true/false", int: "integer", float: "number", str: "text",
                Path: "path"}.get(tp, "object")
        if isinstance(tp, type) and issubclass(tp, enum.Enum):
            name = "one of " + ", ".join(str(m.value) for m in tp)
    return f"{name} or null" if nullable else name


def _nested(tp: Any) -> tuple[type | None, str]:
    """The settings class inside a field type (and the path suffix of its entries)."""
    tp, _ = _optional(tp)
    if typing.get_origin(tp) is tuple and typing.get_args(tp)[-1] is Ellipsis:
        inner, _ = _optional(typing.get_args(tp)[0])
        return (inner, "[]") if _declared(inner) else (None, "")
    return (tp, "") if _declared(tp) else (None, "")


def _declared(tp: Any) -> bool:
    return isinstance(tp, type) and _MARK in vars(tp)


def _rows(cls: type, prefix: str) -> list[tuple[str, ...]]:
    rows = []
    for name, f in declared_fields(cls).items():
        path = join(prefix, name)
        inner, suffix = _nested(f.type)
        if f.required:
            default = "required"
        else:
            value = f.default()
            default = ("" if dataclasses.is_dataclass(value)
                       else f"`{json.dumps(_dump(value, f.spec))}`")
        s = f.spec
        rng = _interval(s)
        if s.choices is not None:
            rng = "one of " + ", ".join(f"`{c}`" for c in s.choices)
        if s.keys is not None:
            rng = (rng + "; " if rng else "") + "keys: " + ", ".join(f"`{k}`" for k in s.keys)
        if s.empty is False:
            rng = (rng + "; " if rng else "") + "not empty"
        rows.append((f"`{path}`", _type_name(f.type), default, rng, s.units, s.doc))
        if inner is not None:
            rows.extend(_rows(inner, path + suffix))
    return rows


def docs_table(cls: type) -> str:
    """The Markdown table of ``cls``'s fields, nested settings as dotted rows."""
    lines = ["| field | type | default | range | units | doc |", "|---|---|---|---|---|---|"]
    for row in _rows(cls, ""):
        cells = (cell.replace("|", "\\|").replace("<", "&lt;") for cell in row)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


_BLOCK = re.compile(r"(<!-- schema: ([\w.]+):(\w+) -->\n)(.*?)(<!-- /schema -->)", re.S)


def update_docs(text: str) -> str:
    """``text`` with every ``<!-- schema: module:Class -->`` ... ``<!-- /schema -->`` block
    replaced by the current :func:`docs_table` of that class."""
    def table(m: re.Match) -> str:
        cls = getattr(importlib.import_module(m.group(2)), m.group(3))
        return m.group(1) + docs_table(cls) + m.group(5)

    return _BLOCK.sub(table, text)


# --------------------------------------------------------------------------- YAML
@functools.cache
def _yaml_loader() -> type:
    import yaml

    class Loader(yaml.SafeLoader):
        """SafeLoader that also reads YAML 1.2 floats: ``1e-3``, ``2E5``, ``-.5`` are numbers.

        PyYAML implements YAML 1.1, whose float form needs a decimal point and a signed
        exponent, so it reads ``1e-3`` as the text "1e-3".
        """

    Loader.add_implicit_resolver(
        "tag:yaml.org,2002:float",
        re.compile(r"^[-+]?(?:(?:[0-9]+\.[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?"
                   r"|[0-9]+[eE][-+]?[0-9]+)$"),
        list("-+.0123456789"),
    )
    return Loader


def parse_yaml(text: str) -> Any:
    """Parse YAML text (safe: plain data only) with YAML 1.2 floats; raises yaml.YAMLError."""
    import yaml

    return yaml.load(text, Loader=_yaml_loader())  # a SafeLoader subclass: plain data only


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m swarmctl.schema [--check] FILE...``: regenerate the schema tables in docs."""
    args = list(sys.argv[1:] if argv is None else argv)
    only_check = "--check" in args
    stale = []
    for name in (a for a in args if a != "--check"):
        p = Path(name)
        text = p.read_text(encoding="utf-8")
        new = update_docs(text)
        if new != text:
            stale.append(name)
            if not only_check:
                p.write_text(new, encoding="utf-8")
    if stale:
        print(("stale: " if only_check else "updated: ") + ", ".join(stale))
    return 1 if stale and only_check else 0


if __name__ == "__main__":
    sys.exit(main())
