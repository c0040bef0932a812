"""The safety filter in the offline closed loop (formation.simulate's filter hook).

Frameworks: random generic references with the complete graph (tests/unit/formation/gen.py),
designed by the formation engine.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.separation import min_separation
from swarmctl.avoidance import Barrier, SafetyFilter, SwarmFilter
from swarmctl.formation.motion import AffineField
from swarmctl.formation.shape import shape_error
from swarmctl.formation.simulate import Variant, sample_times, simulate
from tests.unit.formation.gen import complete_edges, config_of, random_points

D_SAFE = 1.0
ROOT = Path(__file__).resolve().parents[2]


def design(seed: int, n: int, m: int, spacing: float):
    from swarmctl.formation.design import design_formation

    return design_formation(config_of(random_points(seed, n, m) * spacing, complete_edges(n)))


def scattered(seed: int, n: int, m: int, side: float, gap: float) -> np.ndarray:
    """n points in a cube of `side`, pairwise >= gap (rejection sampling)."""
    rng = np.random.default_rng(seed + 7)
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = rng.uniform(-side / 2, side / 2, m)
        if all(np.linalg.norm(p - q) >= gap for q in pts):
            pts.append(p)
    return np.array(pts)


def min_over(traj) -> float:
    return min(min_separation(P, D_SAFE)[0] for P in traj.positions)


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 10_000), st.integers(5, 8), st.sampled_from([2, 3]),
       st.sampled_from(["consensus", "spin"]), st.floats(0.3, 1.5))
def test_filtered_loop_keeps_the_separation(seed, n, m, mode, spacing) -> None:
    """From any start with every pair >= D_s, the sampled filtered loop (ZOH, gamma dt <= 1)
    never brings a pair closer than D_s, even in a mode that shrinks the formation to a
    point (consensus) or with a reference smaller than the vehicles."""
    d = design(seed, n, m, spacing)
    barrier = Barrier(d_safe=D_SAFE, gamma=4.0, max_speed=2.0)
    period = 0.05
    barrier.check_period(period)
    field = d.document.mode_field(mode).scaled(2.0)
    A = d.closed_loop(field)
    P0 = scattered(seed, n, m, side=2.5 * n ** (1 / m), gap=D_SAFE * 1.02)
    hook = SwarmFilter(barrier)
    times = sample_times(15.0, dt=period / 2)  # between ticks too (Hermite is exact here)
    tr = simulate(A, P0, times, Variant(saturate=barrier.max_speed, period=period,
                                        filter=hook))
    assert min_over(tr) >= D_SAFE * (1 - 1e-7)
    assert tr.speeds().max() <= barrier.max_speed * (1 + 1e-9)
    assert hook.infeasible.sum() == 0  # a safe start keeps the QP feasible
    if mode == "consensus":  # it shrinks the formation to a point: the filter had to act
        assert hook.interventions.sum() > 0


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 10_000), st.integers(5, 8), st.sampled_from([2, 3]),
       st.sampled_from(["hold", "spin"]))
def test_far_apart_the_filter_changes_nothing_and_the_loop_converges(seed, n, m, mode) -> None:
    """Vehicles that stay farther apart than the barrier's relevant distance fly exactly the
    unfiltered loop, which converges to the affine set S."""
    barrier = Barrier(d_safe=D_SAFE, gamma=4.0, max_speed=50.0)
    far = barrier.relevant_distance()
    ref = random_points(seed, n, m)
    gaps = np.linalg.norm(ref[:, None] - ref[None], axis=2)[np.triu_indices(n, 1)]
    d = design(seed, n, m, spacing=3.0 * far / gaps.min())
    rng = np.random.default_rng(seed)
    R = np.linalg.qr(rng.standard_normal((m, m)))[0]
    A0 = R @ np.diag(rng.uniform(1.0, 1.5, m))
    ref = np.asarray(d.reference)  # centred
    P0 = ref @ A0.T + rng.standard_normal(m) * 5 + rng.standard_normal((n, m)) * 0.2 * far
    A = d.closed_loop(d.document.mode_field(mode).scaled(0.2))
    times = sample_times(20.0, dt=0.1)
    hook = SwarmFilter(barrier)
    # the same integrator (RK4) with an identity filter, so the comparison can be exact
    plain = simulate(A, P0, times, Variant(filter=lambda t, P, U: U))
    assert min_over(plain) > far  # the premise: never within the barrier's reach
    filtered = simulate(A, P0, times, Variant(filter=hook))
    assert hook.interventions.sum() == 0
    assert np.array_equal(filtered.positions, plain.positions)
    assert shape_error(ref, filtered.final) < 1e-3


@pytest.mark.parametrize("seed, m, spacing, order", [
    (8, 2, 1.0, "shift"), (7, 2, 10.0, "reverse"), (7, 3, 1.7, "shift"), (6, 3, 2.4, "shift")])
def test_crossing_acquisition_keeps_apart_and_still_converges(seed, m, spacing, order) -> None:
    """Agents start on each other's reference spots (a permutation: not an affine image), so
    acquisition crosses paths and, unfiltered, passes pairs closer than D_s. Filtered: every
    pair stays >= D_s and the formation is still acquired (the acquired image is roomy)."""
    n = 6 if m == 2 else 7
    d = design(seed, n, m, spacing=spacing)
    ref = np.asarray(d.reference)
    perm = list(range(1, n)) + [0] if order == "shift" else list(range(n))[::-1]
    P0 = ref[perm]
    A = d.closed_loop(AffineField.zero(m))
    times = sample_times(60.0, dt=0.05)
    plain = simulate(A, P0, times, Variant(saturate=2.0, period=0.05))
    hook = SwarmFilter(Barrier(d_safe=D_SAFE, gamma=4.0, max_speed=2.0))
    tr = simulate(A, P0, times, Variant(saturate=2.0, period=0.05, filter=hook))
    assert min_over(plain) < D_SAFE  # the premise: the paths do cross
    assert min_over(tr) >= D_SAFE * (1 - 1e-7)
    assert hook.interventions.sum() > 0 and hook.stalled.sum() == 0
    assert shape_error(ref, tr.final) < 1e-9


@pytest.mark.parametrize("seed", [0, 1])
def test_issue_13_cage3d_pitch_offline(seed) -> None:
    """The issue's run offline (cage3d, scale 3, altitude 8, scatter radius 3 around the shape,
    pitch for 45 s): a flat take-off stays flat and the pitch sweeps agents through each
    other; the generic take-off altitudes give a full-dimensional image and no near miss; the
    filter keeps even the flat start >= D_s."""
    from sim.separation import SeparationMonitor
    from swarmctl.commands.simulate import load_scenario
    from swarmctl.formation.shape import affine_image
    from swarmctl.formation.takeoff import takeoff_altitudes

    sc = load_scenario(ROOT / "configs" / "cage3d.yaml", "pitch")
    ref = sc.reference
    n = len(ref)
    rng = np.random.default_rng(seed)
    homes: list[np.ndarray] = []  # the launcher's scatter: a disc around each spot, >= 1.2 m
    while len(homes) < n:
        r, a = 3.0 * np.sqrt(rng.random()), rng.uniform(0, 2 * np.pi)
        p = 3.0 * (ref[len(homes)] - ref.mean(axis=0))[:2] + [r * np.cos(a), r * np.sin(a)]
        if all(np.linalg.norm(p - q) >= 1.2 for q in homes):
            homes.append(p)
    times = sample_times(45.0, dt=0.02)

    def fly(z, hook=None):
        P0 = np.column_stack([homes, z])
        tr = simulate(sc.A, P0, times, Variant(saturate=5.0, period=0.02, filter=hook))
        mon = SeparationMonitor(warn_distance=1.0, collision_distance=0.5)
        for t, P in zip(tr.times, tr.positions, strict=True):
            mon.update(float(t), P)
        mon.finish()
        return affine_image(ref, tr.final), mon

    flat = np.full(n, 8.0)
    img, mon = fly(flat)
    assert img.degenerate and mon.min_distance < D_SAFE and mon.near_misses + mon.collisions > 0
    img, mon = fly(takeoff_altitudes(ref, 8.0, 3.0))
    assert img.min_scale >= 1.5 and mon.near_misses == mon.collisions == 0
    img, mon = fly(flat, SwarmFilter(Barrier(d_safe=D_SAFE, gamma=4.0, max_speed=5.0)))
    assert mon.min_distance >= D_SAFE * (1 - 1e-7)


class AgentFilters:
    """Each agent's own SafetyFilter (the agent tick's: counts, and times its stops), sensing
    every vehicle within the barrier's relevant distance: the ``filter`` hook of Variant, to
    be called once per control period (ZOH), so the filter's time is the tick time."""

    def __init__(self, barrier: Barrier, n: int) -> None:
        self.barrier = barrier
        self.filters = [SafetyFilter(barrier) for _ in range(n)]
        self.longest_stop = np.zeros(n)

    def __call__(self, t: float, P: np.ndarray, U: np.ndarray) -> np.ndarray:
        out = U.copy()
        reach = self.barrier.relevant_distance()
        for i, f in enumerate(self.filters):
            near = [j for j in range(len(P)) if j != i and np.linalg.norm(P[j] - P[i]) < reach]
            step = f.step(t, P[i].tolist(), U[i].tolist(), P[near].tolist())
            out[i] = step.out.v
            self.longest_stop[i] = max(self.longest_stop[i], step.stopped_for)
        return out


@pytest.mark.parametrize("mode", ["shrink", "consensus"])
def test_shrinking_below_the_vehicles_is_a_reported_stall_not_a_silent_one(mode) -> None:
    """The paper's 8 agents at 4 m per unit (h 1.5, as the demo flies them) told to shrink to a
    point, by pure scaling or by the spiralling consensus: the filter keeps every pair >= D_s
    and the formation stops at the vehicles' limit (unfiltered it would be 5.8 m x exp(-8),
    2 mm, across). Pure scaling jams for good: every agent is held (almost) still while its
    command asks to move, far longer than `report_after` (3 s), so every agent reports it.
    The spiral jams too, then its rotation churns the cluster (the order of the vehicles
    changes, the centroid drifts a few metres): stops come and go, and the longest still
    lasts well over `report_after`, so the stall is reported, never silent."""
    from swarmctl.agent.settings import Avoidance
    from tests.unit.formation.gen import paper8

    d = paper8()
    m = 2
    field = (AffineField(-0.2 * np.eye(m), np.zeros(m)) if mode == "shrink"
             else d.document.mode_field("consensus"))
    barrier = Barrier(d_safe=D_SAFE, gamma=4.0, max_speed=3.0)
    hook = AgentFilters(barrier, 8)
    P0 = np.asarray(d.reference) * 4.0
    tr = simulate(d.closed_loop(field, h=1.5), P0, sample_times(40.0, dt=0.02),
                  Variant(saturate=3.0, period=0.02, filter=hook))
    assert min_over(tr) >= D_SAFE * (1 - 1e-7)
    assert sum(f.infeasible for f in hook.filters) == 0
    radius = lambda P: np.linalg.norm(P - P.mean(axis=0), axis=1).mean()  # noqa: E731
    assert radius(tr.final) < 0.5 * radius(P0)
    report_after = Avoidance().report_after  # the agents' default (3 s)
    if mode == "shrink":
        assert hook.longest_stop.min() > 5 * report_after, hook.longest_stop
        assert np.abs(tr.final.mean(axis=0)).max() < 0.2  # held, not drifting
    else:
        assert hook.longest_stop.max() > 3 * report_after, hook.longest_stop
