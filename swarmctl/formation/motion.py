"""Affine velocity fields, the complete motion basis, the paper's named motions, presets, and the
design of the motion parameters mu (paper §III-B, corrected by paper-notes §3-§5).

A collective motion is a velocity field v(p) = T p + t in the body frame O_b of the centred p*.
Its coordinates on the complete basis {t_a, E_ab} are exactly t_a and T_ab (E_ab: a single 1 at
row a, column b), so the m + m^2 basis fields span every motion that keeps p in S.

mu design (notes §3): for each agent i solve sum_j mu_ij z_ij* = v_i*, z_ij* = p_i* - p_j*, by
minimum-norm least squares, and check the residual (exact only when agent i has m independent
z_ij*). Lmu has (Lmu)_ii = sum_j mu_ij, (Lmu)_ij = -mu_ij, so (Lmu P*)_i = v_i*.
Lemma 1: Lmu (P* A^T + 1 b^T) = (P* T^T + 1 t^T) A^T, i.e. motions of an affine image of p* are the
affine image of the designed motions.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

from swarmctl.formation.errors import FormationError
from swarmctl.formation.framework import TOL, Framework
from swarmctl.formation.row import basis_names


@dataclass(frozen=True, eq=False)
class AffineField:
    """v = T p + t in the body frame of the centred reference shape: the one type of a mode's
    field everywhere (formation files, the design document, the ground station). Immutable (its
    arrays are read-only copies) and compared by value."""

    T: np.ndarray
    t: np.ndarray

    def __post_init__(self) -> None:
        T = np.array(self.T, dtype=float)
        t = np.array(self.t, dtype=float).reshape(-1)
        if T.shape != (t.size, t.size):
            raise FormationError(f"a velocity field needs T (m x m) and t (m), got {T.shape}, "
                                 f"{t.shape}")
        T.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "T", T)
        object.__setattr__(self, "t", t)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, AffineField):
            return NotImplemented
        return bool(np.array_equal(self.T, other.T) and np.array_equal(self.t, other.t))

    def __hash__(self) -> int:
        return hash((tuple(self.T.ravel().tolist()), tuple(self.t.tolist())))

    @property
    def m(self) -> int:
        return self.t.size

    def velocity(self, p: np.ndarray) -> np.ndarray:
        """Velocities (n, m) of body-frame positions p (n, m)."""
        return p @ self.T.T + self.t

    def __add__(self, other: AffineField) -> AffineField:
        return AffineField(self.T + other.T, self.t + other.t)

    def scaled(self, k: float) -> AffineField:
        return AffineField(k * self.T, k * self.t)

    @property
    def coordinates(self) -> np.ndarray:
        """Coordinates on basis_names(m): (t_1..t_m, T_11, T_12, ..., T_mm)."""
        return np.concatenate([self.t, self.T.reshape(-1)])

    @staticmethod
    def zero(m: int) -> AffineField:
        return AffineField(np.zeros((m, m)), np.zeros(m))

    def to_json(self) -> dict:
        return {"T": self.T.tolist(), "t": self.t.tolist()}


def basis_field(name: str, m: int) -> AffineField:
    names = basis_names(m)
    if name not in names:
        raise FormationError(f"unknown basis motion {name!r}; use one of {', '.join(names)}")
    coords = np.zeros(m + m * m)
    coords[names.index(name)] = 1.0
    return AffineField(coords[m:].reshape(m, m), coords[:m])


def _E(m: int, a: int, b: int) -> np.ndarray:
    T = np.zeros((m, m))
    T[a, b] = 1.0
    return T


def rotation_tensor(omega: np.ndarray | float, m: int) -> np.ndarray:
    """Angular velocity tensor W: 2D [[0, -w], [w, 0]]; 3D W x = omega x x."""
    if m == 2:
        w = float(np.asarray(omega).reshape(-1)[0]) if np.ndim(omega) else float(omega)
        return np.array([[0.0, -w], [w, 0.0]])
    wx, wy, wz = (np.asarray(omega, dtype=float).reshape(3) if np.ndim(omega)
                  else (0.0, 0.0, float(omega)))
    return np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])


@cache
def _named(m: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    z, I = np.zeros(m), np.eye(m)
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for a in range(m):
        out[f"t{a + 1}"] = (np.zeros((m, m)), I[a])
    if m == 2:
        out["r"] = (rotation_tensor(1.0, 2), z)
        out["s"] = (I.copy(), z)
        out["s1"] = (_E(2, 0, 1), z)  # shear parallel to x: v_x = y (paper Fig. aff4)
        out["s2"] = (_E(2, 1, 0), z)  # shear parallel to y: v_y = x
        out["stretch"] = (np.diag([1.0, -1.0]), z)  # the motion the paper's list misses
    else:
        for k, ax in enumerate("xyz"):
            out[f"r{ax}"] = (rotation_tensor(I[k], 3), z)
        out["s"] = (I.copy(), z)
        axes = "xyz"
        for a in range(3):
            for b in range(3):
                if a != b:  # s_ab: velocity along axis a proportional to coordinate b
                    out[f"s{axes[a]}{axes[b]}"] = (_E(3, a, b), z)
        out["stretch1"] = (np.diag([1.0, -1.0, 0.0]), z)
        out["stretch2"] = (np.diag([0.0, 1.0, -1.0]), z)
    return out


def named_motions(m: int) -> dict[str, AffineField]:
    """The paper's named motions (unit rates) plus the complete basis names E_ab.

    2D: t1 t2 r s s1 s2 stretch; 3D: t1 t2 t3 rx ry rz s sxy sxz syx syz szx szy stretch1
    stretch2. r = s2 - s1, so {t, r, s, s1, s2} is not a basis (notes §4); with `stretch` it is.
    """
    if m not in (2, 3):
        raise FormationError(f"dimension must be 2 or 3, got {m}")
    return {k: AffineField(T.copy(), t.copy()) for k, (T, t) in _named(m).items()}


def motion_names(m: int) -> list[str]:
    """Every name accepted in a mode's `kappa`: named motions then basis names."""
    return list(_named(m)) + [b for b in basis_names(m) if b not in _named(m)]


def motion(name: str, m: int) -> AffineField:
    named = _named(m)
    if name in named:
        T, t = named[name]
        return AffineField(T.copy(), t.copy())
    if name in basis_names(m):
        return basis_field(name, m)
    raise FormationError(f"unknown motion {name!r} in {m}D; use one of "
                         f"{', '.join(motion_names(m))}")


def field_from_kappa(kappa: dict[str, float], m: int) -> AffineField:
    """T = sum_c kappa_c T_c, t = sum_c kappa_c t_c over named or basis motions."""
    out = AffineField.zero(m)
    for name, k in kappa.items():
        out = out + motion(name, m).scaled(float(k))
    return out


PRESETS: dict[str, tuple[str, ...]] = {
    # preset -> parameters it accepts (all optional except escort's agent)
    "consensus": ("rate",),
    "escort": ("agent", "omega", "axis"),
    "coverage": ("rate", "direction"),
    "shear": ("rate",),
    "travel": ("direction", "speed"),
    "hold": (),
}


def preset_field(name: str, reference_centred: np.ndarray, **params) -> AffineField:
    """Presets of paper-notes §5, fields in the body frame of the centred reference.

    consensus(rate=1): kappa_s = kappa_r = -rate (spiral rendezvous; 3D rotates about z).
    escort(agent=k, omega=1[, axis]): rotation about p_k*: T = omega W, t = -omega W p_k*.
    coverage(rate=1, direction=e1): kappa_s = kappa_r = kappa_t = rate (expanding spiral).
    shear(rate=1): kappa_s1 (2D) or kappa_sxy (3D).
    travel(direction=e1, speed=1): t = speed * direction / |direction|, T = 0.
    hold: the zero field.
    """
    p = np.asarray(reference_centred, dtype=float)
    m = p.shape[1]
    if name not in PRESETS:
        raise FormationError(f"unknown preset {name!r}; use one of {', '.join(PRESETS)}")
    unknown = set(params) - set(PRESETS[name])
    if unknown:
        raise FormationError(f"preset {name!r} takes no parameter {sorted(unknown)[0]!r}; "
                             f"it accepts: {', '.join(PRESETS[name]) or 'none'}")
    I = np.eye(m)
    W = rotation_tensor(1.0, m)  # 2D rotation; 3D: about z
    if name == "hold":
        return AffineField.zero(m)
    if name == "consensus":
        rate = float(params.get("rate", 1.0))
        return AffineField(-rate * (I + W), np.zeros(m))
    if name == "coverage":
        rate = float(params.get("rate", 1.0))
        d = _unit(params.get("direction", I[0]), m, "coverage.direction")
        return AffineField(rate * (I + W), rate * d)
    if name == "shear":
        rate = float(params.get("rate", 1.0))
        return AffineField(rate * _E(m, 0, 1), np.zeros(m))
    if name == "travel":
        d = _unit(params.get("direction", I[0]), m, "travel.direction")
        return AffineField(np.zeros((m, m)), float(params.get("speed", 1.0)) * d)
    # escort
    if "agent" not in params:
        raise FormationError("preset 'escort' needs `agent` (the 1-based agent to orbit)")
    k = int(params["agent"])
    if not 1 <= k <= p.shape[0]:
        raise FormationError(f"escort agent {k} is not an agent 1..{p.shape[0]}")
    omega = params.get("omega", 1.0)
    if m == 3:
        axis = params.get("axis")
        if np.ndim(omega):  # a 3-vector of angular speeds
            Wk = rotation_tensor(np.asarray(omega, dtype=float), 3)
        else:
            a = _unit(axis if axis is not None else I[2], 3, "escort.axis")
            Wk = rotation_tensor(float(omega) * a, 3)
    else:
        Wk = rotation_tensor(float(omega), 2)
    return AffineField(Wk, -Wk @ p[k - 1])


def _unit(v, m: int, what: str) -> np.ndarray:
    d = np.asarray(v, dtype=float).reshape(-1)
    if d.size != m or not np.all(np.isfinite(d)) or np.linalg.norm(d) < TOL:
        raise FormationError(f"{what} must be a non-zero {m}-vector, got {v!r}")
    return d / np.linalg.norm(d)


@dataclass(frozen=True, eq=False)
class MuDesign:
    """Per-basis-motion parameters: mu[b][e_dir] over directed edges, and residuals.

    `directed` lists (i, j) pairs (both orientations of every edge); `values` has shape
    (m + m^2, 2|E|) in basis_names order; `residual` (n,) is the max over basis motions of
    |sum_j mu_ij z_ij* - v_i*|.
    """

    directed: tuple[tuple[int, int], ...]
    values: np.ndarray
    residual: np.ndarray
    basis_lmu: np.ndarray  # (m + m^2, n, n)

    def lmu(self, field: AffineField) -> np.ndarray:
        return np.tensordot(field.coordinates, self.basis_lmu, axes=1)


def design_basis_mu(framework: Framework) -> MuDesign:
    """Minimum-norm mu for every basis motion at once (one pseudo-inverse per agent)."""
    n, m, p = framework.n, framework.m, framework.centred
    names = basis_names(m)
    nb_count = sum(len(nb) for nb in framework.neighbours)
    values = np.zeros((len(names), nb_count))
    basis_lmu = np.zeros((len(names), n, n))
    residual = np.zeros(n)
    directed: list[tuple[int, int]] = []
    # basis velocities at agent i: columns t_a -> e_a, E_ab -> e_a p_ib
    for i in range(n):
        nb = list(framework.neighbours[i])
        base = len(directed)
        directed.extend((i, j) for j in nb)
        if not nb:
            residual[i] = np.inf
            continue
        Z = (p[i] - p[nb]).T  # m x deg
        V = np.zeros((m, len(names)))
        V[:, :m] = np.eye(m)
        for a in range(m):
            for b in range(m):
                V[a, m + a * m + b] = p[i, b]
        mu = np.linalg.pinv(Z, rcond=1e-10) @ V  # deg x basis
        residual[i] = float(np.abs(Z @ mu - V).max())
        values[:, base : base + len(nb)] = mu.T
        basis_lmu[:, i, nb] = -mu.T
        basis_lmu[:, i, i] = mu.sum(axis=0)
    return MuDesign(tuple(directed), values, residual, basis_lmu)


def design_mu(framework: Framework, field: AffineField) -> tuple[np.ndarray, np.ndarray]:
    """(Lmu, residual per agent) for one field: (Lmu)_ii = sum_j mu_ij, (Lmu)_ij = -mu_ij.

    The residual of agent i is |sum_j mu_ij z_ij* - v_i*| for this field.
    """
    mu = design_basis_mu(framework)
    L = mu.lmu(field)
    v = field.velocity(framework.centred)
    res = np.abs(L @ framework.centred - v).max(axis=1)
    return L, res
