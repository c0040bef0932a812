"""GCS mode resolution and refusal, parameter parsing and the aligned activation time."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarmctl.modes import ModeBook, ModeError, activation_time, parse_params

REF = [[-1, 1], [0, 1], [1, 1], [2, 0], [1, -1], [0, -1], [-1, -1], [-2, 0]]
DESIGN = {
    "dimension": 2, "n": 8, "reference": REF,
    "modes": {"spin": {"T": [[0, -0.5], [0.5, 0]], "t": [0, 0], "kind": "kappa"},
              "consensus": {"T": [[-1, 1], [-1, -1]], "t": [0, 0], "kind": "preset"}},
    "gain": {"h": 1.0},
}


def test_form_is_the_zero_field_and_file_modes_are_used_as_designed():
    book = ModeBook(DESIGN, kappa=0.5)
    f = book.resolve("form")
    assert f.T == ((0.0, 0.0), (0.0, 0.0)) and f.t == (0.0, 0.0)
    spin = book.resolve("spin")
    assert np.allclose(spin.T, 0.5 * np.array([[0, -0.5], [0.5, 0]]))  # overall kappa applied
    assert np.allclose(book.resolve("spin", kappa=2.0).T, [[0, -1], [1, 0]])
    assert np.allclose(book.resolve("spin", {"kappa": 1.0}).T, [[0, -0.5], [0.5, 0]])


def test_escort_keeps_the_escorted_agent_still():
    book = ModeBook(DESIGN)
    f = book.resolve("escort", {"agent": 2, "omega": 0.3})
    centred = np.array(REF, float) - np.mean(REF, axis=0)
    v = f.velocity(centred)
    assert np.allclose(v[1], 0.0)  # agent 2 stops
    assert np.linalg.norm(v[3]) > 0.1
    assert np.allclose(np.asarray(f.T), [[0, -0.3], [0.3, 0]])


def test_preset_parameters_override_the_file_mode():
    book = ModeBook(DESIGN)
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
def test_refusals_say_what_and_how(name, params, words):
    with pytest.raises(ModeError) as info:
        ModeBook(DESIGN).resolve(name, params)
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


@pytest.fixture(scope="module")
def real_design():
    from tests.e2e._swarm_design import PAPER8, e1_available, stand_in_design

    if e1_available():
        from swarmctl.launch import compute_design

        return compute_design(PAPER8)
    return stand_in_design()


def test_stability_from_the_rows_matches_the_design(real_design):
    from swarmctl.modes import Field, off_shape_abscissa

    h = float(real_design["gain"]["h"])
    per_mode = real_design["gain"].get("per_mode", {})
    cache: dict = {}
    for name, spec in real_design["modes"].items():
        f = Field(name, tuple(map(tuple, spec["T"])), tuple(spec["t"]))
        a = off_shape_abscissa(real_design, h, f, cache)
        assert a < 0, name  # the design's h keeps every file mode
        if name in per_mode:
            assert a == pytest.approx(per_mode[name]["off_shape_abscissa"], rel=1e-6, abs=1e-9)


def test_unstable_parameters_are_refused_at_the_flown_h(real_design):
    book = ModeBook(real_design, 1.0, h=1.0)
    book.resolve("consensus", {"rate": 0.05})
    with pytest.raises(ModeError) as info:
        book.resolve("consensus", {"rate": 200.0})
    msg = str(info.value)
    assert "unstable" in msg and "h = 1" in msg and "rate=200" in msg and "raise control.h" in msg
