"""The CBF safety filter: exact (against an enumeration oracle), minimally invasive, safe stop."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from swarmctl.avoidance import (
    AvoidanceError,
    Barrier,
    SafetyFilter,
    _least_violating,
    _project,
    fence_constraints,
    safe_velocity,
)
from swarmctl.control import Limits, command


def oracle(u0, N, c, r):
    """argmin |u - u0| over {N u <= c} ∩ {|u| <= r} by enumerating every active set (numpy)."""
    u0, N, c = np.asarray(u0, float), np.asarray(N, float).reshape(-1, len(u0)), np.asarray(c)
    m = len(u0)
    best = None

    def consider(u):
        nonlocal best
        if (N @ u - c).max(initial=-np.inf) <= 1e-9 and u @ u <= r * r * (1 + 1e-9):
            f = float(((u - u0) ** 2).sum())
            if best is None or f < best[0]:
                best = (f, u)

    consider(u0)
    if np.isfinite(r) and np.linalg.norm(u0) > 0:
        consider(u0 * r / np.linalg.norm(u0))
    for k in range(1, m + 1):
        for S in itertools.combinations(range(len(c)), k):
            A, b = N[list(S)], c[list(S)]
            if np.linalg.matrix_rank(A) < k:
                continue
            G = A @ A.T
            q = A.T @ np.linalg.solve(G, b)
            w = u0 - A.T @ np.linalg.solve(G, A @ u0)
            consider(w + q)
            if k < m and np.isfinite(r) and r * r > q @ q and w @ w > 1e-30:
                consider(q + math.sqrt(r * r - q @ q) * w / np.linalg.norm(w))
    return None if best is None else best[1]


def problem(seed: int, m: int, K: int):
    rng = np.random.default_rng(seed)
    N = rng.standard_normal((K, m))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    c = rng.standard_normal(K) * rng.choice([0.3, 1.0, 3.0])
    u0 = rng.standard_normal(m) * rng.choice([0.5, 2.0, 5.0])
    r = float(rng.choice([0.5, 1.0, 2.0, np.inf]))
    return u0, N, c, r


@settings(max_examples=400, deadline=None)
@given(st.integers(0, 10**6), st.sampled_from([2, 3]), st.integers(1, 8))
def test_projection_is_exact(seed, m, K) -> None:
    u0, N, c, r = problem(seed, m, K)
    want = oracle(u0, N, c, r)
    got = _project(u0.tolist(), [tuple(v) for v in N.tolist()], c.tolist(), r, 1e-10)
    assert (want is None) == (got is None)
    if want is not None:
        scale = max(1.0, float(np.linalg.norm(want)))
        assert np.linalg.norm(np.asarray(got[0]) - want) <= 1e-7 * scale


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 10**6), st.sampled_from([2, 3]), st.integers(1, 6))
def test_infeasible_gives_least_violating_stop(seed, m, K) -> None:
    """Against a fine search: no command in the ball violates less than the returned one."""
    u0, N, c, r = problem(seed, m, K)
    r = 1.0 if not np.isfinite(r) else r
    Nl, cl = [tuple(v) for v in N.tolist()], c.tolist()
    assume(_project(u0.tolist(), Nl, cl, r, 1e-10) is None)
    u, delta = _least_violating(m, Nl, cl, r, 1e-10)
    u = np.asarray(u)
    assert np.linalg.norm(u) <= r * (1 + 1e-9)
    assert math.isclose(delta, float((N @ u - c).max()), abs_tol=1e-12)
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((20000, m))
    X *= (r * rng.random((20000, 1)) ** (1 / m)) / np.linalg.norm(X, axis=1, keepdims=True)
    assert delta <= (X @ N.T - c).max(axis=1).min() + 1e-9
    # the slowest of the least-violating commands: nothing slower reaches delta
    inner = X[np.linalg.norm(X, axis=1) < np.linalg.norm(u) - 1e-6]
    if inner.size:
        assert ((inner @ N.T - c).max(axis=1) > delta - 1e-9).all()


def scene(seed: int, m: int, k: int, spread: float):
    rng = np.random.default_rng(seed)
    own = rng.standard_normal(3)
    others = own + rng.standard_normal((k, 3)) * spread
    if m == 2:
        others[:, 2] = own[2]
    return own, others, rng.standard_normal(m) * 2.0


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 10**6), st.sampled_from([2, 3]), st.integers(0, 10),
       st.sampled_from([0.8, 1.5, 3.0]))
def test_filter_is_the_cbf_qp(seed, m, k, spread) -> None:
    """safe_velocity = the QP over every sensed vehicle's constraint n.u <= s gamma h / (2d)."""
    b = Barrier(d_safe=1.0, gamma=3.0, max_speed=2.5)
    own, others, u = scene(seed, m, k, spread)
    out = safe_velocity(own.tolist(), u.tolist(), others.tolist(), b)
    z = own[:m] - others[:, :m]
    d = np.linalg.norm(z, axis=1)
    N = -z / d[:, None]
    c = b.share * b.gamma * (d**2 - b.d_safe**2) / (2 * d)
    want = oracle(u, N, c, b.max_speed)
    if want is None:
        assert out.infeasible and (d < b.d_safe).any()
        return
    assert not out.infeasible
    assert np.allclose(out.v, want, atol=1e-7)
    if out.intervened:  # the reported constraints are tight at the solution
        assert all(N[j] @ np.asarray(out.v) - c[j] > -1e-7 for j in out.active)
    else:  # no separation constraint binds: the result is the speed limit's alone
        speed = np.linalg.norm(u)
        assert np.allclose(out.v, u * min(1.0, b.max_speed / speed), atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 10**6), st.sampled_from([2, 3]), st.integers(0, 10))
def test_far_vehicles_leave_the_command_untouched(seed, m, k) -> None:
    b = Barrier(d_safe=1.0, gamma=3.0, max_speed=3.0)
    rng = np.random.default_rng(seed)
    own = rng.standard_normal(3)
    dirs = rng.standard_normal((k, 3))
    if m == 2:  # a 2D formation measures separation in the plane
        dirs[:, 2] = 0.0
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    others = own + dirs * b.relevant_distance() * rng.uniform(1.0001, 3.0, (k, 1))
    u = tuple(rng.uniform(-1.7, 1.7, m).tolist())
    out = safe_velocity(tuple(own), u, [tuple(p) for p in others], b)
    assert out.v == u and not (out.intervened or out.speed_limited or out.infeasible)


def test_head_on_pair_brakes_to_the_budget() -> None:
    b = Barrier(d_safe=1.0, gamma=2.0, max_speed=5.0)
    out = safe_velocity((0.0, 0.0), (3.0, 0.0), [(2.0, 0.0)], b)
    budget = 0.5 * 2.0 * (4.0 - 1.0) / (2 * 2.0)
    assert out.intervened and out.active == (0,)
    assert out.v == pytest.approx((budget, 0.0))
    side = safe_velocity((0.0, 0.0), (3.0, 1.0), [(2.0, 0.0)], b)
    assert side.v == pytest.approx((budget, 1.0))  # only the closing component is removed


def test_boxed_in_agent_stops_and_says_so() -> None:
    b = Barrier(d_safe=1.0, gamma=4.0, max_speed=2.0)
    ring = [(0.9 * math.cos(a), 0.9 * math.sin(a)) for a in np.linspace(0, 2 * math.pi, 7)[:-1]]
    out = safe_velocity((0.0, 0.0), (1.0, 0.5), ring, b)
    assert out.infeasible and out.v == pytest.approx((0.0, 0.0), abs=1e-9)
    assert out.violation == pytest.approx(-b.budget(0.9))
    single = safe_velocity((0.0, 0.0), (0.0, 0.0), [(0.2, 0.0)], Barrier(1.0, 10.0, 1.0))
    assert single.infeasible and single.v == pytest.approx((-1.0, 0.0))  # flee at full speed


def test_speed_limit_alone_is_not_an_intervention() -> None:
    b = Barrier(d_safe=1.0, max_speed=1.0)
    out = safe_velocity((0.0, 0.0, 0.0), (3.0, 4.0, 0.0), [], b)
    assert out.speed_limited and not out.intervened and out.v == pytest.approx((0.6, 0.8, 0.0))


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 10**6), st.sampled_from([2, 3]))
def test_fence_constraints_leave_nothing_for_the_fence_to_clip(seed, m) -> None:
    rng = np.random.default_rng(seed)
    limits = Limits(max_speed=3.0, fence_min=(-10.0, -10.0, 0.0), fence_max=(10.0, 10.0, 20.0),
                    fence_radius=12.0)
    own = rng.uniform(-9.9, 9.9, 3)
    own[2] = rng.uniform(0.1, 19.9)
    assume(math.hypot(own[0], own[1]) < 12.0)
    dt = 0.05
    extra = fence_constraints(own, m, dt, limits.fence_min, limits.fence_max, limits.fence_radius)
    u = rng.standard_normal(m) * 400.0  # fast enough to hit the fence within one period
    out = safe_velocity(own.tolist(), u.tolist(), [], Barrier(1.0, max_speed=3.0), extra=extra)
    # control.command on the filtered command: u = 1 * (own - p_j) with p_j = own - v
    v = np.asarray(out.v)
    pj = own.copy()
    pj[:m] -= v
    after = command(own.tolist(), [pj.tolist()], [1.0], m, limits, dt)
    assert not after.fence_clipped
    assert np.allclose(after.v[:m], v, atol=1e-9)


def test_stall_timer() -> None:
    b = Barrier(d_safe=1.0, gamma=4.0, max_speed=2.0)
    f = SafetyFilter(b)
    wall = [(1.05, 0.0)]  # just outside d_safe, straight ahead
    for k in range(5):
        step = f.step(0.1 * k, (0.0, 0.0), (1.0, 0.0), wall)
        assert step.stalled and step.stopped_for == pytest.approx(0.1 * k)
    free = f.step(0.5, (0.0, 0.0), (0.0, 1.0), wall)
    assert not free.stalled and free.stopped_for == 0.0
    assert f.interventions == 5 and f.ticks == 6


def test_barrier_validation() -> None:
    with pytest.raises(AvoidanceError, match="d_safe"):
        Barrier(d_safe=0.0)
    with pytest.raises(AvoidanceError, match="share"):
        Barrier(d_safe=1.0, share=0.0)
    with pytest.raises(AvoidanceError, match="gamma dt"):
        Barrier(d_safe=1.0, gamma=60.0).check_period(0.02)
    Barrier(d_safe=1.0, gamma=50.0).check_period(0.02)
    b = Barrier(d_safe=1.0, gamma=4.0, max_speed=3.0)
    assert b.budget(b.relevant_distance()) == pytest.approx(b.max_speed)
