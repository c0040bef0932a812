"""FormationDesign: stress, motions and gains for one formation config (`swarmctl design`).

Closed loop of agent i (paper-notes §1, with the printed -kappa sign corrected to +):

    u_i = -h k_i sum_j w_ij (p_i - p_j) + sum_j mu_ij(T, t) (p_i - p_j),
    i.e. dP/dt = (-h K L + Lmu) P,   Lmu linear in the mode's field (T, t).

`document` is the Design it produces (swarmctl/formation/document.py, docs/design-json.md): what
the launcher, the ground station and the agents use.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from types import MappingProxyType

import numpy as np

from swarmctl.formation.document import Design, DesignMode, ModeGain, StressRecord
from swarmctl.formation.errors import FormationError
from swarmctl.formation.framework import Framework
from swarmctl.formation.motion import (
    AffineField,
    MuDesign,
    design_basis_mu,
    field_from_kappa,
    preset_field,
)
from swarmctl.formation.row import AgentRow
from swarmctl.formation.spec import FormationConfig, ModeSpec
from swarmctl.formation.stability import (
    ModeStability,
    abscissa,
    largest_root,
    max_period,
    motion_rate,
    off_shape_blocks,
    on_shape,
    theorem_bound,
)
from swarmctl.formation.stress import StressDesign, design_stress

MU_TOL = 1e-8


def resolve_mode(spec: ModeSpec, reference_centred: np.ndarray) -> AffineField:
    """The velocity field (T, t) of a config mode, times its scale."""
    m = reference_centred.shape[1]
    if spec.kind == "kappa":
        f = field_from_kappa(dict(spec.params), m)
    elif spec.kind == "field":
        f = AffineField(np.array(spec.params["T"], dtype=float),
                        np.array(spec.params["t"], dtype=float))
    else:
        params = {k: v for k, v in spec.params.items() if k != "preset"}
        f = preset_field(spec.params["preset"], reference_centred, **params)
    return f.scaled(spec.scale)


@dataclass(frozen=True, eq=False)
class FormationDesign:
    config: FormationConfig
    framework: Framework
    reference: np.ndarray  # (n, m) centred
    weights: np.ndarray  # (|E|,)
    gains: np.ndarray  # (n,)
    laplacian: np.ndarray  # L (n, n)
    KL: np.ndarray  # K L (n, n)
    h: float
    route: str
    reason: str
    stress: StressDesign
    mu: MuDesign
    fields: Mapping[str, AffineField]  # every config mode, resolved
    per_mode: Mapping[str, ModeStability]  # at h

    @property
    def n(self) -> int:
        return self.framework.n

    @property
    def m(self) -> int:
        return self.framework.m

    @property
    def control_period_max(self) -> float:
        return min((s.max_period for s in self.per_mode.values()), default=float("inf"))

    def lmu(self, field: AffineField) -> np.ndarray:
        """Lmu (n x n) of a field: (Lmu)_ii = sum_j mu_ij, (Lmu)_ij = -mu_ij (linear in field)."""
        return self.mu.lmu(field)

    def closed_loop(self, field: AffineField, h: float | None = None) -> np.ndarray:
        """A = -h K L + Lmu(field); dP/dt = A @ P for P (n, m)."""
        hh = self.h if h is None else float(h)
        return -hh * self.KL + self.lmu(field)

    def stability(self, field: AffineField, h: float | None = None) -> ModeStability:
        return _mode_stability(self.framework, self.KL, self.lmu(field), field,
                               self.h if h is None else float(h), self.config)

    def agent_row(self, agent_id: int) -> AgentRow:
        """The row of one agent (1-based id): its gain, neighbours, weights and mu."""
        i = int(agent_id) - 1
        if not 0 <= i < self.n:
            raise FormationError(f"agent {agent_id} is not an agent 1..{self.n}")
        fw = self.framework
        nb = fw.neighbours[i]
        start = sum(len(fw.neighbours[a]) for a in range(i))
        return AgentRow(
            id=i + 1, k=float(self.gains[i]), neighbours=tuple(j + 1 for j in nb),
            weights=tuple(float(self.weights[fw.edge_index[(i, j)]]) for j in nb),
            mu=tuple(tuple(self.mu.values[q, start : start + len(nb)].tolist())
                     for q in range(self.mu.values.shape[0])))

    @cached_property
    def document(self) -> Design:
        """The design document (docs/design-json.md) of this design."""
        s = self.stress
        fw = self.framework
        return Design(
            formation=self.config.name, source=self.config.source, dimension=self.m,
            reference=tuple(tuple(r) for r in np.asarray(self.config.reference, float).tolist()),
            edges=tuple((i + 1, j + 1) for i, j in fw.edges),
            stress=StressRecord(
                route=self.route, reason=self.reason, weights=tuple(self.weights.tolist()),
                gains=tuple(self.gains.tolist()), margin=float(s.margin),
                lambda_max=float(s.lambda_max),
                sdp_lambda_min=None if s.sdp_lambda_min is None else float(s.sdp_lambda_min)),
            modes={name: DesignMode(self.fields[name], spec.kind, spec.description)
                   for name, spec in self.config.modes.items()},
            h=self.h,
            per_mode={name: ModeGain.of(st) for name, st in self.per_mode.items()},
            agents=tuple(self.agent_row(i + 1) for i in range(self.n)))

    def to_json(self) -> dict:
        """The design document as JSON (docs/design-json.md)."""
        return self.document.to_json()


def _mode_stability(fw: Framework, KL: np.ndarray, Lmu: np.ndarray, field: AffineField,
                    h: float, config: FormationConfig, h_decay: float | None = None,
                    h_critical: float | None = None) -> ModeStability:
    Ak, M = off_shape_blocks(fw.u_perp, KL, Lmu)
    hc = largest_root(Ak, M) if h_critical is None else h_critical
    if h_decay is None:
        h_decay = largest_root(Ak, M, shift=_target_decay(field, fw, config))
    ev, fixed = on_shape(field.T, field.t, fw.centroid)
    return ModeStability(
        h_critical=hc, theorem_bound=theorem_bound(Ak, M), h=h,
        off_shape_abscissa=abscissa(Ak, M, h), on_shape_eigenvalues=ev, fixed_point=fixed,
        max_period=max_period(Ak, M, h), h_decay=h_decay)


def _target_decay(field: AffineField, fw: Framework, config: FormationConfig) -> float:
    """Off-shape decay rate asked of h: decay x the mode's motion rate, at least min_decay."""
    g = config.gain
    return max(g.decay * motion_rate(field.T, field.t, fw.size), g.min_decay)


def design_formation(config: FormationConfig, h: float | None = None,
                     route: str | None = None) -> FormationDesign:
    """Stress (PSD or gain route), mu for the complete basis, and h valid for every mode.

    h: use this gain instead of the recommended one (the config's gain.h if not given).
    Raises FormationError (message prefixed with the config's source) if no design exists.
    """
    try:
        return _design(config, h, route)
    except FormationError as exc:
        msg = str(exc)
        if not msg.startswith(config.source):
            raise FormationError(f"{config.source}: {msg}") from None
        raise


def _design(config: FormationConfig, h: float | None, route: str | None) -> FormationDesign:
    fw = Framework(config.reference, config.edges)
    fw.check_structure()
    stress = design_stress(fw, route=route or config.route)
    mu = design_basis_mu(fw)
    bad = np.flatnonzero(mu.residual > MU_TOL * max(1.0, fw.size))
    if bad.size:
        i = int(bad[0])
        raise FormationError(f"agent {i + 1}: motion parameters mu do not reproduce the basis "
                             f"motions (residual {mu.residual[i]:.3g}); it needs {fw.m} "
                             f"independent neighbour directions")
    fields = {name: resolve_mode(spec, fw.centred) for name, spec in config.modes.items()}
    L = fw.laplacian(stress.weights)
    KL = stress.gains[:, None] * L
    # exact thresholds per mode, then one h valid (with margin) for all of them
    Ak = fw.u_perp.T @ KL @ fw.u_perp
    crit, decay = {}, {}
    for name, f in fields.items():
        M = fw.u_perp.T @ mu.lmu(f) @ fw.u_perp
        crit[name] = largest_root(Ak, M)
        decay[name] = largest_root(Ak, M, shift=_target_decay(f, fw, config))
    if h is None:
        h = config.gain.h
    if h is None:
        h = max([config.gain.margin * c for c in crit.values()] + list(decay.values()))
    h = float(h)
    if not h > 0:
        raise FormationError(f"gain h must be > 0, got {h}")
    per_mode = {}
    for name, f in fields.items():
        per_mode[name] = _mode_stability(fw, KL, mu.lmu(f), f, h, config, decay[name],
                                         crit[name])
    return FormationDesign(
        config=config, framework=fw, reference=fw.centred, weights=stress.weights,
        gains=stress.gains, laplacian=L, KL=KL, h=h, route=stress.route, reason=stress.reason,
        stress=stress, mu=mu, fields=MappingProxyType(fields),
        per_mode=MappingProxyType(per_mode))
