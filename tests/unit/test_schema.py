"""The declarative settings schema (swarmctl/schema.py): load, check, to_dict, docs tables, YAML.

The property tests draw valid objects from the declarations themselves (types, bounds, choices)
and claim: ``load(cls, to_dict(x)) == x``, and every invalid mutation of one field is refused
with an error that names the file and exactly that field.
"""

from __future__ import annotations

import copy
import enum
import math
import textwrap
import typing
from pathlib import Path

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from swarmctl import schema
from swarmctl.agent.settings import AgentError, AgentSettings, Geofence, settings_from_dict
from swarmctl.bus.config import BusConfig
from swarmctl.config import ConfigError, read_yaml
from swarmctl.config.swarm import (
    Bus,
    Control,
    MissionPhase,
    Scatter,
    SwarmConfig,
    Until,
    Vehicles,
    parse_mission,
)
from swarmctl.control import AgentRow
from swarmctl.link.config import VehicleConfig
from swarmctl.link.errors import LinkError
from swarmctl.link.frames import Origin
from swarmctl.schema import (
    SchemaError,
    check,
    declared_fields,
    docs_table,
    internal,
    invalid,
    load,
    setting,
    to_dict,
    update_docs,
)
from tests.e2e.test_agent_support import SQUARE, SQUARE_EDGES, SQUARE_W, design_rows

ROOT = Path(__file__).resolve().parents[2]
ROWS = [AgentRow.from_dict(r, 2) for r in design_rows(SQUARE, SQUARE_EDGES, SQUARE_W)]


# --------------------------------------------------------------------------- a small schema
class Colour(enum.Enum):
    RED = "red"
    BLUE = "blue"


@schema.settings
class Inner:
    gain: float = setting(1.0, gt=0, le=10, units="1/s", doc="a gain")
    steps: int = setting(3, ge=1, le=9)


def _even(value: int) -> None:
    if value % 2:
        raise invalid("", f"{value} is odd", "give an even number")


@schema.settings
class Outer:
    name: str = setting(doc="who")
    where: tuple[float, float, float] = setting((0.0, 0.0, 0.0), units="m", doc="[x, y, z]")
    tags: tuple[str, ...] = setting((), lone=True)
    colour: Colour = setting(Colour.RED)
    path: Path | None = setting(None)
    rates: dict[str, float] = setting(factory=dict, keys=("a", "b"), ge=0)
    inner: Inner = setting(factory=Inner)
    maybe: Inner | None = setting(None)
    even: int = setting(2, check=_even)
    flag: bool = setting(False)
    seen_from: str = internal("")

    def __post_init__(self) -> None:
        if self.flag and not self.tags:
            raise invalid("tags", "a flagged object needs tags", "add one")


def _err(cls, raw, source="f.yaml", **kw) -> SchemaError:
    with pytest.raises(SchemaError) as info:
        load(cls, raw, source, **kw)
    return info.value


def test_load_converts_and_defaults() -> None:
    o = load(Outer, {"name": "x", "where": [1, 2, 3], "tags": "solo", "colour": "blue",
                     "path": "a/b", "rates": {"a": 2}, "inner": {"steps": 4}, "maybe": {}})
    assert o.where == (1.0, 2.0, 3.0) and all(type(v) is float for v in o.where)
    assert o.tags == ("solo",) and o.colour is Colour.BLUE and o.path == Path("a/b")
    assert o.rates == {"a": 2.0} and o.inner == Inner(1.0, 4) and o.maybe == Inner()
    assert load(Outer, {"name": "x", "inner": None, "where": None}) == Outer(name="x")
    assert load(Outer, to_dict(o)) == o
    assert to_dict(o)["colour"] == "blue" and to_dict(o)["path"] == "a/b"
    assert "seen_from" not in to_dict(o)


@pytest.mark.parametrize("raw, field, words", [
    ({}, "name", ["missing", "add `name` (who)"]),
    ({"name": "x", "nmae": 1}, "nmae", ["unknown field", "did you mean `name`?"]),
    ({"name": "x", "zzz": 1}, "zzz", ["unknown field", "allowed: name, where,"]),
    ({"name": 3}, "name", ["expected text, got int 3"]),
    ({"name": ""}, "name", ["is empty"]),
    ({"name": "x", "where": [1, 2]}, "where", ["expected 3 entries, got 2", "[x, y, z]"]),
    ({"name": "x", "where": [1, 2, True]}, "where[2]", ["expected a number, got a boolean"]),
    ({"name": "x", "where": [1, 2, math.inf]}, "where[2]", ["expected a finite number"]),
    ({"name": "x", "where": "1, 2, 3"}, "where", ["expected a list, got the text"]),
    ({"name": "x", "tags": [1]}, "tags[0]", ["expected text"]),
    ({"name": "x", "colour": "green"}, "colour", ["unknown value 'green'", "red, blue"]),
    ({"name": "x", "rates": {"c": 1}}, "rates.c", ["unknown key", "allowed: a, b"]),
    ({"name": "x", "rates": {"bb": 1}}, "rates.bb", ["unknown key", "did you mean `b`?"]),
    ({"name": "x", "rates": {"a": -1}}, "rates.a", ["must be >= 0, got -1"]),
    ({"name": "x", "rates": [1]}, "rates", ["expected a mapping"]),
    ({"name": "x", "inner": {"gain": 0}}, "inner.gain",
     ["must be > 0, got 0", "give a number in (0, 10] 1/s (a gain)"]),
    ({"name": "x", "inner": {"steps": 2.5}}, "inner.steps", ["expected a whole number"]),
    ({"name": "x", "inner": {"steps": 10}}, "inner.steps", ["must be <= 9", "[1, 9]"]),
    ({"name": "x", "inner": 5}, "inner", ["expected a mapping", "fields gain, steps"]),
    ({"name": "x", "maybe": {"gian": 1}}, "maybe.gian", ["did you mean `gain`?"]),
    ({"name": "x", "even": 3}, "even", ["3 is odd", "give an even number"]),
    ({"name": "x", "flag": 1}, "flag", ["expected true or false, got int 1"]),
    ({"name": "x", "flag": True}, "tags", ["a flagged object needs tags", "add one"]),
    ({"name": "x", "seen_from": "y"}, "seen_from", ["unknown field"]),
    ("text", "", ["expected a mapping (key: value), got the text 'text'"]),
])
def test_every_problem_names_the_file_and_the_field(raw, field, words) -> None:
    exc = _err(Outer, raw, path="")
    assert exc.source == "f.yaml" and exc.field == field, str(exc)
    prefix = f"f.yaml: {field}: " if field else "f.yaml: "
    assert str(exc).startswith(prefix), str(exc)
    for w in words:
        assert w in str(exc), (w, str(exc))


def test_path_and_layer_errors() -> None:
    exc = _err(Outer, {"name": "x", "inner": {"gain": "high"}}, path="top")
    assert exc.field == "top.inner.gain"
    with pytest.raises(ConfigError) as info:  # a SchemaError subclass gets the parts
        load(Outer, {"name": 1}, "s.yaml", error=ConfigError)
    assert (info.value.source, info.value.field) == ("s.yaml", "name")
    with pytest.raises(LinkError, match=r"^s.yaml: name: expected text"):  # any other: the text
        load(Outer, {"name": 1}, "s.yaml", error=LinkError)


def test_check_applies_the_declaration_to_objects_built_in_code() -> None:
    o = Outer(name="x", where=[1, 2, 3], tags=["a"])  # normalised: tuples and floats
    assert o.where == (1.0, 2.0, 3.0) and o.tags == ("a",)
    with pytest.raises(SchemaError, match=r"^inner.gain: must be > 0"):
        Outer(name="x", inner={"gain": 0})
    with pytest.raises(SchemaError, match=r"^lat: must be <= 90, got 91"):
        Origin(lat=91)
    with pytest.raises(SchemaError, match=r"^connect\[0\]: endpoint 'x' is not a Zenoh locator"):
        BusConfig(connect=("x",))
    with pytest.raises(SchemaError, match=r"^h: expected a number, got nothing"):
        AgentSettings(swarm="s", dimension=2, row=ROWS[0], h=None, control_period=0.02,
                      vehicle=VehicleConfig(url="udpin:127.0.0.1:1"))
    check(Origin())


def test_docs_tables_are_generated_from_the_declarations() -> None:
    table = docs_table(Outer)
    assert "| `inner.gain` | number | `1.0` | (0, 10] | 1/s | a gain |" in table
    assert "| `where` | [number, number, number] | `[0.0, 0.0, 0.0]` |  | m | [x, y, z] |" in table
    assert "| `rates` | mapping text → number | `{}` | >= 0; keys: `a`, `b` |" in table
    assert "| `name` | text | required |" in table and "seen_from" not in table
    for doc in ("docs/agent.md", "docs/runtime.md"):
        text = (ROOT / doc).read_text(encoding="utf-8")
        assert "<!-- schema: " in text
        assert update_docs(text) == text, f"{doc} is stale: python -m swarmctl.schema {doc}"


def test_agent_settings_table_lists_every_field() -> None:
    text = (ROOT / "docs/agent.md").read_text(encoding="utf-8")
    for name in declared_fields(AgentSettings):
        assert f"| `{name}` |" in text, name


# --------------------------------------------------------------------------- YAML 1.2 floats
def test_exponent_floats_without_a_point_are_numbers(tmp_path) -> None:
    p = tmp_path / "f.yaml"
    p.write_text(textwrap.dedent("""\
        reference: [[0,0],[1,0],[0,1],[1,1e-3]]
        numbers: [1e3, -2E-5, .5, -.5, +1e+2, 2E5, 1.5e3]
        texts: [1e, e5, 1.2.3, 12e, E, 1e-]
        ints: [1, -3, 1_000]
    """))
    data = read_yaml(p)
    assert data["reference"] == [[0, 0], [1, 0], [0, 1], [1, 1e-3]]
    assert data["numbers"] == [1e3, -2e-5, 0.5, -0.5, 100.0, 2e5, 1500.0]
    assert all(type(x) is float for x in data["numbers"])
    assert data["texts"] == ["1e", "e5", "1.2.3", "12e", "E", "1e-"]
    assert data["ints"] == [1, -3, 1000] and all(type(x) is int for x in data["ints"])


def test_a_formation_with_an_exponent_coordinate_loads(tmp_path) -> None:
    from swarmctl.config.formation import load_formation

    p = tmp_path / "f.yaml"
    p.write_text("dimension: 2\nreference: [[0,0],[1,0],[0,1],[1,1e-3]]\n"
                 "edges: [[1, 2], [1, 3], [1, 4], [2, 3], [2, 4], [3, 4]]\n"
                 "modes:\n  spin: {kappa: {r: 1e-1}}\n")
    f = load_formation(p)
    assert f.reference[3, 1] == pytest.approx(1e-3)


def test_a_mission_with_exponent_numbers_loads(tmp_path) -> None:
    from swarmctl.config.swarm import load_mission

    p = tmp_path / "m.yaml"
    p.write_text("phases:\n  - action: takeoff\n  - {mode: form, until: {converged: 2e-2}}\n"
                 "  - action: land\n")
    assert load_mission(p).phases[1].until.converged == 0.02


# --------------------------------------------------------------------------- properties
_BIG = 1e6


def _scalar(tp, spec: schema.Spec) -> st.SearchStrategy:
    if spec.choices is not None:
        return st.sampled_from(spec.choices)
    if tp is bool:
        return st.booleans()
    if tp is int:
        lo = spec.ge if spec.ge is not None else (spec.gt + 1 if spec.gt is not None else -1000)
        hi = spec.le if spec.le is not None else (spec.lt - 1 if spec.lt is not None else 1000)
        return st.integers(int(lo), int(hi))
    if tp is float:
        lo = spec.ge if spec.ge is not None else spec.gt
        hi = spec.le if spec.le is not None else spec.lt
        return st.floats(-_BIG if lo is None else lo, _BIG if hi is None else hi,
                         exclude_min=spec.gt is not None, exclude_max=spec.lt is not None,
                         allow_nan=False, allow_infinity=False)
    if tp is str:
        return st.text("abcxyz_-/:.0123456789", min_size=1, max_size=12)
    if typing.get_origin(tp) is dict:
        return st.dictionaries(st.text("abcdef", min_size=1, max_size=5),
                               _scalar(typing.get_args(tp)[1], spec), max_size=3)
    raise AssertionError(f"no strategy for {tp!r}")


def _value(tp, spec: schema.Spec, custom) -> st.SearchStrategy:
    tp_inner, nullable = schema._optional(tp)
    if typing.get_origin(tp_inner) is tuple:
        args = typing.get_args(tp_inner)
        if len(args) == 2 and args[1] is Ellipsis:
            inner = _value(args[0], spec, custom)
            out = st.lists(inner, min_size=0 if spec.empty is not False else 1, max_size=3)
        else:
            out = st.tuples(*(_value(a, spec, custom) for a in args))
        out = out.map(tuple)
    elif isinstance(tp_inner, type) and schema._declared(tp_inner):
        out = instances(tp_inner, custom)
    else:
        out = _scalar(tp_inner, spec)
    return (st.none() | out) if nullable else out


def instances(cls: type, custom: dict | None = None) -> st.SearchStrategy:
    """Valid objects of a settings class, drawn from its declaration (``custom``: strategies
    for the fields whose rules a declaration cannot state, keyed by class and field)."""
    custom = custom or {}
    if cls in custom and not isinstance(custom[cls], dict):
        return custom[cls]
    own = custom.get(cls, {})
    parts = {name: own[name] if name in own else _value(f.type, f.spec, custom)
             for name, f in declared_fields(cls).items()}

    @st.composite
    def build(draw):
        values = {name: draw(s) for name, s in parts.items()}
        try:
            return cls(**values)
        except SchemaError:  # a cross-field rule (e.g. stale_after >= 3 periods)
            assume(False)

    return build()


ENDPOINT = st.builds("tcp/127.0.0.1:{}".format, st.integers(1, 65535))
CUSTOM = {
    BusConfig: {"connect": st.lists(ENDPOINT, max_size=2).map(tuple),
                "listen": st.none() | st.lists(ENDPOINT, max_size=2).map(tuple)},
    VehicleConfig: {"url": st.builds("udpin:127.0.0.1:{}".format, st.integers(1, 65535))},
    Geofence: st.one_of(
        st.builds(Geofence, radius=st.none() | st.floats(0.1, 1e4)),
        st.tuples(st.floats(-1e3, 0), st.floats(1, 1e3)).map(
            lambda ab: Geofence(min=(ab[0],) * 3, max=(ab[1],) * 3))),
    AgentSettings: {"swarm": st.from_regex(r"[A-Za-z0-9_-]{1,20}", fullmatch=True),
                    "row": st.sampled_from(ROWS), "dimension": st.just(2),
                    "control_period": st.floats(0.001, 0.5)},
    Bus: {"hub": st.none() | ENDPOINT, "connect": st.lists(ENDPOINT, max_size=2).map(tuple)},
    SwarmConfig: {"name": st.from_regex(r"[A-Za-z0-9_-]{1,20}", fullmatch=True),
                  "formation": st.just(Path("f.yaml")),
                  "mission": st.none() | st.just(Path("m.yaml"))},
    Vehicles: {"scatter": st.builds(Scatter, radius=st.floats(0, 10))},
    Control: {"stale_after": st.floats(3.0, 100.0), "activation_margin": st.floats(5.0, 100.0)},
}
CLASSES = [Origin, Scatter, Vehicles, Control, Bus, SwarmConfig, Until, BusConfig,
           VehicleConfig, Geofence, AgentSettings]
FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                        HealthCheck.filter_too_much])


@FAST
@given(st.sampled_from(CLASSES).flatmap(lambda c: instances(c, CUSTOM)))
def test_round_trip_through_to_dict(obj) -> None:
    raw = to_dict(obj)
    assert load(type(obj), copy.deepcopy(raw)) == obj
    assert to_dict(load(type(obj), raw)) == raw


@FAST
@given(instances(AgentSettings, CUSTOM))
def test_agent_settings_round_trip_through_their_file(obj) -> None:
    assert settings_from_dict(obj.to_dict(), "a.json") == obj


def _leaves(cls: type, raw: dict, prefix: str = ""):
    """(path, field, holder dict) for every field of ``raw`` whose rules are declared."""
    for name, f in declared_fields(cls).items():
        path = schema.join(prefix, name)
        inner, _ = schema._optional(f.type)
        if schema._declared(inner) and isinstance(raw.get(name), dict):
            yield from _leaves(inner, raw[name], path)
        elif f.spec.parse is None:
            yield path, f, raw


def _bad_values(f: schema.Field) -> list:
    """Values the declaration of ``f`` refuses, whatever the rest of the object is."""
    tp, nullable = schema._optional(f.type)
    s = f.spec
    bad: list = [{"a": 1}] if tp is not dict and typing.get_origin(tp) is not dict else [[1]]
    if tp in (int, float):
        bad += ["3", True]
        bad += [v for v in (s.gt, s.ge - 1 if s.ge is not None else None) if v is not None]
        bad += [v for v in (s.lt, s.le + 1 if s.le is not None else None) if v is not None]
        if tp is float:
            bad += [math.nan, -math.inf]
        else:
            bad += [1.5]
    elif tp is bool:
        bad += ["yes", 1]
    elif tp in (str, Path):
        bad += [3, False] + ([] if s.empty else [""])
        if s.choices is not None:
            bad += ["no-such-choice"]
    elif typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if not (len(args) == 2 and args[1] is Ellipsis):
            bad += [[0.0] * (len(args) + 1), [True] * len(args)]
        elif not s.lone:
            bad += ["text"]
    return bad


@FAST
@given(st.sampled_from([AgentSettings, SwarmConfig, BusConfig, VehicleConfig, Vehicles]).flatmap(
    lambda c: st.tuples(st.just(c), instances(c, CUSTOM))), st.data())
def test_every_invalid_mutation_names_its_field(pair, data) -> None:
    cls, obj = pair
    raw = to_dict(obj)
    path, f, holder = data.draw(st.sampled_from(list(_leaves(cls, raw))))
    kind = data.draw(st.sampled_from(["value", "typo", "missing"]))
    if kind == "value":
        holder[f.name] = data.draw(st.sampled_from(_bad_values(f)))
        expect = path
    elif kind == "typo":
        holder[f.name + "x"] = holder.pop(f.name)
        expect = path + "x"
    else:
        assume(f.required)
        del holder[f.name]
        expect = path
    with pytest.raises(SchemaError) as info:
        load(cls, raw, "file.json")
    exc = info.value
    assert exc.source == "file.json", str(exc)
    assert exc.field == expect or exc.field.startswith(expect + "["), (path, str(exc))
    if kind == "typo":
        assert f"did you mean `{f.name}`?" in str(exc)
    if kind == "missing":
        assert exc.problem == "missing"


def test_agent_errors_are_agent_errors_with_the_file() -> None:
    raw = {"schema": "swarmctl.agent/1", "swarm": "s", "dimension": 2, "row": ROWS[0].to_dict(),
           "h": 1, "control_period": 0.02, "vehicle": {"url": "udpin:127.0.0.1:1"}}
    s = settings_from_dict(raw, "a.json")
    assert s.vehicle.sysid == ROWS[0].id and s.h == 1.0
    with pytest.raises(AgentError, match=r"^a.json: geofence.radius: must be > 0, got 0"):
        settings_from_dict({**raw, "geofence": {"radius": 0}}, "a.json")


def test_mission_phase_defaults_are_derived() -> None:
    m = parse_mission({"phases": [{"action": "takeoff"}, {"mode": "form",
                                                          "until": {"elapsed": 1}},
                                  {"action": "land"}]}, "dir/m.yaml")
    assert m.name == "m" and m.source == "dir/m.yaml"
    assert [(p.name, p.action, p.timeout) for p in m.phases] == [
        ("takeoff", "takeoff", 60.0), ("form", "mode", None), ("land", "land", None)]
    assert MissionPhase(action="hold", until=Until(elapsed=2)).name == "hold"


def test_the_schema_module_needs_only_the_standard_library() -> None:
    """sim/ (which imports nothing else of swarmctl) uses it too."""
    import ast
    import sys

    tree = ast.parse((ROOT / "swarmctl" / "schema.py").read_text(encoding="utf-8"))
    top = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            top |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            top.add(node.module.split(".")[0])
    assert top - set(sys.stdlib_module_names) - {"__future__"} == {"yaml"}  # inside parse_yaml
    module_level = {a.name for n in tree.body if isinstance(n, ast.Import) for a in n.names}
    assert "yaml" not in module_level
