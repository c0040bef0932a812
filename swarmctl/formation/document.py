"""The design document: what the design step produces and the launcher and the ground station use
(each agent gets its own row of it), as frozen typed values (docs/design-json.md is its JSON form).

`Design.to_json()` gives the JSON object, `Design.from_json()` validates one back (every mistake
is a DesignError naming the field, the agent and the fix), and `from_json(to_json(d)) == d`.
Everything else a reader needs is derived from the stored fields, never stored twice: the centroid,
the basis names, the named motions, the largest control period over the modes, each agent's mu
residual, and the matrices the agents fly (K L and the basis Lmu), which are assembled from the
rows themselves, so that the ground station's checks are about what the agents really do.

`Design.mode_field` is the one resolver of mode names: the built-in zero field `form`, the modes
of the formation file, the presets and the named motions.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from types import MappingProxyType
from typing import Any

import numpy as np

from swarmctl.formation.errors import DesignError, FormationError
from swarmctl.formation.framework import Framework
from swarmctl.formation.motion import (
    PRESETS,
    AffineField,
    motion,
    motion_names,
    named_motions,
    preset_field,
)
from swarmctl.formation.row import AgentRow, basis_names
from swarmctl.formation.spec import MODE_KINDS
from swarmctl.formation.stability import (
    ModeStability,
    abscissa,
    largest_root,
    max_period,
    off_shape_blocks,
)

__all__ = ["FORM", "SCHEMA", "AgentRow", "Design", "DesignMode", "ModeGain", "StressRecord"]

SCHEMA = "swarmctl.design/1"
FORM = "form"  # the built-in zero field: pure formation control (acquire and keep the shape)
TAKEN_ROUTES = ("psd", "gain")  # the routes a design can have taken (spec.ROUTES adds "auto")
_REGENERATE = "regenerate it with `swarmctl design FORMATION --json`"


# ---------------------------------------------------------------------------------- records
@dataclass(frozen=True)
class StressRecord:
    """How the stress was designed (the document's `stress` object)."""

    route: str  # "psd" | "gain"
    reason: str
    weights: tuple[float, ...]  # w per edge, edge order (unit 2-norm)
    gains: tuple[float, ...]  # k_i per agent
    margin: float  # min Re of the non-zero eigenvalues of K L
    lambda_max: float  # max |eigenvalue| of K L
    sdp_lambda_min: float | None = None  # gain route: best lambda_min of a unit stress, if known

    @property
    def ratio(self) -> float:
        return self.margin / self.lambda_max if self.lambda_max > 0 else 0.0


@dataclass(frozen=True)
class DesignMode:
    """A mode of the formation file, resolved to its field (scale included)."""

    field: AffineField
    kind: str  # "kappa" | "field" | "preset"
    description: str = ""


@dataclass(frozen=True)
class ModeGain:
    """The stability numbers of one mode at the design's h (the document's `gain.per_mode`)."""

    h_critical: float  # off-shape block Hurwitz iff h > h_critical
    theorem_bound: float  # Theorem 1's sufficient bound (inf if it cannot be evaluated)
    off_shape_abscissa: float  # max Re eig of the off-shape block at h
    on_shape_eigenvalues: tuple[complex, ...]  # eig([[T, t], [0, 0]])
    fixed_point: tuple[float, ...] | None  # c = -T^-1 t in the frame of the reference as written
    max_period: float  # largest stable zero-order-hold control period at h

    @classmethod
    def of(cls, st: ModeStability) -> ModeGain:
        return cls(float(st.h_critical), float(st.theorem_bound), float(st.off_shape_abscissa),
                   tuple(complex(z) for z in st.on_shape_eigenvalues),
                   None if st.fixed_point is None else tuple(float(x) for x in st.fixed_point),
                   float(st.max_period))


# ---------------------------------------------------------------------------------- the design
@dataclass(frozen=True)
class Design:
    """One formation's design, as flown: the agents' rows, the modes and the gain h."""

    formation: str  # name from the formation file
    source: str  # the formation file
    dimension: int  # m
    reference: tuple[tuple[float, ...], ...]  # p* as written in the file (n x m)
    edges: tuple[tuple[int, int], ...]  # undirected, 1-based, file order
    stress: StressRecord
    modes: Mapping[str, DesignMode]  # every mode of the file, in file order
    h: float  # the recommended gain, valid with margin for every mode
    per_mode: Mapping[str, ModeGain]  # at h
    agents: tuple[AgentRow, ...]  # agent i is agents[i - 1]

    def __post_init__(self) -> None:
        object.__setattr__(self, "modes", MappingProxyType(dict(self.modes)))
        object.__setattr__(self, "per_mode", MappingProxyType(dict(self.per_mode)))

    # -- derived -------------------------------------------------------------------------------
    @property
    def n(self) -> int:
        return len(self.reference)

    @property
    def m(self) -> int:
        return self.dimension

    @property
    def basis(self) -> list[str]:
        return basis_names(self.dimension)

    @property
    def control_period_max(self) -> float:
        """The largest stable control period at h over the file's modes (inf without modes)."""
        return min((g.max_period for g in self.per_mode.values()), default=math.inf)

    @cached_property
    def framework(self) -> Framework:
        return Framework(self.reference, tuple((i - 1, j - 1) for i, j in self.edges))

    @property
    def centroid(self) -> np.ndarray:
        return self.framework.centroid

    @property
    def centred(self) -> np.ndarray:
        """p* in the body frame of its centroid (the frame the modes' fields are written in)."""
        return self.framework.centred

    @cached_property
    def _row_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """K L (n x n) and the basis Lmu_c (basis x n x n), assembled from the rows:
        (KL)_ij = -k_i w_ij, (KL)_ii = k_i sum_j w_ij; (Lmu_c)_ij = -mu^c_ij, (Lmu_c)_ii = sum_j
        mu^c_ij."""
        n = self.n
        KL = np.zeros((n, n))
        lmu = np.zeros((len(self.basis), n, n))
        for row in self.agents:
            i = row.id - 1
            nb = [j - 1 for j in row.neighbours]
            kw = row.k * np.asarray(row.weights)
            KL[i, nb] -= kw
            KL[i, i] += kw.sum()
            mu = np.asarray(row.mu)  # (basis, deg)
            lmu[:, i, nb] -= mu
            lmu[:, i, i] += mu.sum(axis=1)
        return KL, lmu

    @property
    def KL(self) -> np.ndarray:
        return self._row_matrices[0]

    def lmu(self, field: AffineField) -> np.ndarray:
        """Lmu (n x n) of a field as the rows fly it: linear in the field's basis coordinates."""
        return np.tensordot(field.coordinates, self._row_matrices[1], axes=1)

    def off_shape_blocks(self, field: AffineField) -> tuple[np.ndarray, np.ndarray]:
        """(U2^T K L U2, U2^T Lmu U2): the off-shape block at gain h is -h * first + second."""
        return off_shape_blocks(self.framework.u_perp, self.KL, self.lmu(field))

    def off_shape_abscissa(self, field: AffineField, h: float) -> float:
        """max Re eig of the off-shape block at h: < 0 iff the agents keep the shape (notes §6)."""
        return abscissa(*self.off_shape_blocks(field), h)

    def h_critical(self, field: AffineField) -> float:
        """The exact gain above which the field keeps the shape (0 if every h > 0 does, inf if
        no gain does)."""
        try:
            return largest_root(*self.off_shape_blocks(field))
        except FloatingPointError:
            return math.inf

    def h_for_decay(self, field: AffineField, rate: float) -> float:
        """The smallest h above which the field's off-shape block decays at least at `rate`
        (1/s), i.e. the largest h with abscissa >= -rate (inf if no gain does)."""
        try:
            return largest_root(*self.off_shape_blocks(field), shift=rate)
        except FloatingPointError:
            return math.inf

    def max_period(self, field: AffineField, h: float) -> float:
        """The largest stable zero-order-hold control period of a field at h (0 if unstable)."""
        return max_period(*self.off_shape_blocks(field), h)

    @cached_property
    def mu_residual(self) -> tuple[float, ...]:
        """Per agent: max over basis motions of |sum_j mu_ij z*_ij - v*_i| (0 when the row
        reproduces every basis motion on p*)."""
        p, m = self.centred, self.dimension
        out = []
        for row in self.agents:
            i = row.id - 1
            Z = (p[i] - p[[j - 1 for j in row.neighbours]]).T  # m x deg
            V = np.zeros((m, m + m * m))
            V[:, :m] = np.eye(m)
            for a in range(m):
                V[a, m + a * m: m + (a + 1) * m] = p[i]
            out.append(float(np.abs(Z @ np.asarray(row.mu).T - V).max()))
        return tuple(out)

    # -- mode names ----------------------------------------------------------------------------
    def mode_names(self) -> list[str]:
        """Every name `mode_field` accepts, in the order it tries them."""
        out = [FORM, *self.modes]
        out += [p for p in PRESETS if p not in out]
        out += [n for n in motion_names(self.dimension) if n not in out]
        return out

    def mode_field(self, name: str, params: Mapping[str, float] | None = None) -> AffineField:
        """The field (T, t) of a mode name with parameters; FormationError says why not.

        Names resolve in this order: `form` (the zero field, no parameters); a mode of the
        formation file (as designed when given no parameters; with parameters only if it is named
        after a preset, which then takes them); a preset (consensus, escort, coverage, shear,
        travel, hold) with its parameters; a named or basis motion (t1, r, s, s1, ..., E12) at
        unit rate, scaled by `rate`.
        """
        params = dict(params or {})
        for key, value in params.items():
            if not math.isfinite(float(value)):
                raise FormationError(f"mode {name!r}: parameter {key}={value!r} is not finite")
        try:
            return self._mode_field(name, params)
        except (TypeError, ValueError) as exc:
            raise FormationError(f"mode {name!r}: bad parameter: {exc}") from None

    def _mode_field(self, name: str, params: dict[str, float]) -> AffineField:
        m = self.dimension
        if name == FORM:
            if params:
                raise FormationError(f"mode 'form' takes no parameters (got {', '.join(params)})")
            return AffineField.zero(m)
        if name in self.modes and not params:
            return self.modes[name].field
        if name in self.modes or name in PRESETS:
            if name not in PRESETS:
                raise FormationError(
                    f"mode {name!r} of the formation file is fixed and takes no parameters "
                    f"(got {', '.join(params)}); use kappa=... to scale it")
            if "agent" in params:
                agent = params["agent"]
                if float(agent) != int(agent):
                    raise FormationError(f"mode {name!r}: agent={agent} must be a whole agent id")
                params["agent"] = int(agent)
            try:
                return preset_field(name, self.centred, **params)
            except FormationError as exc:
                raise FormationError(f"mode {name!r}: {exc}") from None
        if name in motion_names(m):
            rate = float(params.pop("rate", 1.0))
            if params:
                raise FormationError(f"motion {name!r} takes only `rate` and `kappa` "
                                     f"(got {', '.join(params)})")
            return motion(name, m).scaled(rate)
        raise FormationError(f"unknown mode {name!r}; known modes: {', '.join(self.mode_names())}")

    # -- JSON ----------------------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        """The JSON object of docs/design-json.md (strict JSON: non-finite numbers are null)."""
        s = self.stress
        return {
            "schema": SCHEMA,
            "formation": self.formation,
            "source": self.source,
            "dimension": self.dimension,
            "n": self.n,
            "reference": [list(r) for r in self.reference],
            "centroid": self.centroid.tolist(),
            "edges": [[i, j] for i, j in self.edges],
            "stress": {
                "route": s.route,
                "reason": s.reason,
                "weights": list(s.weights),
                "gains": list(s.gains),
                "margin": s.margin,
                "lambda_max": s.lambda_max,
                "ratio": s.ratio,
                "sdp_lambda_min": _num(s.sdp_lambda_min),
            },
            "basis": self.basis,
            "motions": {k: f.to_json() for k, f in named_motions(self.dimension).items()},
            "modes": {name: {**mode.field.to_json(), "kind": mode.kind,
                             "description": mode.description}
                      for name, mode in self.modes.items()},
            "gain": {
                "h": self.h,
                "per_mode": {name: {
                    "h_critical": g.h_critical,
                    "theorem_bound": _num(g.theorem_bound),
                    "off_shape_abscissa": g.off_shape_abscissa,
                    "on_shape_eigenvalues": [[z.real, z.imag] for z in g.on_shape_eigenvalues],
                    "fixed_point": None if g.fixed_point is None else list(g.fixed_point),
                    "max_period": _num(g.max_period),
                } for name, g in self.per_mode.items()},
            },
            "control_period_max": _num(self.control_period_max),
            "agents": [{**row.to_dict(), "mu_residual": res}
                       for row, res in zip(self.agents, self.mu_residual, strict=True)],
        }

    @classmethod
    def from_json(cls, raw: Any, where: str = "<design>") -> Design:
        """Validate a parsed design document (`where` names it in every error: a file path).

        Derived fields (centroid, basis, motions, ratio, control_period_max, mu_residual) are
        not read back; unknown fields are ignored (later versions may add some).
        """
        return _Reader(where).design(raw)


def _num(x: float | None) -> float | None:
    """JSON has no inf/nan: they are written as null."""
    return None if x is None or not math.isfinite(x) else float(x)


# ---------------------------------------------------------------------------------- reading
class _Reader:
    """from_json's validation: every error is `WHERE: FIELD: problem; fix`."""

    def __init__(self, where: str) -> None:
        self.where = where

    def error(self, field: str, problem: str, fix: str = _REGENERATE) -> DesignError:
        return DesignError(f"{self.where}: {field}: {problem}; {fix}")

    def get(self, raw: Mapping[str, Any], key: str, field: str, default: Any = ...) -> Any:
        if key in raw:
            return raw[key]
        if default is ...:
            raise self.error(field, "missing")
        return default

    def mapping(self, value: Any, field: str) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.error(field, f"must be an object, got {_kind(value)}")
        return value

    def items(self, value: Any, field: str, length: int | None = None, what: str = "") -> list:
        if not isinstance(value, list):
            raise self.error(field, f"must be a list, got {_kind(value)}")
        if length is not None and len(value) != length:
            raise self.error(field, f"has {len(value)} entries, expected {length}{what}")
        return value

    def number(self, value: Any, field: str, *, inf_if_null: bool = False,
               positive: bool = False) -> float:
        if value is None and inf_if_null:
            return math.inf
        if isinstance(value, bool) or not isinstance(value, int | float) \
                or not math.isfinite(value):
            raise self.error(field, f"must be a finite number, got {value!r}")
        if positive and not value > 0:
            raise self.error(field, f"must be > 0, got {value!r}")
        return float(value)

    def text(self, value: Any, field: str, choices: tuple[str, ...] | None = None) -> str:
        if not isinstance(value, str):
            raise self.error(field, f"must be text, got {_kind(value)}")
        if choices is not None and value not in choices:
            raise self.error(field, f"unknown value {value!r} (expected {', '.join(choices)})")
        return value

    def vector(self, value: Any, field: str, length: int, what: str = "") -> tuple[float, ...]:
        items = self.items(value, field, length, what)
        return tuple(self.number(x, f"{field}[{k}]") for k, x in enumerate(items))

    def matrix(self, value: Any, field: str, rows: int, cols: int, what: str = ""
               ) -> tuple[tuple[float, ...], ...]:
        items = self.items(value, field, rows, what)
        return tuple(self.vector(r, f"{field}[{k}]", cols) for k, r in enumerate(items))

    # -- the document --------------------------------------------------------------------------
    def design(self, raw: Any) -> Design:
        if not isinstance(raw, Mapping):
            raise DesignError(f"{self.where}: a design document must be a JSON object, got "
                              f"{_kind(raw)}; {_REGENERATE}")
        schema = self.get(raw, "schema", "schema")
        if schema != SCHEMA:
            raise self.error("schema", f"{schema!r} is not {SCHEMA!r} (a design of another "
                             "version)", _REGENERATE + " with this version of swarmctl")
        m = self.get(raw, "dimension", "dimension")
        if m not in (2, 3) or isinstance(m, bool):
            raise self.error("dimension", f"must be 2 or 3, got {m!r}")
        reference = self.reference(self.get(raw, "reference", "reference"), m)
        n = len(reference)
        if raw.get("n", n) != n:
            raise self.error("n", f"is {raw.get('n')!r} but `reference` has {n} agents")
        edges = self.edges(self.get(raw, "edges", "edges"), n)
        if "basis" in raw and raw["basis"] != basis_names(m):
            raise self.error("basis", f"{raw['basis']!r} is not this version's basis order "
                             f"{basis_names(m)}")
        stress = self.stress(self.mapping(self.get(raw, "stress", "stress"), "stress"), n,
                             len(edges))
        modes = self.modes(self.mapping(self.get(raw, "modes", "modes"), "modes"), m)
        gain = self.mapping(self.get(raw, "gain", "gain"), "gain")
        h = self.number(self.get(gain, "h", "gain.h"), "gain.h", positive=True)
        per_mode = self.per_mode(self.mapping(gain.get("per_mode", {}), "gain.per_mode"), m)
        agents = self.agents(self.get(raw, "agents", "agents"), m, n, edges)
        return Design(
            formation=self.text(raw.get("formation", ""), "formation"),
            source=self.text(raw.get("source", ""), "source"),
            dimension=m, reference=reference, edges=edges, stress=stress, modes=modes, h=h,
            per_mode=per_mode, agents=agents)

    def reference(self, value: Any, m: int) -> tuple[tuple[float, ...], ...]:
        rows = self.items(value, "reference")
        if not rows:
            raise self.error("reference", "no agents")
        return tuple(self.vector(r, f"reference[{k}] (agent {k + 1})", m,
                                 f" (the dimension is {m})") for k, r in enumerate(rows))

    def edges(self, value: Any, n: int) -> tuple[tuple[int, int], ...]:
        out: list[tuple[int, int]] = []
        seen: set[frozenset[int]] = set()
        for k, e in enumerate(self.items(value, "edges")):
            pair = self.items(e, f"edges[{k}]", 2, " (an edge joins 2 agents)")
            if not all(isinstance(a, int) and not isinstance(a, bool) and 1 <= a <= n
                       for a in pair) or pair[0] == pair[1]:
                raise self.error(f"edges[{k}]", f"{pair!r} is not a pair of two different agents "
                                 f"1..{n}")
            key = frozenset(pair)
            if key in seen:
                raise self.error(f"edges[{k}]", f"duplicate edge {pair!r}")
            seen.add(key)
            out.append((pair[0], pair[1]))
        return tuple(out)

    def stress(self, raw: Mapping[str, Any], n: int, n_edges: int) -> StressRecord:
        sdp = raw.get("sdp_lambda_min")
        return StressRecord(
            route=self.text(self.get(raw, "route", "stress.route"), "stress.route", TAKEN_ROUTES),
            reason=self.text(raw.get("reason", ""), "stress.reason"),
            weights=self.vector(self.get(raw, "weights", "stress.weights"), "stress.weights",
                                n_edges, " (one per edge)"),
            gains=self.vector(self.get(raw, "gains", "stress.gains"), "stress.gains", n,
                              " (one per agent)"),
            margin=self.number(self.get(raw, "margin", "stress.margin"), "stress.margin"),
            lambda_max=self.number(self.get(raw, "lambda_max", "stress.lambda_max"),
                                   "stress.lambda_max"),
            sdp_lambda_min=None if sdp is None else self.number(sdp, "stress.sdp_lambda_min"))

    def modes(self, raw: Mapping[str, Any], m: int) -> dict[str, DesignMode]:
        out = {}
        for name, spec in raw.items():
            fld = f"modes.{name}"
            spec = self.mapping(spec, fld)
            T = self.matrix(self.get(spec, "T", f"{fld}.T"), f"{fld}.T", m, m, f" ({m} x {m})")
            t = self.vector(self.get(spec, "t", f"{fld}.t"), f"{fld}.t", m)
            out[str(name)] = DesignMode(
                AffineField(np.array(T), np.array(t)),
                self.text(self.get(spec, "kind", f"{fld}.kind"), f"{fld}.kind", MODE_KINDS),
                self.text(spec.get("description", ""), f"{fld}.description"))
        return out

    def per_mode(self, raw: Mapping[str, Any], m: int) -> dict[str, ModeGain]:
        out = {}
        for name, g in raw.items():
            fld = f"gain.per_mode.{name}"
            g = self.mapping(g, fld)

            def num(key: str, inf_if_null: bool = False, g=g, fld=fld) -> float:
                return self.number(self.get(g, key, f"{fld}.{key}"), f"{fld}.{key}",
                                   inf_if_null=inf_if_null)

            ev = self.items(self.get(g, "on_shape_eigenvalues", f"{fld}.on_shape_eigenvalues"),
                           f"{fld}.on_shape_eigenvalues", m + 1)
            eig = tuple(complex(*self.vector(z, f"{fld}.on_shape_eigenvalues[{k}]", 2,
                                             " ([real, imaginary])"))
                        for k, z in enumerate(ev))
            fp = self.get(g, "fixed_point", f"{fld}.fixed_point", None)
            out[str(name)] = ModeGain(
                h_critical=num("h_critical"), theorem_bound=num("theorem_bound", True),
                off_shape_abscissa=num("off_shape_abscissa"), on_shape_eigenvalues=eig,
                fixed_point=None if fp is None else self.vector(fp, f"{fld}.fixed_point", m),
                max_period=num("max_period", True))
        return out

    def agents(self, value: Any, m: int, n: int, edges: tuple[tuple[int, int], ...]
               ) -> tuple[AgentRow, ...]:
        rows = self.items(value, "agents", n, " (one row per agent of `reference`)")
        graph: list[set[int]] = [set() for _ in range(n + 1)]
        for i, j in edges:
            graph[i].add(j)
            graph[j].add(i)
        out = []
        for k, raw in enumerate(rows):
            row = AgentRow.from_dict(raw, m, where=f"{self.where}: agents[{k}]")
            fld = f"agents[{k}] (agent {row.id})"
            if row.id != k + 1:
                raise self.error(f"{fld}.id", f"agent {k + 1}'s row must come at position {k} "
                                 f"(rows are in id order), got id {row.id}")
            if set(row.neighbours) != graph[row.id]:
                raise self.error(f"{fld}.neighbours",
                                 f"{list(row.neighbours)} are not the agent's neighbours in "
                                 f"`edges` ({sorted(graph[row.id])})")
            out.append(row)
        return tuple(out)


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"a boolean ({value})"
    if isinstance(value, Mapping):
        return "an object"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, str):
        return f"text ({value!r})"
    return f"{type(value).__name__} {value!r}"
