"""Formation files (configs/*.yaml) -> FormationConfig, validated once at load time.

Schema (docs/formation.md has the full description and an example):

    name: paper8                     # optional, defaults to the file stem
    description: text                # optional
    dimension: 2                     # m, 2 or 3
    reference: [[-1, 1], ...]        # p*, one row per agent (agent 1 first)
    edges: [[1, 2], ...]             # undirected, 1-based, each pair once
    route: auto                      # optional: auto | psd | gain
    gain: {h: null, margin: 2, decay: 2, min_decay: 0.1}   # optional
    modes:
      NAME: {kappa: {s: -1, r: -1}, scale: 1, description: ...}
      NAME: {field: {T: [[0, 1], [0, 0]], t: [0, 0]}}
      NAME: {preset: escort, agent: 2, omega: 1}
"""

from __future__ import annotations

import difflib
import re
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from swarmctl.config import (
    ConfigError,
    as_int,
    as_list,
    as_mapping,
    as_matrix,
    as_number,
    as_str,
    as_vector,
    check_keys,
    read_yaml,
    require,
)
from swarmctl.formation.motion import PRESETS as PRESET_PARAMS
from swarmctl.formation.motion import motion_names
from swarmctl.formation.spec import MODE_KINDS, ROUTES, FormationConfig, GainSpec, ModeSpec

__all__ = ["FormationConfig", "GainSpec", "ModeSpec", "load_formation", "parse_formation"]

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_.-]*$")


def load_formation(path: str | Path) -> FormationConfig:
    """Read and validate a formation YAML file (ConfigError names file, field and fix)."""
    data = read_yaml(path)
    return parse_formation(data, str(path), default_name=Path(path).stem)


def parse_formation(data: Any, source: str, default_name: str | None = None) -> FormationConfig:
    """Validate a parsed formation document into a FormationConfig."""
    if data is None:
        raise ConfigError(source, "", "the file is empty",
                          "write dimension, reference, edges and modes (see docs/formation.md)")
    data = as_mapping(data, source, "(top level)")
    if "formation" in data and "reference" not in data:  # a swarm config (docs/runtime.md)
        raise ConfigError(source, "formation",
                          "this is a swarm config, not a formation file",
                          f"run it on its formation file, "
                          f"{Path(source).parent / str(data['formation'])}")
    check_keys(data, ["name", "description", "dimension", "reference", "edges", "modes", "route",
                      "gain"], source, "")
    name = as_str(data.get("name", default_name or Path(source).stem), source, "name")
    description = as_str(data.get("description", ""), source, "description")
    m_raw = require(data, "dimension", source, "", "2 for planar or 3 for spatial formations")
    m = as_int(m_raw, source, "dimension")
    if m not in (2, 3):
        raise ConfigError(source, "dimension", f"must be 2 or 3, got {m}",
                          "write `dimension: 2` (planar) or `dimension: 3` (spatial)")
    ref = _reference(require(data, "reference", source, "", "one position per agent"), m, source)
    n = ref.shape[0]
    edges = _edges(require(data, "edges", source, "", "pairs of 1-based agent numbers"), n,
                   source)
    _check_connected(edges, n, source)
    route = as_str(data.get("route", "auto"), source, "route", ROUTES)
    gain = _gain(data.get("gain", {}) or {}, source)
    modes_raw = as_mapping(require(data, "modes", source, "", "at least one named mode"), source,
                           "modes")
    if not modes_raw:
        raise ConfigError(source, "modes", "no modes given",
                          "add a mode such as `hold: {preset: hold}`")
    modes = {}
    for mname, spec in modes_raw.items():
        if not isinstance(mname, str) or not _NAME.match(mname):
            raise ConfigError(source, f"modes.{mname}", "invalid mode name",
                              "use letters, digits, '_', '-' or '.', starting with a letter")
        modes[mname] = _mode(mname, spec, m, n, source)
    return FormationConfig(name=name, source=source, dimension=m, reference=ref,
                           edges=edges, modes=MappingProxyType(modes), description=description,
                           route=route, gain=gain)


def _reference(raw: Any, m: int, source: str) -> np.ndarray:
    rows = as_list(raw, source, "reference")
    if not rows:
        raise ConfigError(source, "reference", "no agents", "give one position per agent")
    out = []
    for k, row in enumerate(rows):
        fld = f"reference[{k}] (agent {k + 1})"
        vals = as_list(row, source, fld)
        if len(vals) != m:
            raise ConfigError(source, fld, f"has {len(vals)} coordinates but dimension is {m}",
                              f"give exactly {m} numbers per agent, or change `dimension`")
        out.append([as_number(v, source, f"{fld}[{a}]") for a, v in enumerate(vals)])
    ref = np.array(out, dtype=float)
    ref.setflags(write=False)
    for i in range(len(ref)):
        for j in range(i):
            if np.allclose(ref[i], ref[j], atol=1e-12):
                raise ConfigError(source, f"reference[{i}] (agent {i + 1})",
                                  f"same position as agent {j + 1}",
                                  "give every agent a distinct position")
    return ref


def _edges(raw: Any, n: int, source: str) -> tuple[tuple[int, int], ...]:
    items = as_list(raw, source, "edges")
    if not items:
        raise ConfigError(source, "edges", "no edges", "list the undirected edges as [i, j] pairs")
    seen: dict[frozenset[int], int] = {}
    out = []
    for k, e in enumerate(items):
        fld = f"edges[{k}]"
        pair = as_list(e, source, fld)
        if len(pair) != 2:
            raise ConfigError(source, fld, f"an edge joins 2 agents, got {len(pair)} numbers",
                              "write each edge as [i, j]")
        i = as_int(pair[0], source, fld)
        j = as_int(pair[1], source, fld)
        for a in (i, j):
            if not 1 <= a <= n:
                raise ConfigError(source, fld, f"agent {a} is out of range",
                                  f"agents are numbered 1..{n} (the rows of `reference`)")
        if i == j:
            raise ConfigError(source, fld, f"self edge [{i}, {j}]",
                              "an edge must join two different agents; remove it")
        key = frozenset((i, j))
        if key in seen:
            raise ConfigError(source, fld,
                              f"duplicate edge [{i}, {j}] (same as edges[{seen[key]}])",
                              "list each undirected edge once; remove one of them")
        seen[key] = k
        out.append((i - 1, j - 1))
    return tuple(out)


def _check_connected(edges: tuple[tuple[int, int], ...], n: int, source: str) -> None:
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i, j in edges:
        parent[find(i)] = find(j)
    groups: dict[int, list[int]] = {}
    for a in range(n):
        groups.setdefault(find(a), []).append(a + 1)
    if len(groups) > 1:
        comps = sorted(groups.values())
        text = "; ".join("{" + ", ".join(map(str, c)) + "}" for c in comps)
        raise ConfigError(source, "edges", f"the graph is disconnected: components {text}",
                          f"add an edge joining them, e.g. [{comps[0][-1]}, {comps[1][0]}]")


def _gain(raw: Any, source: str) -> GainSpec:
    g = as_mapping(raw, source, "gain")
    check_keys(g, ["h", "margin", "decay", "min_decay"], source, "gain")
    h = g.get("h")
    return GainSpec(
        h=None if h is None else as_number(h, source, "gain.h", positive=True),
        margin=as_number(g.get("margin", 2.0), source, "gain.margin", positive=True),
        decay=as_number(g.get("decay", 2.0), source, "gain.decay", positive=True),
        min_decay=as_number(g.get("min_decay", 0.1), source, "gain.min_decay", positive=True),
    )


def _mode(name: str, raw: Any, m: int, n: int, source: str) -> ModeSpec:
    fld = f"modes.{name}"
    spec = as_mapping(raw, source, fld)
    kinds = [k for k in MODE_KINDS if k in spec]
    if len(kinds) != 1:
        got = "none" if not kinds else " and ".join(kinds)
        raise ConfigError(source, fld, f"a mode needs exactly one of kappa, field, preset (got "
                          f"{got})", "e.g. `kappa: {s: -1, r: -1}` or `preset: consensus`")
    kind = kinds[0]
    common = ["description", "scale"]
    description = as_str(spec.get("description", ""), source, f"{fld}.description")
    scale = as_number(spec.get("scale", 1.0), source, f"{fld}.scale")
    if kind == "kappa":
        check_keys(spec, ["kappa", *common], source, fld)
        kap = as_mapping(spec["kappa"], source, f"{fld}.kappa")
        if not kap:
            raise ConfigError(source, f"{fld}.kappa", "empty",
                              "give at least one motion coordinate, e.g. {r: 1}")
        names = motion_names(m)
        params = {}
        for key, val in kap.items():
            if key not in names:
                close = difflib.get_close_matches(str(key), names, n=1)
                hint = f"did you mean `{close[0]}`? " if close else ""
                raise ConfigError(source, f"{fld}.kappa.{key}", f"unknown motion in {m}D",
                                  f"{hint}use one of {', '.join(names)}")
            params[key] = as_number(val, source, f"{fld}.kappa.{key}")
        return ModeSpec(name, kind, MappingProxyType(params), description, scale)
    if kind == "field":
        check_keys(spec, ["field", *common], source, fld)
        f = as_mapping(spec["field"], source, f"{fld}.field")
        check_keys(f, ["T", "t"], source, f"{fld}.field")
        T = as_matrix(f.get("T", [[0.0] * m] * m), source, f"{fld}.field.T", m, m)
        t = as_vector(f.get("t", [0.0] * m), source, f"{fld}.field.t", m)
        return ModeSpec(name, kind, MappingProxyType(
            {"T": tuple(tuple(r) for r in T), "t": tuple(t)}), description, scale)
    preset = as_str(spec["preset"], source, f"{fld}.preset", list(PRESET_PARAMS))
    allowed = PRESET_PARAMS[preset]
    check_keys(spec, ["preset", *allowed, *common], source, fld)
    params: dict[str, Any] = {"preset": preset}
    for key in allowed:
        if key not in spec:
            continue
        pf = f"{fld}.{key}"
        val = spec[key]
        if key == "agent":
            params[key] = as_int(val, source, pf, lo=1, hi=n)
        elif key in ("direction", "axis"):
            vec = as_vector(val, source, pf, m if key == "direction" else 3)
            if max(abs(x) for x in vec) == 0.0:
                raise ConfigError(source, pf, "is the zero vector",
                                  "give a non-zero direction (it is normalised)")
            if key == "axis" and m != 3:
                raise ConfigError(source, pf, "an axis only applies in 3D",
                                  "remove it (2D rotations are about the vertical)")
            params[key] = tuple(vec)
        elif key == "omega" and m == 3 and isinstance(val, list):
            params[key] = tuple(as_vector(val, source, pf, 3))
        else:
            params[key] = as_number(val, source, pf)
    if preset == "escort" and "agent" not in params:
        raise ConfigError(source, f"{fld}.agent", "missing",
                          f"add `agent: k` (1..{n}), the agent the others orbit")
    return ModeSpec(name, kind, MappingProxyType(params), description, scale)
