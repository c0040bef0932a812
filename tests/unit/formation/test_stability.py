"""Exact critical gain, Theorem 1 bound, control period, and closed-loop convergence."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmctl.formation.design import design_formation
from swarmctl.formation.shape import shape_error
from swarmctl.formation.stability import abscissa, off_shape_blocks
from tests.unit.formation.gen import cage3d, complete_edges, config_of, random_points, zhao8

cases = st.tuples(st.integers(0, 10_000), st.integers(5, 9), st.sampled_from([2, 3]))


def _converges(design, name: str, seed: int = 0) -> None:
    """From a random start: shape error -> 0 and dp/dt -> Lmu p (Theorem 1's conclusion)."""
    f = design.fields[name]
    A = design.closed_loop(f)
    st_ = design.per_mode[name]
    T = 12.0 / -st_.off_shape_abscissa  # 12 time constants of the slowest off-shape mode
    P0 = design.reference + np.random.default_rng(seed).standard_normal(design.reference.shape)
    P = scipy.linalg.expm(A * T) @ P0
    e0 = shape_error(design.reference, P0)
    assert shape_error(design.reference, P) < 1e-4 * max(e0, 1e-3)
    v, v_on = A @ P, design.lmu(f) @ P
    scale = max(np.linalg.norm(v_on), 1e-9 * np.linalg.norm(P))
    assert np.linalg.norm(v - v_on) <= 1e-3 * scale + 1e-9 * np.linalg.norm(P)


@settings(max_examples=10, deadline=None)
@given(cases)
def test_recommended_h_converges_to_S_with_the_designed_motion(case) -> None:
    seed, n, m = case
    cfg = config_of(random_points(seed, n, m), complete_edges(n))
    d = design_formation(cfg)
    for name in d.fields:
        st_ = d.per_mode[name]
        assert d.h >= 2 * st_.h_critical
        assert st_.off_shape_abscissa < 0
        _converges(d, name, seed)


@settings(max_examples=10, deadline=None)
@given(cases)
def test_h_critical_is_exact_and_below_theorem_bound(case) -> None:
    seed, n, m = case
    cfg = config_of(random_points(seed, n, m), complete_edges(n))
    d = design_formation(cfg)
    for name, f in d.fields.items():
        Ak, M = off_shape_blocks(d.framework.u_perp, d.KL, d.lmu(f))
        hc = d.per_mode[name].h_critical
        assert hc <= d.per_mode[name].theorem_bound * (1 + 1e-9) + 1e-12
        assert abscissa(Ak, M, hc * 1.001 + 1e-12) < 0
        if hc > 0:
            assert abscissa(Ak, M, hc * 0.999) > 0


def test_max_period_is_the_zoh_stability_limit() -> None:
    d = zhao8()
    U = d.framework.u_perp
    for name, f in d.fields.items():
        dt = d.per_mode[name].max_period
        A_off = U.T @ d.closed_loop(f) @ U
        rho = lambda h, A=A_off: np.abs(np.linalg.eigvals(np.eye(len(A)) + h * A)).max()
        assert rho(dt * 0.99) < 1 < rho(dt * 1.01), name
    assert d.control_period_max == pytest.approx(min(s.max_period for s in d.per_mode.values()))


def test_on_shape_motion_and_fixed_points() -> None:
    d = zhao8()
    cov = d.per_mode["coverage"]
    assert np.allclose(cov.fixed_point, [-0.5, 0.5])
    assert np.allclose(sorted(cov.on_shape_eigenvalues.real), [0, 0.05, 0.05])
    assert d.per_mode["travel"].fixed_point is None
    esc = d.per_mode["escort"]
    assert np.allclose(esc.fixed_point, d.config.reference[3])  # orbits agent 4


def test_3d_rotations_about_every_axis_converge() -> None:
    d = cage3d()
    assert d.route == "psd"
    for name in ("yaw", "pitch", "roll", "tumble"):
        _converges(d, name)
