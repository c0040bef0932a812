"""Stress design: equilibrium, kernel = S, spectrum, and agreement with a plain SDP."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmctl.formation.framework import Framework
from swarmctl.formation.stress import (
    design_stress,
    nonzero_spectrum,
    sdp_lambda_min,
)
from tests.unit.formation.gen import random_framework, random_points

frameworks = st.builds(random_framework, st.integers(0, 10_000), st.integers(5, 10),
                       st.sampled_from([2, 3])).filter(lambda f: f.n >= f.m + 2)


@settings(max_examples=12, deadline=None)
@given(frameworks)
def test_psd_stress_equilibrium_and_kernel_is_S(fw: Framework) -> None:
    sd = design_stress(fw)
    assert sd.route == "psd"
    L = fw.laplacian(sd.weights)
    n, m = fw.n, fw.m
    pbar = np.hstack([fw.reference, np.ones((n, 1))])
    # L P̄ = 0 (with the reference as written, not only centred)
    assert np.abs(L @ pbar).max() < 1e-9
    assert np.allclose(L, L.T)
    # ker(L ⊗ I_m) = S: exactly m^2 + m zero eigenvalues, the rest positive
    ev = np.linalg.eigvalsh(np.kron(L, np.eye(m)))
    tol = 1e-9 * ev.max()
    assert (np.abs(ev) < tol).sum() == m * m + m
    assert ev.min() > -tol
    assert sd.margin > 0 and abs(np.linalg.norm(sd.weights) - 1) < 1e-12
    # the reported margin is the smallest non-zero eigenvalue of L
    assert sd.margin == pytest.approx(ev[m * m + m], rel=1e-6)


@settings(max_examples=8, deadline=None)
@given(frameworks)
def test_best_conditioned_beats_plain_sdp_ratio(fw: Framework) -> None:
    t1, c1, _ = sdp_lambda_min(fw)
    w1 = fw.stress_basis @ c1
    ev1 = np.linalg.eigvalsh(fw.reduced(w1))
    sd = design_stress(fw)
    assert sd.ratio >= ev1[0] / ev1[-1] * (1 - 2e-3)  # stage 2 stops at 1e-3 relative gap
    # and the plain SDP optimum is at least the designed stress's lambda_min (it maximises it)
    assert t1 >= sd.margin - 1e-6


def test_barrier_method_matches_cvxpy_clarabel() -> None:
    cp = pytest.importorskip("cvxpy")
    pts = random_points(3, 9, 2)
    edges = [(i, j) for i in range(9) for j in range(i + 1, 9) if (i + 2 * j) % 4 != 0]
    fw = Framework(pts, edges)
    t1, _, _ = sdp_lambda_min(fw)
    A = fw.reduced_basis
    c = cp.Variable(A.shape[0])
    t = cp.Variable()
    M = sum(c[k] * A[k] for k in range(A.shape[0]))
    prob = cp.Problem(cp.Maximize(t), [(M + M.T) / 2 - t * np.eye(A.shape[1]) >> 0,
                                       cp.norm(c) <= 1])
    prob.solve(solver=cp.CLARABEL)
    assert t1 == pytest.approx(prob.value, rel=1e-4, abs=1e-6)


def test_gain_route_spectrum_is_positive_off_the_kernel() -> None:
    from tests.unit.formation.gen import paper8

    d = paper8()
    ev = np.linalg.eigvals(d.KL)
    order = np.argsort(np.abs(ev))
    zeros, rest = ev[order[:3]], ev[order[3:]]
    assert np.abs(zeros).max() < 1e-9
    assert rest.real.min() == pytest.approx(d.stress.margin, rel=1e-6)
    assert np.allclose(nonzero_spectrum(d.framework, d.weights, d.gains).real.min(),
                       d.stress.margin)
    assert (d.gains < 0).any()  # the K route needs negative gains here
    assert np.abs(d.KL @ d.framework.pbar).max() < 1e-12
