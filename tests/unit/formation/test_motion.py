"""Affine fields, the complete basis, named motions, presets and mu (Lemma 1)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmctl.formation import FormationError
from swarmctl.formation.motion import (
    AffineField,
    basis_field,
    basis_names,
    design_basis_mu,
    design_mu,
    named_motions,
    preset_field,
)
from tests.unit.formation.gen import random_framework

cases = st.tuples(st.integers(0, 10_000), st.integers(5, 9), st.sampled_from([2, 3]))


@settings(max_examples=15, deadline=None)
@given(cases)
def test_every_basis_motion_is_reproduced_exactly_at_p_star(case) -> None:
    fw = random_framework(*case)
    mu = design_basis_mu(fw)
    assert mu.residual.max() < 1e-10
    for name in basis_names(fw.m):
        f = basis_field(name, fw.m)
        L, res = design_mu(fw, f)
        assert np.abs(L @ fw.centred - f.velocity(fw.centred)).max() < 1e-10
        assert res.max() < 1e-10
        assert np.abs(L.sum(axis=1)).max() < 1e-12  # Lmu 1 = 0


@settings(max_examples=15, deadline=None)
@given(cases, st.integers(0, 10_000))
def test_lemma1_affine_images(case, seed) -> None:
    """Lmu ((I ⊗ A) p* + 1 ⊗ b) = (I ⊗ A) v*: rows A (T p_i* + t)."""
    fw = random_framework(*case)
    rng = np.random.default_rng(seed)
    m = fw.m
    field = AffineField(rng.standard_normal((m, m)), rng.standard_normal(m))
    A, b = rng.standard_normal((m, m)), rng.standard_normal(m)
    P = fw.centred @ A.T + b
    L, _ = design_mu(fw, field)
    assert np.allclose(L @ P, field.velocity(fw.centred) @ A.T, atol=1e-9)


def test_named_motions_2d() -> None:
    nm = named_motions(2)
    assert set(nm) == {"t1", "t2", "r", "s", "s1", "s2", "stretch"}
    # r = s2 - s1: the paper's six are not a basis; with stretch they span all 6 motions
    assert np.allclose(nm["r"].T, nm["s2"].T - nm["s1"].T)
    paper = np.array([nm[k].coordinates for k in ("t1", "t2", "r", "s", "s1", "s2")])
    assert np.linalg.matrix_rank(paper) == 5
    full = np.array([f.coordinates for f in nm.values()])
    assert np.linalg.matrix_rank(full) == 6
    assert np.allclose(nm["s1"].velocity(np.array([[0.0, 1.0], [0.0, -1.0], [3.0, 0.0]])),
                       [[1, 0], [-1, 0], [0, 0]])  # agents on y* = 0 stop (Fig. aff4)


def test_named_motions_3d_span_everything() -> None:
    nm = named_motions(3)
    for k in ("t1", "t2", "t3", "rx", "ry", "rz", "s"):
        assert k in nm
    assert np.linalg.matrix_rank(np.array([f.coordinates for f in nm.values()])) == 12
    # rz turns x into y (counter-clockwise seen from above, ENU)
    assert np.allclose(nm["rz"].velocity(np.array([[1.0, 0, 0]])), [[0, 1, 0]])
    assert np.allclose(nm["rx"].velocity(np.array([[0, 1.0, 0]])), [[0, 0, 1]])


def test_presets_follow_the_notes() -> None:
    p = np.array([(-1, 1), (0, 1), (1, 1), (2, 0), (1, -1), (0, -1), (-1, -1), (-2, 0)], float)
    esc = preset_field("escort", p, agent=2, omega=1.0)
    assert np.allclose(esc.T, [[0, -1], [1, 0]]) and np.allclose(esc.t, [1, 0])  # kr = kt1 = 1
    assert np.allclose(esc.velocity(p)[1], 0)  # agent 2 stops
    cov = preset_field("coverage", p, rate=1.0)
    assert np.allclose(-np.linalg.solve(cov.T, cov.t), [-0.5, 0.5])
    con = preset_field("consensus", p, rate=2.0)
    assert np.allclose(con.T, -2 * (np.eye(2) + [[0, -1], [1, 0]])) and np.allclose(con.t, 0)
    tr = preset_field("travel", p, direction=[3, 4], speed=2)
    assert np.allclose(tr.t, [1.2, 1.6]) and np.allclose(tr.T, 0)
    assert np.allclose(preset_field("hold", p).coordinates, 0)
    p3 = np.random.default_rng(1).standard_normal((6, 3))
    e3 = preset_field("escort", p3, agent=4, omega=[0.1, -0.2, 0.3])
    assert np.allclose(e3.velocity(p3)[3], 0)


def test_preset_mistakes_are_specific() -> None:
    p = np.zeros((5, 2)) + np.arange(10).reshape(5, 2)
    with pytest.raises(FormationError, match="escort agent 9 is not an agent 1..5"):
        preset_field("escort", p, agent=9)
    with pytest.raises(FormationError, match="takes no parameter 'speed'"):
        preset_field("consensus", p, speed=1)
    with pytest.raises(FormationError, match="unknown preset 'orbit'"):
        preset_field("orbit", p)


def test_mu_residual_is_reported_not_silent() -> None:
    from swarmctl.formation.framework import Framework

    # agent 5 has a single neighbour: its direction rank is 1 < m
    pts = np.array([[0, 0], [1, 0], [0, 1], [1, 1.2], [3, 0.3]], float)
    edges = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3), (3, 4)]
    fw = Framework(pts, edges)
    mu = design_basis_mu(fw)
    assert mu.residual[4] > 0.1 and mu.residual[:4].max() < 1e-10
