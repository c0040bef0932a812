"""The mode book (swarmctl/modes.py): resolution and refusal at the flown h, the control-period
check and its fixes, parameter parsing and the aligned activation time."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarmctl.formation.motion import AffineField
from swarmctl.modes import FORM, ModeBook, ModeError, activation_time, parse_params
from tests.unit.formation.gen import OCTAGON as REF
from tests.unit.formation.gen import octagon8


@pytest.fixture(scope="module")
def design():
    return octagon8()


def test_form_is_the_zero_field_and_file_modes_are_used_as_designed(design):
    book = ModeBook(design, kappa=0.5)
    f = book.resolve("form")
    assert isinstance(f, AffineField) and f == AffineField.zero(2)
    spin = book.resolve("spin")
    assert np.allclose(spin.T, 0.5 * np.array([[0, -0.5], [0.5, 0]]))  # overall kappa applied
    assert np.allclose(book.resolve("spin", kappa=2.0).T, [[0, -1], [1, 0]])
    assert np.allclose(book.resolve("spin", {"kappa": 1.0}).T, [[0, -0.5], [0.5, 0]])
    assert book.names()[:3] == [FORM, "spin", "consensus"]


def test_escort_keeps_the_escorted_agent_still(design):
    book = ModeBook(design)
    f = book.resolve("escort", {"agent": 2, "omega": 0.3})
    centred = np.array(REF, float) - np.mean(REF, axis=0)
    v = f.velocity(centred)
    assert np.allclose(v[1], 0.0)  # agent 2 stops
    assert np.linalg.norm(v[3]) > 0.1
    assert np.allclose(np.asarray(f.T), [[0, -0.3], [0.3, 0]])


def test_preset_parameters_override_the_file_mode(design):
    book = ModeBook(design)
    f = book.resolve("consensus", {"rate": 0.2})
    assert np.allclose(np.asarray(f.T), -0.2 * np.array([[1, -1], [1, 1]]))


@pytest.mark.parametrize(
    "name, params, words",
    [
        ("warp", {}, ["unknown mode 'warp'", "known modes", "form", "consensus"]),
        ("spin", {"rate": 2}, ["'spin'", "fixed", "kappa"]),
        ("escort", {"agent": 9}, ["escort", "9", "1..8"]),
        ("escort", {"agent": 2.5}, ["whole agent id"]),
        ("escort", {}, ["needs `agent`"]),
        ("consensus", {"speed": 1}, ["no parameter 'speed'", "rate"]),
        ("form", {"rate": 1}, ["'form' takes no parameters"]),
        ("r", {"omega": 1}, ["only `rate`"]),
        ("consensus", {"rate": math.nan}, ["not finite"]),
    ],
)
def test_refusals_say_what_and_how(design, name, params, words):
    with pytest.raises(ModeError) as info:
        ModeBook(design).resolve(name, params)
    for w in words:
        assert w in str(info.value), (w, str(info.value))


def test_parse_params():
    assert parse_params(["omega=0.3", "agent=2"]) == {"omega": 0.3, "agent": 2.0}
    for bad, word in (("omega", "key=value"), ("omega=fast", "not a number"),
                      ("x=inf", "not finite"), ("=3", "key=value")):
        with pytest.raises(ModeError, match=word):
            parse_params([bad])


@given(st.floats(1e6, 2e9), st.sampled_from([0.02, 0.05, 0.01, 0.1]), st.floats(0.0, 2.0))
def test_activation_is_an_aligned_tick_at_least_margin_ahead(now, period, margin):
    at = activation_time(now, period, margin)
    k = math.ceil(at / period)  # the tick every agent picks: the first k * period >= at
    assert 0 < k * period - at < 0.01 * period  # unambiguous: a hair before one tick
    assert k * period >= now + margin - 1e-6
    assert (k - 1) * period < now + margin + 1e-6  # and the first such tick


def test_unstable_parameters_are_refused_at_the_flown_h(design):
    book = ModeBook(design, 1.0, h=1.0)
    book.resolve("coverage", {"rate": 0.05})
    with pytest.raises(ModeError) as info:
        book.resolve("coverage", {"rate": 200.0})
    msg = str(info.value)
    assert "unstable" in msg and "h = 1" in msg and "rate=200" in msg and "raise control.h" in msg


def test_predicted_velocities_are_the_field_on_the_shape(design):
    f = ModeBook(design).resolve("escort", {"agent": 3, "omega": 0.4})
    centred = np.array(REF, float) - np.mean(REF, axis=0)
    P = 3.0 * centred + [5.0, -2.0]  # an affine image of p*: Lmu P = (P* T^T + 1 t^T) A^T
    assert np.allclose(ModeBook(design).predicted_velocities(f, P), 3.0 * f.velocity(centred))


def _fields(book: ModeBook) -> dict[str, AffineField]:
    return {FORM: book.resolve(FORM), "spin": book.resolve("spin"),
            "consensus": book.resolve("consensus")}


def test_a_design_that_flies_its_period_has_no_period_problem(design):
    book = ModeBook(design, h=design.h)
    assert book.period_problem(_fields(book), 0.02) is None
    limit = min(design.max_period(f, design.h) for f in _fields(book).values())
    assert book.period_problem(_fields(book), 0.999 * limit) is None
    assert "shorter than the control period" in book.period_problem(_fields(book), 1.001 * limit)


def test_too_high_a_gain_h_gets_a_lower_h_as_its_fix(design):
    """A well-conditioned design flown at a needlessly high h: lowering h is the fix."""
    book = ModeBook(design, h=2000.0)
    msg = book.period_problem(_fields(book), 0.02)
    assert msg.startswith("the largest stable control period is ")
    assert "at h = 2e+03" in msg and "20 ms (50 Hz)" in msg
    assert "a faster control rate is no fix" in msg
    lower = float(msg.split("set control.h to ")[1].split()[0])
    assert ModeBook(design, h=lower).period_problem(_fields(book), 0.02) is None
