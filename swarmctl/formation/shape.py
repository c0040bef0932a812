"""Distance of a configuration to the shape set S = {(I ⊗ A) p* + 1 ⊗ b}, and its size.

p_i ≈ A p_i* + b is a linear least-squares fit in (A, b); the residual is exactly the component of
p orthogonal to S, so `shape_error` is zero on S and scale-free (divided by the fitted size).
"""

from __future__ import annotations

import numpy as np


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
