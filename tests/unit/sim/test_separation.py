"""sim.separation: the grid pair finder agrees with brute force; encounters from distances."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.separation import SeparationMonitor, min_separation, pairs_within


def brute(P: np.ndarray, d: float) -> dict[tuple[int, int], float]:
    D = np.linalg.norm(P[:, None] - P[None], axis=2)
    n = P.shape[0]
    return {(i, j): float(D[i, j]) for i in range(n) for j in range(i + 1, n) if D[i, j] < d}


def cloud(seed: int, n: int, k: int, clustered: bool) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if clustered:  # tight clumps, duplicates and points on cell boundaries
        centres = rng.uniform(-50, 50, (max(1, n // 7), k))
        P = centres[rng.integers(0, len(centres), n)] + rng.normal(0, 0.7, (n, k))
        P[: n // 10] = np.round(P[: n // 10])  # exactly on the grid lines for d = 1
        if n > 3:
            P[1] = P[0]
        return P
    return rng.uniform(-1, 1, (n, k)) * 3.0 * max(n, 1) ** (1 / k) + 1000.0


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 10**6), st.integers(0, 300), st.sampled_from([2, 3]), st.booleans(),
       st.sampled_from([0.5, 1.0, 1.5, 4.0]), st.sampled_from(["auto", "grid", "brute",
                                                                "python"]))
def test_pairs_agree_with_brute_force(seed, n, k, clustered, d, method) -> None:
    if method == "python" and n > 60:
        n = 60
    P = cloud(seed, n, k, clustered)
    pairs, dist = pairs_within(P, d, method=method)
    got = {tuple(p): float(x) for p, x in zip(pairs.tolist(), dist.tolist(), strict=True)}
    assert len(got) == len(pairs)  # each pair once
    want = brute(P, d)
    assert got.keys() == want.keys()
    assert all(math.isclose(got[p], want[p], rel_tol=1e-12, abs_tol=1e-12) for p in want)
    assert all(i < j for i, j in got)


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 10**6), st.integers(2, 200), st.sampled_from([2, 3]), st.booleans(),
       st.sampled_from([0.1, 1.0, 10.0]))
def test_min_separation_is_exact(seed, n, k, clustered, start) -> None:
    P = cloud(seed, n, k, clustered)
    D = np.linalg.norm(P[:, None] - P[None], axis=2)
    D[np.diag_indices(n)] = np.inf
    got, pair = min_separation(P, start)
    assert got == pytest.approx(float(D.min()), rel=1e-12, abs=1e-12)
    assert D[pair] == pytest.approx(got, rel=1e-12, abs=1e-12)


def test_fewer_than_two_and_bad_input() -> None:
    assert min_separation(np.zeros((1, 3))) == (math.inf, None)
    assert pairs_within(np.zeros((0, 2)), 1.0)[0].shape == (0, 2)
    with pytest.raises(ValueError, match="NaN"):
        pairs_within(np.array([[0.0, np.nan], [1.0, 1.0]]), 1.0)
    with pytest.raises(ValueError, match="positive"):
        pairs_within(np.zeros((3, 2)), 0.0)
    with pytest.raises(ValueError, match="collision_distance"):
        SeparationMonitor(warn_distance=1.0, collision_distance=2.0)


def test_one_pass_is_one_near_miss_with_its_closest_approach() -> None:
    mon = SeparationMonitor(warn_distance=2.0, collision_distance=0.5)
    ended = []
    # vehicle 2 passes vehicle 1 along y = 1: closest (1 m) at t = 5
    for k in range(101):
        t = 0.1 * k
        P = np.array([[0.0, 0.0, 10.0], [t - 5.0, 1.0, 10.0], [50.0, 50.0, 10.0]])
        s = mon.update(t, P, ids=[1, 2, 7])
        ended += s.ended
        assert not s.contacts
        assert s.min_distance == pytest.approx(math.hypot(t - 5.0, 1.0))  # exact every sample
    assert len(ended) == 1 and mon.near_misses == 1 and mon.collisions == 0
    e = ended[0]
    assert (e.kind, e.a, e.b) == ("near_miss", 1, 2)
    assert e.time == pytest.approx(5.0) and e.distance == pytest.approx(1.0)
    assert e.start == pytest.approx(3.3) and e.end == pytest.approx(6.8)  # leaves at 2 + 0.05
    assert mon.min_distance == pytest.approx(1.0) and mon.min_pair == (1, 2)


def test_collision_reported_at_once_and_counted_once() -> None:
    mon = SeparationMonitor(warn_distance=2.0, collision_distance=0.5)
    contacts, ended = [], []
    for k in range(101):
        t = 0.1 * k
        P = np.array([[0.0, 0.0], [t - 5.0, 0.2]])
        s = mon.update(t, P, ids=[4, 3])
        contacts += s.contacts
        ended += s.ended
    assert len(contacts) == 1 and (contacts[0].a, contacts[0].b) == (3, 4)
    assert contacts[0].time == pytest.approx(4.6) and contacts[0].distance < 0.5
    assert [e.kind for e in ended] == ["collision"] and mon.collisions == 1
    assert ended[0].distance == pytest.approx(0.2)


def test_hovering_at_the_threshold_is_one_encounter_and_finish_closes_it() -> None:
    mon = SeparationMonitor(warn_distance=1.0, collision_distance=0.3, hysteresis=0.05)
    rng = np.random.default_rng(1)
    for k in range(200):
        d = 1.0 + rng.uniform(-0.04, 0.04)
        assert not mon.update(0.01 * k, np.array([[0.0, 0.0], [d, 0.0]])).ended
    closed = mon.finish(2.0)
    assert len(closed) == 1 and closed[0].end is None and mon.near_misses == 1


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10**6), st.integers(2, 60), st.sampled_from([2, 3]))
def test_monitor_agrees_with_a_brute_force_replay(seed, n, k) -> None:
    """Random walks: encounters (pair, closest time and distance, kind) match a brute-force
    replay of the same enter/leave rule, and every sample's minimum separation is exact."""
    rng = np.random.default_rng(seed)
    warn, coll, hyst = 1.5, 0.4, 0.1
    P = rng.uniform(0, 2.0 * n ** (1 / k), (n, k))
    V = rng.normal(0, 0.5, (n, k))
    mon = SeparationMonitor(warn, coll, hyst)
    got, open_, want = [], {}, []
    for step in range(150):
        t = 0.1 * step
        P = P + 0.1 * V
        V += rng.normal(0, 0.2, (n, k))
        s = mon.update(t, P)
        got += s.ended
        D = np.linalg.norm(P[:, None] - P[None], axis=2)
        assert s.min_distance == pytest.approx(D[np.triu_indices(n, 1)].min(), rel=1e-12)
        for i in range(n):
            for j in range(i + 1, n):
                key, dij = (i + 1, j + 1), D[i, j]
                if key in open_:
                    o = open_[key]
                    if dij >= warn + hyst:
                        want.append((key, o[0], o[1], o[2]))
                        del open_[key]
                        continue
                elif dij < warn:
                    open_[key] = [t, dij, False]
                else:
                    continue
                o = open_[key]
                if dij < o[1]:
                    o[0], o[1] = t, dij
                o[2] = o[2] or dij < coll
    got += mon.finish()
    want += [(key, o[0], o[1], o[2]) for key, o in open_.items()]
    g = sorted(((e.a, e.b), e.time, e.distance, e.kind == "collision") for e in got)
    w = sorted(want)
    assert len(g) == len(w)
    for a, b in zip(g, w, strict=True):
        assert a[0] == b[0] and a[1] == pytest.approx(b[1]) and a[3] == b[3]
        assert a[2] == pytest.approx(b[2], rel=1e-12)
