"""Distance of a configuration to the shape set S = {(I ⊗ A) p* + 1 ⊗ b}, and its size.

p_i ≈ A p_i* + b is a linear least-squares fit in (A, b); the residual is exactly the component of
p orthogonal to S, so `shape_error` is zero on S and scale-free (divided by the fitted size).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarmctl.formation import FormationError


def formation_size(P: np.ndarray) -> np.ndarray:
    """RMS distance of the agents from their centroid, sqrt(1/n sum_i |p_i - p_bar|^2) [m];
    P is (n, m), or (T, n, m) for one size per sample."""
    P = np.asarray(P, dtype=float)
    centred = P - P.mean(axis=-2, keepdims=True)
    return np.sqrt((centred**2).sum(axis=-1).mean(axis=-1))


def affine_fit(reference: np.ndarray, positions: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least squares p_i ≈ A p_i* + b. Returns (A (m x m), b (m,), residual (n, m))."""
    ref = np.asarray(reference, dtype=float)
    pos = np.asarray(positions, dtype=float)
    if ref.shape != pos.shape:
        raise ValueError(f"reference {ref.shape} and positions {pos.shape} differ in shape")
    pbar = np.hstack([ref, np.ones((ref.shape[0], 1))])
    coef, *_ = np.linalg.lstsq(pbar, pos, rcond=None)  # (m+1) x m: [A^T; b^T]
    A = coef[:-1].T
    b = coef[-1]
    return A, b, pos - pbar @ coef


def shape_error(reference: np.ndarray, positions: np.ndarray) -> float:
    """||residual||_F / (RMS size of the fitted image), or of positions if the fit degenerates.

    0 on S; invariant to translating, rotating or scaling `positions` together.
    """
    _, _, res = affine_fit(reference, positions)
    pos = np.asarray(positions, dtype=float)
    fitted = pos - res
    size = np.sqrt(((fitted - fitted.mean(axis=0)) ** 2).sum())
    if size < 1e-12:
        size = np.sqrt(((pos - pos.mean(axis=0)) ** 2).sum())
    if size < 1e-300:
        return 0.0
    return float(np.linalg.norm(res) / size)


@dataclass(frozen=True, eq=False)
class AffineImage:
    """The affine image P ≈ p*_c A^T + 1 b^T of the centred reference p*_c that fits positions P.

    A (m x m) and b (m,): b is the image of the reference's centroid (the centroid of the fit).
    scales: the principal scales, the singular values of A in decreasing order (how much the
    image stretches p* along its principal axes). degenerate: the smallest scale is below the
    threshold: the image is (nearly) flat in some direction, and every affine motion keeps it
    so (ȦA = A T cannot raise the rank of A).
    """

    A: np.ndarray
    b: np.ndarray
    residual: np.ndarray  # (n, m): P minus the fitted image
    scales: np.ndarray
    threshold: float
    degenerate: bool

    @property
    def min_scale(self) -> float:
        return float(self.scales[-1])

    @property
    def orientation_sign(self) -> int:
        """+1 if A keeps the reference's handedness, -1 if it mirrors it, 0 if singular."""
        return int(np.sign(np.linalg.det(self.A))) if not self.degenerate else 0


def affine_image(reference: np.ndarray, positions: np.ndarray,
                 min_scale: float | None = None) -> AffineImage:
    """Least-squares affine map of the centred reference onto `positions` and its degeneracy.

    min (A, b) sum_i |p_i - A (p_i* - c*) - b|^2, c* the reference centroid. degenerate when the
    smallest singular value of A is below `min_scale` (absolute, in units of the reference:
    1 = as stretched as p* itself); by default below 1e-6 x the largest (numerically flat).
    """
    ref = np.asarray(reference, dtype=float)
    pos = np.asarray(positions, dtype=float)
    if ref.ndim != 2 or ref.shape != pos.shape:
        raise FormationError(f"reference {ref.shape} and positions {pos.shape} must both be "
                             "(n, m) with the same n and m: one position per agent")
    if not np.all(np.isfinite(pos)):
        raise FormationError("positions contain NaN or infinity; fit only agents with a position")
    n, m = ref.shape
    centred = ref - ref.mean(axis=0)
    if n < m + 1 or np.linalg.matrix_rank(centred) < m:
        raise FormationError(f"the reference does not span {m}D (affine rank < {m}); no affine "
                             "map is determined by it")
    b = pos.mean(axis=0)
    At, *_ = np.linalg.lstsq(centred, pos - b, rcond=None)  # centred @ A^T ≈ P - 1 b^T
    A = At.T
    residual = pos - b - centred @ At
    scales = np.linalg.svd(A, compute_uv=False)
    if min_scale is None:
        threshold = 1e-6 * float(scales[0])
    else:
        if not (math.isfinite(min_scale) and min_scale >= 0):
            raise FormationError(f"min_scale must be a number >= 0, got {min_scale!r}")
        threshold = float(min_scale)
    return AffineImage(A, b, residual, scales, threshold,
                       bool(scales[-1] < threshold or scales[-1] == 0.0))
