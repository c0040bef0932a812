"""The paper's 8-agent example: K route, its four figure modes, and the misprinted sign."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from swarmctl.formation.shape import shape_error
from swarmctl.formation.stress import sdp_lambda_min, sphere_lambda_min
from tests.unit.formation.gen import paper8, zhao8


def test_paper8_has_no_psd_stress_and_takes_the_gain_route() -> None:
    d = paper8()
    assert d.route == "gain"
    assert "not universally rigid" in d.reason
    assert sphere_lambda_min(d.framework) == pytest.approx(-0.273, abs=2e-3)
    assert d.stress.margin == pytest.approx(0.35, abs=0.02)  # unit stress, RMS(k) = 1
    assert np.sqrt(np.mean(d.gains**2)) == pytest.approx(1.0)
    assert np.linalg.norm(d.weights) == pytest.approx(1.0)


def test_zhao8_relabelling_is_universally_rigid() -> None:
    d = zhao8()
    assert d.route == "psd"
    t, _ = sdp_lambda_min(d.framework)
    assert t == pytest.approx(0.135, abs=2e-3)


@pytest.mark.parametrize("mode", ["aff1", "aff2", "aff3", "aff4"])
def test_figure_modes_converge_through_the_k_route(mode: str) -> None:
    d = paper8()
    f = d.fields[mode]
    A = d.closed_loop(f)
    P0 = d.reference + np.random.default_rng(1).uniform(-0.5, 0.5, d.reference.shape)
    T = 15.0 / -d.per_mode[mode].off_shape_abscissa
    P = scipy.linalg.expm(A * T) @ P0
    assert shape_error(d.reference, P) < 1e-5
    v, v_on = A @ P, d.lmu(f) @ P
    assert np.linalg.norm(v - v_on) < 1e-4 * np.linalg.norm(v_on)


def test_figure_mode_fields_are_the_captions() -> None:
    d = paper8()
    assert np.allclose(d.fields["aff1"].T, [[-1, 1], [-1, -1]])  # kappa_s = kappa_r = -1
    assert np.allclose(d.fields["aff3"].velocity(d.reference)[1], 0)  # agent 2 stops
    shear = d.fields["aff4"].velocity(d.reference)
    assert np.allclose(shear[[3, 7]], 0)  # agents 4 and 8 stop
    assert np.allclose(shear[[0, 1, 2]], [[1, 0]] * 3) and np.allclose(shear[[4, 5, 6]],
                                                                       [[-1, 0]] * 3)
    assert np.allclose(d.per_mode["aff2"].fixed_point, [-0.5, 0.5])


def test_printed_minus_kappa_sign_fails() -> None:
    """eq. claffm as printed (-kappa M B^T) turns shaped consensus into divergence."""
    d = paper8()
    f = d.fields["aff1"]
    P0 = d.reference + np.random.default_rng(2).uniform(-0.3, 0.3, d.reference.shape)
    size = lambda P: np.linalg.norm(P - P.mean(axis=0))
    good = scipy.linalg.expm((-d.h * d.KL + d.lmu(f)) * 10.0) @ P0
    printed = scipy.linalg.expm((-d.h * d.KL - d.lmu(f)) * 10.0) @ P0
    assert size(good) < 1e-3 * size(P0)  # rendezvous
    assert size(printed) > 1e3 * size(P0)  # diverges
