"""The ground station's mode book: names + parameters -> the field (T, t) agents fly, and the
activation time that makes every agent switch on the same control tick. Pure: no bus, no clock.

A mode is the velocity field v = T p + t in the body frame of the centred p* (docs/architecture.md).
The GCS publishes kappa * (T, t), where kappa is the swarm's overall speed (swarm config `kappa`,
optionally overridden per phase or by the `kappa` parameter): a common scaling keeps S invariant.

Names resolve in this order: the built-in zero field `form` (pure formation control: acquire and
keep the shape), the modes of the formation file (as designed, or re-parameterised when they are
presets), then the formation engine's presets (consensus, escort, coverage, shear, travel, hold)
and single named motions (t1, r, s, s1, ... at unit rate, `rate` scales them).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from swarmctl.errors import SwarmctlError

FORM = "form"


class ModeError(SwarmctlError):
    """A mode request the GCS refuses (the swarm keeps its current mode)."""


@dataclass(frozen=True)
class Field:
    name: str
    T: tuple[tuple[float, ...], ...]
    t: tuple[float, ...]

    def velocity(self, p: np.ndarray) -> np.ndarray:
        """v = T p + t for body-frame positions p (n x m)."""
        return np.asarray(p) @ np.asarray(self.T).T + np.asarray(self.t)


def activation_time(now: float, period: float, margin: float) -> float:
    """Just before the first aligned control tick k * period at least `margin` s after `now`.

    Agents tick at k * period on the shared clock and switch on the first tick >= activate_at, so
    an aligned activate_at names one tick unambiguously; the margin (several periods + bus
    latency) makes the mode arrive everywhere before that tick.
    """
    if not period > 0 or margin < 0:
        raise ValueError("period must be > 0 and margin >= 0")
    k = math.ceil((now + margin) / period - 1e-9)
    # A hair before tick k, so float rounding can never push "first tick >= activate_at" to k+1.
    return k * period - 1e-3 * period


def row_matrices(design: Mapping[str, Any]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """K L and the basis Lmu_c (n x n) assembled from the agents' rows (what they fly):
    (KL)_ij = -k_i w_ij, (KL)_ii = k_i sum_j w_ij;
    (Lmu_c)_ij = -mu^c_ij, (Lmu_c)_ii = sum_j mu^c_ij."""
    n = int(design["n"])
    KL = np.zeros((n, n))
    basis: dict[str, np.ndarray] = {}
    for row in design["agents"]:
        i = int(row["id"]) - 1
        for k, j in enumerate(row["neighbours"]):
            KL[i, j - 1] -= row["k"] * row["weights"][k]
            KL[i, i] += row["k"] * row["weights"][k]
            for name, values in row["mu"].items():
                M = basis.setdefault(name, np.zeros((n, n)))
                M[i, j - 1] -= values[k]
                M[i, i] += values[k]
    return KL, basis


def off_shape_abscissa(design: Mapping[str, Any], h: float, field: Field,
                       cache: dict | None = None) -> float:
    """max Re eig(U_perp^T (-h K L + Lmu(T, t)) U_perp): < 0 iff the shape is kept (notes §6).

    U_perp spans the complement of span[p*, 1]; S is invariant, so this quotient block decides.
    """
    cache = {} if cache is None else cache
    if "KL" not in cache:
        cache["KL"], cache["basis"] = row_matrices(design)
        ref = np.asarray(design["reference"], dtype=float)
        pbar = np.hstack([ref, np.ones((ref.shape[0], 1))])
        q, _ = np.linalg.qr(pbar, mode="complete")
        cache["U"] = q[:, pbar.shape[1]:]
    m = len(field.t)
    A = -h * cache["KL"]
    for a in range(m):
        A = A + field.t[a] * cache["basis"][f"t{a + 1}"]
        for b in range(m):
            A = A + field.T[a][b] * cache["basis"][f"E{a + 1}{b + 1}"]
    U = cache["U"]
    return float(np.linalg.eigvals(U.T @ A @ U).real.max())


class ModeBook:
    """Resolves mode names and parameters against one design document (docs/design-json.md).

    With `h` (the gain the agents fly), `resolve` also refuses fields whose off-shape dynamics
    would not be stable at that h: such a mode would tear the formation apart.
    """

    def __init__(self, design: Mapping[str, Any], kappa: float = 1.0,
                 h: float | None = None) -> None:
        self.design = design
        self.flown_h = h
        self._cache: dict = {}
        self.m = int(design["dimension"])
        self.n = int(design["n"])
        ref = np.asarray(design["reference"], dtype=float)
        self.centred = ref - ref.mean(axis=0)
        self.file_modes: dict[str, Mapping[str, Any]] = dict(design.get("modes", {}))
        self.kappa = float(kappa)
        self.per_mode_gain: Mapping[str, Any] = design.get("gain", {}).get("per_mode", {})
        self.h = float(design.get("gain", {}).get("h", 1.0))

    def predicted_velocities(self, field: Field, P: np.ndarray) -> np.ndarray:
        """Lmu(T, t) P: what the field commands at positions P (n x m) once on the shape."""
        if "KL" not in self._cache:
            off_shape_abscissa(self.design, 1.0, field, self._cache)
        L = sum(field.t[a] * self._cache["basis"][f"t{a + 1}"] for a in range(self.m))
        for a in range(self.m):
            for b in range(self.m):
                L = L + field.T[a][b] * self._cache["basis"][f"E{a + 1}{b + 1}"]
        return np.asarray(L) @ np.asarray(P, dtype=float)

    def names(self) -> list[str]:
        from swarmctl.formation.motion import PRESETS, motion_names

        out = [FORM, *self.file_modes]
        out += [p for p in PRESETS if p not in out]
        out += [n for n in motion_names(self.m) if n not in out]
        return out

    def resolve(self, name: str, params: Mapping[str, float] | None = None,
                kappa: float | None = None) -> Field:
        """The field kappa * (T, t) for `name` with `params`; ModeError if unknown or invalid."""
        from swarmctl.formation import FormationError
        from swarmctl.formation.motion import PRESETS, AffineField, motion, preset_field

        params = dict(params or {})
        scale = self.kappa if kappa is None else float(kappa)
        if "kappa" in params:
            scale = float(params.pop("kappa"))
        if not math.isfinite(scale):
            raise ModeError(f"mode {name!r}: kappa must be a finite number, got {scale!r}")
        for key, value in params.items():
            if not math.isfinite(float(value)):
                raise ModeError(f"mode {name!r}: parameter {key}={value!r} is not finite")
        try:
            if name == FORM:
                if params:
                    raise ModeError(f"mode 'form' takes no parameters (got {', '.join(params)})")
                f = AffineField.zero(self.m)
            elif name in self.file_modes and not params:
                spec = self.file_modes[name]
                f = AffineField(np.asarray(spec["T"], float), np.asarray(spec["t"], float))
            elif name in self.file_modes or name in PRESETS:
                spec = self.file_modes.get(name, {})
                preset = spec.get("preset", name)
                if preset not in PRESETS:
                    raise ModeError(
                        f"mode {name!r} of the formation file is fixed and takes no parameters "
                        f"(got {', '.join(params)}); use kappa=... to scale it")
                merged = {**dict(spec.get("params", {})), **params}
                if "agent" in merged:
                    agent = merged["agent"]
                    if float(agent) != int(agent):
                        raise ModeError(f"mode {name!r}: agent={agent} must be a whole agent id")
                    merged["agent"] = int(agent)
                f = preset_field(preset, self.centred, **merged)
            elif name in _motion_names(self.m):
                rate = float(params.pop("rate", 1.0))
                if params:
                    raise ModeError(f"motion {name!r} takes only `rate` and `kappa` "
                                    f"(got {', '.join(params)})")
                f = motion(name, self.m).scaled(rate)
            else:
                raise ModeError(
                    f"unknown mode {name!r}; known modes: {', '.join(self.names())}")
        except FormationError as exc:
            raise ModeError(f"mode {name!r}: {exc}") from None
        except (TypeError, ValueError) as exc:
            raise ModeError(f"mode {name!r}: bad parameter: {exc}") from None
        T = scale * np.asarray(f.T, dtype=float)
        t = scale * np.asarray(f.t, dtype=float)
        out = Field(name, tuple(tuple(float(v) for v in row) for row in T),
                    tuple(float(v) for v in t))
        if self.flown_h is not None and "agents" in self.design and name != FORM:
            a = off_shape_abscissa(self.design, self.flown_h, out, self._cache)
            if a >= -1e-9:
                raise ModeError(
                    f"mode {name!r} with {_fmt(params, scale)} is unstable at the swarm's "
                    f"h = {self.flown_h:g} (off-shape abscissa {a:+.3g} >= 0): the formation "
                    "would lose its shape; lower its rate/omega/kappa or raise control.h")
        return out


def _fmt(params: Mapping[str, float], kappa: float) -> str:
    items = [f"{k}={v:g}" for k, v in params.items()] + [f"kappa={kappa:g}"]
    return ", ".join(items)


def _motion_names(m: int) -> list[str]:
    from swarmctl.formation.motion import motion_names

    return motion_names(m)


def parse_params(items: list[str]) -> dict[str, float]:
    """`swarmctl mode NAME key=value ...` -> {key: float}; ModeError names the bad item."""
    out: dict[str, float] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ModeError(f"parameter {item!r} is not key=value (e.g. omega=0.3 agent=2)")
        try:
            out[key] = float(value)
        except ValueError:
            raise ModeError(f"parameter {key}={value!r} is not a number") from None
        if not math.isfinite(out[key]):
            raise ModeError(f"parameter {key}={value!r} is not finite")
    return out
