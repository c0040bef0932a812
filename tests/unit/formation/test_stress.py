"""Stress design: equilibrium, kernel = S, spectrum, and agreement with a plain SDP."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmctl.formation.framework import Framework
from swarmctl.formation.lmi import solve_conditioning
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
    t1, c1 = sdp_lambda_min(fw)
    w1 = fw.stress_basis @ c1
    ev1 = np.linalg.eigvalsh(fw.reduced(w1))
    sd = design_stress(fw)
    assert sd.ratio >= ev1[0] / ev1[-1] * (1 - 2e-3)  # our solver stops at 1e-3 relative gap
    # and the plain SDP optimum is at least the designed stress's lambda_min (it maximises it)
    assert t1 >= sd.margin - 1e-6


def _cvxpy_conditioning(fw: Framework) -> float:
    """max s : s I <= A(c) <= I, by cvxpy + Clarabel on the stacked reduced basis."""
    cp = pytest.importorskip("cvxpy")
    A = fw.reduced_basis
    c, s = cp.Variable(A.shape[0]), cp.Variable()
    M = sum(c[k] * A[k] for k in range(A.shape[0]))
    M = (M + M.T) / 2
    eye = np.eye(A.shape[1])
    prob = cp.Problem(cp.Maximize(s), [M - s * eye >> 0, eye - M >> 0])
    prob.solve(solver=cp.CLARABEL)
    return float(prob.value)


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 10_000), st.integers(6, 12), st.sampled_from([2, 3]),
       st.floats(0.3, 1.0))
def test_interior_point_matches_cvxpy_and_certifies_its_bound(seed, n, m, density) -> None:
    """Universally rigid or not (random sparse graphs give both), our primal-dual solver finds
    the optimum of max s: s I <= A(w) <= I that cvxpy + Clarabel finds, and its weights are a
    certificate: s I <= A(w) <= I holds for the returned w."""
    rng = np.random.default_rng(seed)
    pts = random_points(seed, n, m)
    edges = [(i, j) for i in range(n) for j in range(i + 1, n) if rng.random() < density]
    fw = Framework(pts, edges)
    if fw.stress_basis.shape[1] == 0:
        return
    res = solve_conditioning(fw)
    ref = _cvxpy_conditioning(fw)
    ev = np.linalg.eigvalsh(fw.reduced(res.weights))
    assert ev[-1] <= 1 + 1e-9 and ev[0] >= res.lower - 1e-9
    if res.status == "optimal":
        assert res.lower == pytest.approx(ref, rel=2e-3)
        assert res.lower <= ref + 1e-7  # never above the optimum: the dual point is exact
    else:
        assert ref < 1e-5  # no positive definite stress
        assert res.upper <= 1e-7


def test_interior_point_needs_few_iterations() -> None:
    """The primal-dual method's reason to exist: tens of iterations, not hundreds."""
    from swarmctl.bench.design import generated_framework

    fw = Framework(*generated_framework(60, 2))
    res = solve_conditioning(fw)
    assert res.status == "optimal" and res.iterations <= 30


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


def test_numerical_trouble_falls_back_to_cvxpy_with_the_same_answer(monkeypatch) -> None:
    """If our interior-point method gives up, the same SDP goes to cvxpy + Clarabel: same route,
    same optimum, weights still a certificate."""
    import swarmctl.formation.lmi as lmi

    fw = random_framework(7, 9, 2)
    ours = lmi.conditioning_sdp(fw)

    def trouble(*_a, **_k):
        raise FloatingPointError("forced")

    monkeypatch.setattr(lmi, "solve_conditioning", trouble)
    fallback = lmi.conditioning_sdp(fw)
    assert fallback.status == ours.status == "optimal"
    assert fallback.lower == pytest.approx(ours.lower, rel=2e-3)
    ev = np.linalg.eigvalsh(fw.reduced(fallback.weights))
    assert ev[0] / ev[-1] == pytest.approx(fallback.lower, rel=1e-6)
