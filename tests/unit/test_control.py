"""The per-agent law equals the matrix form row by row; hold, clipping, geofence, mode schedule."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmctl.control import (
    AgentRow,
    Limits,
    ModeSchedule,
    coefficients,
    command,
    formation_velocity,
    stale_neighbours,
    tick_index,
)
from swarmctl.formation.row import basis_names
from tests.e2e.test_agent_support import (
    SQUARE,
    SQUARE_EDGES,
    SQUARE_W,
    basis_fields,
    design_rows,
    matrices,
)
from tests.unit.formation import gen


def _random_design(seed: int, n: int, m: int):
    """A generic framework on the complete graph with a random self-stress (test-side math)."""
    rng = np.random.default_rng(seed)
    ref = rng.normal(size=(n, m))
    edges = [(i, j) for i in range(n) for j in range(i + 1, n)]
    E = np.zeros((n * m, len(edges)))
    for e, (i, j) in enumerate(edges):
        E[i * m:(i + 1) * m, e] = ref[i] - ref[j]
        E[j * m:(j + 1) * m, e] = ref[j] - ref[i]
    _, s, vt = np.linalg.svd(E)
    null = vt[np.sum(s > 1e-9):]
    w = rng.normal(size=len(null)) @ null
    k = rng.uniform(0.5, 2.0, size=n) * rng.choice([-1, 1], size=n)
    return ref, edges, w.tolist(), k


def _real_design_rows(name: str):
    """The design of configs/<name>.yaml: its rows (the docs/design-json.md form), h, p*."""
    doc = getattr(gen, name)().document
    return [r.to_dict() for r in doc.agents], doc.h, doc.reference


CASES = [("square", SQUARE, SQUARE_EDGES, SQUARE_W, None)] + [
    (f"random{m}d-{seed}", *_random_design(seed, n, m))
    for seed, n, m in [(1, 6, 2), (2, 7, 3), (3, 5, 2)]
]


@pytest.mark.parametrize("name, ref, edges, w, k", CASES, ids=[c[0] for c in CASES])
@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_per_agent_law_equals_matrix_form(name, ref, edges, w, k, data) -> None:
    n, m = ref.shape
    rows = design_rows(ref, edges, w, k)
    KL, Lmu = matrices(rows, m)
    h = data.draw(st.floats(0.1, 5.0))
    def floats(count: int, bound: float) -> np.ndarray:
        values = st.lists(st.floats(-bound, bound), min_size=count, max_size=count)
        return np.array(data.draw(values))

    T = floats(m * m, 2.0).reshape(m, m)
    t = floats(m, 2.0)
    P = floats(n * m, 50.0).reshape(n, m)
    kappa = list(t) + list(T.ravel())
    M = -h * KL + sum(kc * Lmu[c] for kc, c in zip(kappa, basis_names(m), strict=True))
    U = M @ P
    for r in rows:
        row = AgentRow.from_dict(r, m)
        i = row.id - 1
        coeffs = coefficients(row, h, T.tolist(), t.tolist())
        u = formation_velocity(P[i], [P[j - 1] for j in row.neighbours], coeffs, m)
        assert u == pytest.approx(U[i], abs=1e-9 * (1 + np.abs(U).max()))


@pytest.mark.parametrize("name", ["paper8", "zhao8", "cage3d"])  # gain route, PSD route, 3D
def test_real_design_matrix_form_and_lemma(name: str) -> None:
    rows, h, ref = _real_design_rows(name)
    ref = np.asarray(ref, float)
    m = ref.shape[1]
    KL, Lmu = matrices(rows, m)
    c = ref - ref.mean(axis=0)
    assert np.abs(KL @ c).max() < 1e-8  # the stress is an equilibrium of p*
    rng = np.random.default_rng(0)
    P = rng.normal(size=ref.shape) * 10
    for (T, t), name in zip(basis_fields(m), basis_names(m), strict=True):
        assert np.abs(Lmu[name] @ c - (c @ T.T + t)).max() < 1e-8  # Lemma 1 on p*
        U = (-h * KL + Lmu[name]) @ P
        for r in rows:
            row = AgentRow.from_dict(r, m)
            u = formation_velocity(P[row.id - 1], [P[j - 1] for j in row.neighbours],
                                   coefficients(row, h, T.tolist(), t.tolist()), m)
            assert u == pytest.approx(U[row.id - 1], abs=1e-8)


def test_square_rows_realise_every_basis_motion_on_p_star() -> None:
    rows = design_rows(SQUARE, SQUARE_EDGES, SQUARE_W)
    KL, Lmu = matrices(rows, 2)
    assert np.abs(KL @ SQUARE).max() < 1e-12
    for (T, t), name in zip(basis_fields(2), basis_names(2), strict=True):
        assert np.abs(Lmu[name] @ SQUARE - (SQUARE @ T.T + t)).max() < 1e-12


LIM = Limits(max_speed=2.0, altitude=10.0, altitude_gain=1.0)


def test_hold_gives_zero_horizontal_velocity_and_keeps_the_layer() -> None:
    out = command((0, 0, 9.0), [(5, 5, 10)], (1.0,), 2, LIM, 0.05, hold=True)
    assert out.v[:2] == (0.0, 0.0) and out.v[2] == pytest.approx(1.0) and out.hold
    out3 = command((0, 0, 9.0), [(5, 5, 10)], (1.0,), 3, LIM, 0.05, hold=True)
    assert out3.v == (0.0, 0.0, 0.0)


@given(st.floats(-100, 100), st.floats(-100, 100), st.floats(0.1, 10))
def test_speed_limit_scales_keeping_direction(x: float, y: float, vmax: float) -> None:
    lim = Limits(max_speed=vmax, altitude=0.0)
    out = command((x, y, 0.0), [(0.0, 0.0, 0.0)], (-1.0,), 2, lim, 0.05)
    raw = (-x, -y)
    norm = math.hypot(*raw)
    assert math.hypot(out.v[0], out.v[1]) <= vmax * (1 + 1e-12)
    if abs(norm - vmax) > 1e-9:
        assert out.speed_clipped == (norm > vmax)
    if norm > 1e-9:
        cross = out.v[0] * raw[1] - out.v[1] * raw[0]
        assert abs(cross) < 1e-9 * norm * norm and out.v[0] * raw[0] + out.v[1] * raw[1] >= 0


@given(st.floats(-10, 10), st.floats(-10, 10), st.floats(1, 20), st.floats(-5, 5),
       st.floats(-5, 5), st.floats(-5, 5))
def test_box_fence_is_never_crossed_within_one_period(x, y, z, ux, uy, uz) -> None:
    lim = Limits(max_speed=100.0, fence_min=(-10, -10, 1), fence_max=(10, 10, 20))
    dt = 0.1
    own = (x, y, z)
    out = command(own, [(x - ux, y - uy, z - uz)], (1.0,), 3, lim, dt)
    for a in range(3):
        after = own[a] + out.v[a] * dt
        assert lim.fence_min[a] - 1e-9 <= after <= lim.fence_max[a] + 1e-9
    # a clip is counted exactly when the fence changed the command (however little)
    free = command(own, [(x - ux, y - uy, z - uz)], (1.0,), 3, Limits(max_speed=100.0), dt)
    assert out.fence_clipped == (out.v != free.v)


def test_radius_fence_removes_only_the_outward_part() -> None:
    lim = Limits(max_speed=100.0, fence_radius=10.0, altitude=0.0, altitude_gain=1.0)
    # at (9.9, 0) moving (+5 east, +3 north): radial limited to 1 m/s, tangential kept
    out = command((9.9, 0.0, 0.0), [(4.9, -3.0, 0.0)], (1.0,), 2, lim, 0.1)
    assert out.v[0] == pytest.approx(1.0) and out.v[1] == pytest.approx(3.0) and out.fence_clipped
    inward = command((9.9, 0.0, 0.0), [(14.9, 0.0, 0.0)], (1.0,), 2, lim, 0.1)
    assert inward.v[0] == pytest.approx(-5.0) and not inward.fence_clipped


def test_stale_neighbours() -> None:
    assert stale_neighbours([1, 2, 3], [10.0, None, 9.0], 10.4, 0.5) == (2, 3)
    assert stale_neighbours([1], [10.0], 10.5, 0.5) == ()


@given(st.floats(1e9, 2e9), st.sampled_from([0.01, 0.02, 0.05, 0.1]))
def test_tick_index_is_the_next_tick(now: float, period: float) -> None:
    k = tick_index(now, period)
    assert (k - 1) * period <= now + 1e-6 and k * period > now - 1e-6


class _M:
    def __init__(self, seq: int, at: float) -> None:
        self.seq, self.activate_at = seq, at


@given(st.lists(st.tuples(st.integers(1, 20), st.integers(0, 40)), min_size=1, max_size=8,
                unique_by=lambda x: x[0]), st.randoms())
def test_agents_receiving_modes_in_any_order_switch_on_the_same_tick(spec, rnd) -> None:
    period = 0.05
    base = 1_700_000_000.0
    modes = [_M(seq, base + at * period * 0.7) for seq, at in spec]
    a, b = ModeSchedule(_M(0, 0.0)), ModeSchedule(_M(0, 0.0))
    shuffled = list(modes)
    rnd.shuffle(shuffled)
    for mode in sorted(modes, key=lambda m: m.seq):
        a.offer(mode)
    for mode in shuffled:  # out of order: older seqs after a newer one are dropped...
        b.offer(mode)
    newest = max(m.seq for m in modes)
    seq_a, seq_b = [], []
    for k in range(int(base / period), int(base / period) + 40):
        a.at_tick(k * period)
        b.at_tick(k * period)
        seq_a.append(a.active.seq)
        seq_b.append(b.active.seq)
    assert seq_a[-1] == seq_b[-1] == newest  # ...but both end on the newest mode
    first_a = seq_a.index(newest)
    assert first_a == seq_b.index(newest)  # and switch to it on the same tick
    at = next(m.activate_at for m in modes if m.seq == newest)
    k0 = int(base / period)
    assert (k0 + first_a) * period >= at - 1e-6
    assert first_a == 0 or (k0 + first_a - 1) * period < at - 1e-6


def test_old_or_duplicate_modes_are_ignored() -> None:
    s = ModeSchedule(_M(0, 0.0))
    assert s.offer(_M(2, 1.0)) and not s.offer(_M(2, 1.0)) and not s.offer(_M(1, 0.5))
    assert not s.at_tick(0.9) and s.at_tick(1.0) and s.active.seq == 2


def test_3d_uses_the_law_for_vz_and_2d_ignores_z_differences() -> None:
    lim = Limits(max_speed=100.0, altitude=5.0, altitude_gain=0.5)
    out3 = command((0.0, 0.0, 5.0), [(1.0, 2.0, 8.0)], (-1.0,), 3, lim, 0.05)
    assert out3.v == pytest.approx((1.0, 2.0, 3.0))
    out2 = command((0.0, 0.0, 5.0), [(1.0, 2.0, 8.0)], (-1.0,), 2, lim, 0.05)
    assert out2.v == pytest.approx((1.0, 2.0, 0.0))  # layer held: vz from the altitude loop
