"""Affine image fit and degeneracy; pose control reaches its target; generic 3D take-off."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmctl.formation import FormationError
from swarmctl.formation.pose import (
    PoseController,
    PoseError,
    PoseTarget,
    PoseTolerance,
    deviation,
    polar,
    rotation,
)
from swarmctl.formation.shape import affine_fit, affine_image
from swarmctl.formation.takeoff import jitter_unit, takeoff_altitudes
from tests.unit.formation.gen import cage3d, random_points


def random_A(rng: np.random.Generator, m: int, low: float = 0.5, high: float = 3.0,
             handed: int = 1) -> np.ndarray:
    Q1 = np.linalg.qr(rng.standard_normal((m, m)))[0]
    Q2 = np.linalg.qr(rng.standard_normal((m, m)))[0]
    A = Q1 @ np.diag(rng.uniform(low, high, m)) @ Q2
    if np.sign(np.linalg.det(A)) != handed:
        A[:, 0] = -A[:, 0]
    return A


# ----------------------------------------------------------------------------- affine image
@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10**6), st.integers(4, 15), st.sampled_from([2, 3]))
def test_fit_recovers_a_known_map(seed, n, m) -> None:
    rng = np.random.default_rng(seed)
    ref = random_points(seed, n, m) + rng.standard_normal(m) * 3  # not centred as written
    A = rng.standard_normal((m, m)) * 2
    b = rng.standard_normal(m) * 10
    P = (ref - ref.mean(axis=0)) @ A.T + b
    img = affine_image(ref, P)
    assert np.allclose(img.A, A, atol=1e-9) and np.allclose(img.b, b, atol=1e-9)
    assert np.abs(img.residual).max() < 1e-9
    assert np.allclose(img.scales, np.linalg.svd(A, compute_uv=False))
    # the uncentred fit (shape.affine_fit) has the same A and b' = b - A c*
    A2, b2, _ = affine_fit(ref, P)
    assert np.allclose(A2, A, atol=1e-9) and np.allclose(b2, b - A @ ref.mean(axis=0))
    # noise: still the least-squares map, residual orthogonal to the fit's columns
    Q = P + rng.normal(0, 0.1, P.shape)
    noisy = affine_image(ref, Q)
    centred = ref - ref.mean(axis=0)
    assert np.allclose(centred.T @ noisy.residual, 0, atol=1e-8)
    assert np.allclose(noisy.residual.sum(axis=0), 0, atol=1e-8)


def test_flat_image_is_degenerate() -> None:
    ref = np.asarray(cage3d().reference)
    rng = np.random.default_rng(0)
    P = ref @ random_A(rng, 3).T
    P[:, 2] = 8.0  # every vehicle at the same altitude: the planar start
    img = affine_image(ref, P)
    assert img.degenerate and img.min_scale < 1e-9 and img.orientation_sign == 0
    good = affine_image(ref, ref * 3.0, min_scale=1.5)
    assert not good.degenerate and good.min_scale == pytest.approx(3.0)
    assert affine_image(ref, ref * 1.0, min_scale=1.5).degenerate
    with pytest.raises(FormationError, match="does not span"):
        affine_image(np.zeros((5, 3)), np.zeros((5, 3)))
    with pytest.raises(FormationError, match="same n"):
        affine_image(ref, ref[:4])


# ----------------------------------------------------------------------------- pose control
def fly(ctl: PoseController, ref: np.ndarray, P: np.ndarray, period: float, updates: int,
        noise: float = 0.0, seed: int = 0):
    """The station's loop: fit, compute, hold the field for one period (exact on S)."""
    rng = np.random.default_rng(seed)
    m = ref.shape[1]
    centred = ref - ref.mean(axis=0)
    for k in range(updates):
        img = affine_image(ref, P + rng.normal(0, noise, P.shape) if noise else P)
        cmd = ctl.step(img.A, img.b)
        if cmd.done:
            return k, cmd, P
        # each agent flies A (T p*_i + t) with A' = A T: in body coordinates q' = T q + t
        M = np.zeros((m + 1, m + 1))
        M[:m, :m], M[:m, m] = cmd.T, cmd.t
        E = scipy.linalg.expm(M * period)
        q = np.hstack([centred, np.ones((len(ref), 1))]) @ E.T
        P = q[:, :m] @ img.A.T + img.b
        V = (centred @ cmd.T.T + cmd.t) @ img.A.T
        assert np.linalg.norm(V, axis=1).max() <= ctl.max_speed * (1 + 1e-9)
        assert np.linalg.norm(cmd.T, 2) <= ctl.max_rate * (1 + 1e-9)
    return updates, cmd, P


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10**6), st.integers(4, 10), st.sampled_from([2, 3]),
       st.floats(-math.pi, math.pi), st.floats(0.5, 4.0), st.floats(0.5, 2.0),
       st.floats(-0.5, 0.5))
def test_pose_control_reaches_the_target(seed, n, m, heading, scale, aspect, shear) -> None:
    """From a random non-degenerate image of the same handedness the held closed loop (2 Hz)
    ends within tolerance of any target, turning up to a half turn and stretching at once."""
    rng = np.random.default_rng(seed)
    n = max(n, m + 2)
    ref = random_points(seed, n, m)
    A0 = random_A(rng, m)
    P0 = (ref - ref.mean(axis=0)) @ A0.T + rng.standard_normal(m) * 10
    pitch, roll = (rng.uniform(-1.2, 1.2), rng.uniform(-3, 3)) if m == 3 else (0.0, 0.0)
    target = PoseTarget.build(rng.standard_normal(m) * 20, scale, heading, pitch, roll,
                              aspect, 1.0 / aspect, shear)
    tol = PoseTolerance(centre=0.1, angle=math.radians(1.0), shape=0.01)
    ctl = PoseController(ref, target, tau=2.0, max_speed=4.0, max_rate=0.4, min_scale=0.05,
                         tolerance=tol)
    k, cmd, P = fly(ctl, ref, P0, period=0.5, updates=400)
    assert cmd.done, f"not there after {k} updates: {cmd.deviation}"
    img = affine_image(ref, P)
    dev = deviation(img.A, img.b, target)
    assert dev.within(tol)
    assert np.linalg.norm(img.A - target.A) <= 0.05 * np.linalg.norm(target.A)


def test_half_turn_with_stretch_has_no_real_log_but_is_reached() -> None:
    """A^-1 A_g = diag(-2, -1/2) has no real logarithm; the polar law still gets there."""
    ref = random_points(5, 6, 2)
    target = PoseTarget(np.zeros(2), rotation(2, math.pi) @ np.diag([2.0, 0.5]))
    assert np.allclose(target.A, np.diag([-2.0, -0.5]))
    ctl = PoseController(ref, target, tau=2.0, max_speed=5.0, max_rate=0.5)
    k, cmd, _ = fly(ctl, ref, ref - ref.mean(axis=0), 0.5, 300)
    assert cmd.done


def test_refuses_reflections_and_degenerate_images() -> None:
    ref = random_points(2, 6, 3)
    ctl = PoseController(ref, PoseTarget.build(np.zeros(3), 2.0))
    mirror = np.diag([-1.0, 1.0, 1.0])
    with pytest.raises(PoseError, match="mirror image") as exc:
        ctl.step(mirror, np.zeros(3))
    assert exc.value.reason == "reflection"
    flat = np.diag([2.0, 2.0, 0.0])
    with pytest.raises(PoseError, match="degenerate") as exc:
        ctl.step(flat, np.zeros(3))
    assert exc.value.reason == "degenerate"
    with pytest.raises(PoseError) as exc:
        PoseTarget.build(np.zeros(3), 0.0)
    assert exc.value.reason == "target"
    with pytest.raises(PoseError, match="no parameter 'z'"):
        PoseTarget.from_params({"z": 3.0}, np.eye(2), np.zeros(2))


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10**6), st.sampled_from([2, 3]))
def test_params_default_to_the_current_pose(seed, m) -> None:
    rng = np.random.default_rng(seed)
    R = polar(random_A(rng, m))[0]
    s = rng.uniform(0.5, 3)
    A, b = s * R, rng.standard_normal(m)
    target = PoseTarget.from_params({}, A, b)
    assert np.allclose(target.A, A) and np.allclose(target.centre, b)
    moved = PoseTarget.from_params({"x": 5.0, "scale": 2.0 * s, "heading": 90.0}, A, b)
    assert moved.centre[0] == 5.0 and np.allclose(moved.centre[1:], b[1:])
    assert abs(np.linalg.det(moved.A)) == pytest.approx((2.0 * s) ** m)
    ref = random_points(seed, m + 3, m)
    assert PoseController(ref, target).step(A, b).done


def test_stability_check_slows_the_field_down() -> None:
    ref = random_points(1, 6, 2)
    target = PoseTarget.build(np.array([10.0, 0.0]), 2.0, heading=1.0)
    seen = []

    def stable(T, t):
        seen.append(np.linalg.norm(T))
        return np.linalg.norm(T) < 0.05

    ctl = PoseController(ref, target, stable=stable)
    cmd = ctl.step(np.eye(2), np.zeros(2))
    assert np.linalg.norm(cmd.T) < 0.05 and cmd.slowdown < 1 and len(seen) > 1


# ----------------------------------------------------------------------------- take-off
@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10**6), st.floats(1.0, 5.0), st.floats(2.0, 30.0))
def test_takeoff_makes_the_3d_start_generic(seed, scale, altitude) -> None:
    """Take-off altitudes make the acquired image (the fit of the start to S) full-dimensional
    with its vertical row close to (0, 0, scale), whatever the horizontal scatter; scattered
    around the shape (the launcher's around_shape) every principal scale is near `scale`."""
    ref = np.asarray(cage3d().reference)
    c = ref - ref.mean(axis=0)
    rng = np.random.default_rng(seed)
    n = len(ref)
    z = takeoff_altitudes(ref, altitude, scale)
    assert z.min() >= 1.0 - 1e-12
    xy = rng.uniform(-3, 3, (n, 2))  # a scatter unrelated to the shape
    img = affine_image(ref, np.column_stack([xy, z]))
    assert not img.degenerate
    assert np.abs(img.A[2] - [0.0, 0.0, scale]).max() < 0.35 + 0.1 * scale
    flat = affine_image(ref, np.column_stack([xy, np.full(n, altitude)]))
    assert flat.degenerate  # the planar start
    r, a = 0.3 * scale * np.sqrt(rng.random(n)), rng.uniform(0, 2 * np.pi, n)
    around = scale * c[:, :2] + np.column_stack([r * np.cos(a), r * np.sin(a)])
    img = affine_image(ref, np.column_stack([around, z]), min_scale=0.5 * scale)
    assert not img.degenerate


def test_takeoff_altitudes_contract() -> None:
    ref = np.asarray(cage3d().reference)
    z = takeoff_altitudes(ref, 8.0, 3.0, jitter=0.0)
    assert np.allclose(z - z.mean(), 3.0 * (ref[:, 2] - ref[:, 2].mean()))
    assert z.mean() == pytest.approx(8.0)
    low = takeoff_altitudes(ref, 1.0, 3.0, floor=1.0)
    assert low.min() == pytest.approx(1.0)  # lifted as a whole, not clamped
    assert np.allclose(np.diff(low), np.diff(takeoff_altitudes(ref, 8.0, 3.0)))
    assert np.array_equal(takeoff_altitudes(ref, 8.0, 3.0), takeoff_altitudes(ref, 8.0, 3.0))
    u = np.array([jitter_unit(i) for i in range(1, 101)])
    assert (np.abs(u) <= 1).all() and len(np.unique(np.round(u, 9))) == 100
    two_d = takeoff_altitudes(random_points(0, 6, 2), 5.0, 2.0, step=0.5)
    assert np.allclose(two_d, 5.0 + 0.5 * np.arange(6))
    with pytest.raises(FormationError, match="ids"):
        takeoff_altitudes(ref, 8.0, ids=[1, 2])


def test_pose_control_with_noisy_fits_still_ends() -> None:
    """The station fits noisy positions (5 cm): the loop still ends within a looser tolerance."""
    ref = np.asarray(cage3d().reference)
    target = PoseTarget.build(np.array([20.0, -5.0, 12.0]), 3.0, heading=2.5, pitch=0.3)
    tol = PoseTolerance(centre=0.2, angle=math.radians(3.0), shape=0.03)
    ctl = PoseController(ref, target, tau=3.0, max_speed=3.0, tolerance=tol)
    P0 = (ref - ref.mean(axis=0)) * 2.0 + np.array([0.0, 0.0, 8.0])
    k, cmd, P = fly(ctl, ref, P0, period=0.5, updates=300, noise=0.05, seed=4)
    assert cmd.done
    img = affine_image(ref, P)
    assert np.linalg.norm(img.b - target.centre) < 0.3
