"""Affine fit and shape error: 0 exactly on S, scale-free, positive off S."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmctl.formation.shape import affine_fit, shape_error
from tests.unit.formation.gen import random_points


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.integers(4, 12), st.sampled_from([2, 3]))
def test_zero_on_S_and_invariant(seed, n, m) -> None:
    rng = np.random.default_rng(seed)
    ref = random_points(seed, n, m)
    A = rng.standard_normal((m, m)) + 2 * np.eye(m)
    b = rng.standard_normal(m)
    P = ref @ A.T + b
    A_fit, b_fit, res = affine_fit(ref, P)
    assert np.allclose(A_fit, A) and np.allclose(b_fit, b) and np.abs(res).max() < 1e-9
    assert shape_error(ref, P) < 1e-9
    Q = P + 0.1 * rng.standard_normal(P.shape)
    e = shape_error(ref, Q)
    assert e > 0
    R = np.linalg.qr(rng.standard_normal((m, m)))[0]
    assert np.isclose(shape_error(ref, 3.0 * Q @ R.T + 5.0), e)
