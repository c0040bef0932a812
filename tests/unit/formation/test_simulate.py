"""Offline closed loop: expm is exact, RK4/ZOH/delay/saturation behave as the theory says.

The loops are built here from first principles (no dependency on the design code): a complete
graph on a generic reference, a PSD stress L = U2 D U2^T with L [p* 1] = 0, and per-agent
minimum-norm motion parameters solving sum_j mu_ij (p_i* - p_j*) = T p_i* + t.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from swarmctl.formation.shape import formation_size
from swarmctl.formation.simulate import (
    SimulationError,
    Variant,
    closed_loop_matrix,
    euler_growth_factor,
    sample_times,
    simulate,
    simulate_exact,
)

W = np.array([[0.0, -1.0], [1.0, 0.0]])  # counter-clockwise rotation, 1 rad/s
SQUARE = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])


def stress(ref: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A PSD stress of the complete graph on ref with kernel exactly span[ref, 1]."""
    n, m = ref.shape
    U2 = scipy.linalg.null_space(np.hstack([ref, np.ones((n, 1))]).T)
    X = rng.normal(size=(n - m - 1, n - m - 1))
    return U2 @ (X @ X.T + np.eye(n - m - 1)) @ U2.T


def motion(ref: np.ndarray, T: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Lmu of the complete graph with Lmu (A p* + 1 b^T) = (A p*...) velocity field v = T p + t."""
    n, _ = ref.shape
    Lmu = np.zeros((n, n))
    for i in range(n):
        others = [j for j in range(n) if j != i]
        Z = (ref[i] - ref[others]).T  # m x deg
        mu = np.linalg.lstsq(Z, T @ ref[i] + t, rcond=None)[0]
        Lmu[i, i] = mu.sum()
        Lmu[i, others] = -mu
    return Lmu


def shape_error(ref: np.ndarray, P: np.ndarray) -> float:
    """Relative distance of P to S = {ref A^T + 1 b^T} (least-squares affine fit)."""
    Pbar = np.hstack([ref, np.ones((ref.shape[0], 1))])
    fit = Pbar @ np.linalg.lstsq(Pbar, P, rcond=None)[0]
    return float(np.linalg.norm(P - fit) / np.linalg.norm(P - P.mean(axis=0)))


def loop(ref, T, t, h=1.0, seed=0):
    ref = ref - ref.mean(axis=0)
    L = stress(ref, np.random.default_rng(seed))
    return ref, closed_loop_matrix(h, L, motion(ref, T, t))


def test_sample_times_and_bad_input():
    assert sample_times(10, dt=0.5).size == 21
    assert sample_times(10, samples=11)[1] == pytest.approx(1.0)
    for kwargs in ({"dt": -1}, {"samples": 1}, {"dt": 1, "samples": 3}, {"dt": 20}):
        with pytest.raises(SimulationError):
            sample_times(10, **kwargs)
    with pytest.raises(SimulationError, match="duration"):
        sample_times(0)
    with pytest.raises(SimulationError, match="saturate"):
        Variant(saturate=-1)
    with pytest.raises(SimulationError, match="delay"):
        Variant(delay=-0.1)
    ref, A = loop(SQUARE, -np.eye(2), np.zeros(2))
    with pytest.raises(SimulationError, match="4 agents|agents"):
        simulate(A, np.zeros((5, 2)), [0, 1])


def test_expm_satisfies_the_ode():
    ref, A = loop(np.random.default_rng(3).normal(size=(7, 2)), -np.eye(2) - W, np.zeros(2))
    P0 = np.random.default_rng(4).normal(size=ref.shape) * 3
    times = sample_times(5, dt=1e-4)
    tr = simulate_exact(A, P0, times)
    # dP/dt = A P: central differences of the positions against A P (error ~ dt^2 |P'''| / 6)
    fd = (tr.positions[2:] - tr.positions[:-2]) / (2e-4)
    AP = np.einsum("ij,tjm->tim", A, tr.positions[1:-1])
    assert np.max(np.abs(fd - AP)) < 1e-5 * np.max(np.abs(AP))
    assert np.allclose(tr.velocities, np.einsum("ij,tjm->tim", A, tr.positions))
    # and agrees with one independent expm at the end
    assert np.allclose(tr.final, scipy.linalg.expm(A * 5) @ P0, rtol=1e-9, atol=1e-10)
    # non-uniform sample times give the same points
    irregular = np.array([0.0, 0.3, 1.7, 5.0])
    tr2 = simulate_exact(A, P0, irregular)
    assert np.allclose(tr2.final, tr.final, rtol=1e-9, atol=1e-10)


@settings(max_examples=15, deadline=None)
@given(
    n=st.integers(4, 8),
    seed=st.integers(0, 10_000),
    T=st.lists(st.floats(-0.5, 0.5), min_size=4, max_size=4),
    t=st.lists(st.floats(-1, 1), min_size=2, max_size=2),
)
def test_rk4_agrees_with_expm_on_linear_loops(n, seed, T, t):
    rng = np.random.default_rng(seed)
    ref, A = loop(rng.normal(size=(n, 2)), np.array(T).reshape(2, 2), np.array(t), seed=seed)
    P0 = ref + rng.normal(size=ref.shape)
    times = sample_times(4, dt=0.25)
    exact = simulate_exact(A, P0, times)
    # a speed limit that is never reached forces the RK4 path on the same linear loop (an
    # ill-conditioned random shape can give an explosive loop that does reach it: hypothesis
    # found one at 2.6e15 m after 4 s; that is saturation, not integration error)
    assume(np.max(np.abs(exact.velocities)) < 1e9)
    rk4 = simulate(A, P0, times, Variant(saturate=1e12, step=0.01))
    assert rk4.method == "rk4"
    scale = 1 + np.max(np.abs(exact.positions))
    assert np.max(np.abs(rk4.positions - exact.positions)) < 1e-6 * scale
    assert np.max(np.abs(rk4.velocities - exact.velocities)) < 1e-5 * scale


def test_exact_keeps_s_and_follows_lmu():
    ref, A = loop(SQUARE * [2, 1], -0.1 * np.eye(2) + W, np.array([0.3, 0.0]))
    P0 = ref @ np.array([[1.5, 0.2], [-0.3, 0.8]]).T + [4.0, -2.0]  # an affine image: on S
    tr = simulate_exact(A, P0, sample_times(20, dt=0.1))
    assert max(shape_error(ref, P) for P in tr.positions) < 1e-9


def test_euler_grows_a_rotation_by_sqrt_1_plus_kappa_dt_squared_per_step():
    omega, dt, steps = 1.0, 0.05, 200
    ref, A = loop(SQUARE, omega * W, np.zeros(2))
    times = np.arange(steps + 1) * dt
    zoh = simulate(A, ref, times, Variant(period=dt))  # integrator + ZOH == forward Euler
    assert zoh.method == "zoh"
    growth = formation_size(zoh.final) / formation_size(ref)
    assert growth == pytest.approx(euler_growth_factor(omega, dt) ** steps, rel=1e-9)
    assert growth > 1.28  # 1.00125 ** 200
    exact = simulate_exact(A, ref, times)
    assert formation_size(exact.final) == pytest.approx(formation_size(ref), rel=1e-9)
    assert euler_growth_factor(1.0, 0.01) ** 35_000 == pytest.approx(5.75, rel=0.01)  # notes §7


def _critical_period(A: np.ndarray) -> float:
    """Largest dt with every non-zero eigenvalue of I + dt A inside the unit circle."""
    lam = np.linalg.eigvals(A)
    lam = lam[np.abs(lam) > 1e-8]
    assert np.all(lam.real < 0)
    return float(np.min(-2 * lam.real / np.abs(lam) ** 2))


def test_zoh_converges_below_and_diverges_above_the_critical_period():
    ref, A = loop(
        np.random.default_rng(5).normal(size=(6, 2)),
        -0.5 * np.eye(2) - 0.5 * W,
        np.zeros(2),
        h=2.0,
        seed=5,
    )
    dt_star = _critical_period(A)
    P0 = ref * 2 + np.random.default_rng(6).normal(size=ref.shape)
    size0 = formation_size(P0)
    ticks = 1500
    below = simulate(A, P0, np.arange(ticks + 1) * 0.95 * dt_star, Variant(period=0.95 * dt_star))
    above = simulate(A, P0, np.arange(ticks + 1) * 1.05 * dt_star, Variant(period=1.05 * dt_star))
    assert formation_size(below.final) < 1e-2 * size0
    assert formation_size(above.final) > 1e3 * size0
    # between ticks the held command moves the agents in straight lines
    mid = simulate(A, P0, [0.0, 0.5 * dt_star, dt_star], Variant(period=dt_star))
    assert np.allclose(mid.positions[1], 0.5 * (mid.positions[0] + mid.positions[2]))


def test_saturation_clips_speeds_and_breaks_the_invariance_of_s():
    ref, A = loop(np.random.default_rng(2).normal(size=(6, 2)), -0.2 * np.eye(2) + W, np.zeros(2))
    P0 = ref * 4  # on S, far out: the outer agents want to move fastest
    times = sample_times(10, dt=0.05)
    free = simulate_exact(A, P0, times)
    vmax = 0.5 * free.speeds()[0].max()
    sat = simulate(A, P0, times, Variant(saturate=vmax))
    assert sat.speeds().max() <= vmax * (1 + 1e-6)
    assert free.speeds().max() > 1.5 * vmax
    assert max(shape_error(ref, P) for P in free.positions) < 1e-9
    assert max(shape_error(ref, P) for P in sat.positions) > 1e-3
    # a uniform (swarm-level) kappa scaling instead keeps the formation on S
    slow = simulate_exact(
        closed_loop_matrix(
            1.0,
            stress(ref, np.random.default_rng(0)),
            motion(ref, -0.2 * np.eye(2) + W, np.zeros(2)),
            scale=0.5,
        ),
        P0,
        times,
    )
    assert max(shape_error(ref, P) for P in slow.positions) < 1e-9


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), frac=st.floats(0.05, 0.9), period=st.floats(0.01, 0.2))
def test_saturated_zoh_is_the_exact_clipped_euler_map(seed, frac, period):
    rng = np.random.default_rng(seed)
    ref, A = loop(rng.normal(size=(5, 2)), -0.3 * np.eye(2) + W, np.zeros(2), seed=seed)
    P0 = ref * 3 + rng.normal(size=ref.shape)
    vmax = frac * np.linalg.norm(A @ P0, axis=1).max()
    ticks = 40
    tr = simulate(A, P0, np.arange(ticks + 1) * period, Variant(saturate=vmax, period=period))
    P = P0.copy()
    for _ in range(ticks):  # P_{k+1} = P_k + dt sat(A P_k), by hand
        U = A @ P
        speed = np.linalg.norm(U, axis=1, keepdims=True)
        P = P + period * U * np.minimum(1.0, vmax / np.maximum(speed, 1e-300))
    assert np.allclose(tr.final, P, rtol=1e-10, atol=1e-10)
    assert tr.speeds().max() <= vmax * (1 + 1e-9)


def test_delay_zero_equals_exact_and_small_delay_is_close():
    ref, A = loop(np.random.default_rng(8).normal(size=(5, 2)), -np.eye(2) - W, np.zeros(2))
    P0 = ref + np.random.default_rng(9).normal(size=ref.shape)
    times = sample_times(6, dt=0.1)
    exact = simulate_exact(A, P0, times)
    assert simulate(A, P0, times, Variant(delay=0.0)).method == "expm"
    rk4 = simulate(A, P0, times, Variant(delay=0.0, saturate=1e12, step=0.005))
    assert np.max(np.abs(rk4.positions - exact.positions)) < 1e-7
    small = simulate(A, P0, times, Variant(delay=0.01, step=0.01))
    gap = np.max(np.abs(small.positions - exact.positions))
    assert 1e-5 < gap < 0.05  # O(tau): a real, small, difference


def test_delay_matches_the_method_of_steps_solution():
    # x' = -a x(t - tau), x(s) = 1 for s <= 0: x = 1 - a t on [0, tau],
    # x = 1 - a t + a^2 (t - tau)^2 / 2 on [tau, 2 tau]
    a, tau = 0.7, 0.5
    A = np.array([[-a]])
    times = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    tr = simulate(A, np.array([[1.0]]), times, Variant(delay=tau, step=0.05))
    expect = [1 - a * t if t <= tau else 1 - a * t + a * a * (t - tau) ** 2 / 2 for t in times]
    assert np.allclose(tr.positions[:, 0, 0], expect, atol=1e-6)


def test_velocity_lag_starts_at_rest_and_follows_the_command():
    A = np.array([[-1.0]])
    times = np.array([0.0, 0.1, 5.0])
    lagged = simulate(A, np.array([[1.0]]), times, Variant(lag=0.2))
    assert lagged.velocities[0, 0, 0] == 0.0
    # x'' = (-x - x') / T_v: underdamped for T_v = 0.2; exact solution from the 2x2 system
    M = np.array([[0.0, 1.0], [-1 / 0.2, -1 / 0.2]])
    for k, t in enumerate(times):
        x, v = scipy.linalg.expm(M * t) @ [1.0, 0.0]
        assert lagged.positions[k, 0, 0] == pytest.approx(x, abs=1e-6)
        assert lagged.velocities[k, 0, 0] == pytest.approx(v, abs=1e-6)


def test_divergence_is_reported_not_returned_as_nan():
    A = np.array([[-1.0]])
    with pytest.raises(SimulationError, match="diverged"):
        simulate(A, np.array([[1.0]]), [0.0, 5000.0], Variant(period=3.0))
    with pytest.raises(SimulationError, match="overflowed"):
        simulate_exact(np.array([[1.0]]), np.array([[1.0]]), [0.0, 500.0, 1000.0])


def test_sparse_loop_is_accepted():
    import scipy.sparse

    ref, A = loop(SQUARE, -np.eye(2), np.zeros(2))
    tr = simulate(scipy.sparse.csr_array(A), ref * 2, [0.0, 1.0], Variant(saturate=10.0))
    ex = simulate_exact(scipy.sparse.csr_array(A), ref * 2, [0.0, 1.0])
    assert np.allclose(tr.final, ex.final, atol=1e-6)
    assert math.isclose(formation_size(ex.final), 2 * math.sqrt(2) * math.exp(-1), rel_tol=1e-9)


# --- on the real design of the paper's example (E1's design, K route) -------------------------


def _paper8():
    from pathlib import Path

    from swarmctl.commands.simulate import design_of

    return design_of(Path(__file__).resolve().parents[3] / "configs" / "paper8.yaml")


def test_paper8_zoh_diverges_beyond_the_designs_max_period():
    from swarmctl.formation.shape import shape_error as distance_to_s

    cfg, d = _paper8()
    field = d.document.mode_field("consensus")
    A = d.closed_loop(field)
    dt_max = d.stability(field).max_period
    assert 0 < dt_max < 10
    ref = np.asarray(cfg.reference, dtype=float)
    P0 = ref * 2 + np.random.default_rng(0).normal(size=ref.shape) * 0.3
    e0 = distance_to_s(ref, P0)
    errors = {}
    for f in (0.9, 1.1):
        period = f * dt_max
        tr = simulate(A, P0, np.arange(301) * period, Variant(period=period))
        errors[f] = distance_to_s(ref, tr.final)
    assert errors[0.9] < 1e-3 * e0
    assert errors[1.1] > 10 * e0
    # and the exact solution reaches S and moves as Theorem 1 predicts
    tr = simulate_exact(A, P0, sample_times(60, dt=1.0))
    assert distance_to_s(ref, tr.final) < 1e-8
    predicted = d.lmu(field) @ tr.final
    assert np.linalg.norm(tr.velocities[-1] - predicted) < 1e-6 * np.linalg.norm(predicted)
