"""The design document (swarmctl/formation/document.py): the JSON round trip on random and shipped
designs, validation that names the field, the stability checks from the agents' rows against an
independent rebuild of the matrices, and the one resolver of mode names."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmctl.formation.design import design_formation
from swarmctl.formation.document import FORM, Design
from swarmctl.formation.errors import DesignError, FormationError
from swarmctl.formation.motion import AffineField
from swarmctl.formation.stability import largest_root
from tests.unit.formation import gen

SHIPPED = ["paper8", "zhao8", "cage3d"]  # gain route, PSD route, 3D


@pytest.fixture(scope="module", params=SHIPPED)
def shipped(request):
    return getattr(gen, request.param)()


def _random_design(seed: int, n: int, m: int) -> Design:
    """A design of a random generic framework (complete graph: always universally rigid)."""
    points = gen.random_points(seed, n, m)
    return design_formation(gen.config_of(points, gen.complete_edges(n), name=f"r{seed}")).document


random_designs = st.builds(_random_design, st.integers(0, 10_000), st.integers(5, 8),
                           st.sampled_from([2, 3]))


def _field(data, m: int, bound: float = 2.0) -> AffineField:
    vals = st.lists(st.floats(-bound, bound), min_size=m * m + m, max_size=m * m + m)
    x = np.array(data.draw(vals))
    return AffineField(x[m:].reshape(m, m), x[:m])


# ---------------------------------------------------------------------------------- round trip
def _through_json(d: Design) -> Design:
    return Design.from_json(json.loads(json.dumps(d.to_json(), allow_nan=False)), "<test>")


@settings(max_examples=12, deadline=None)
@given(random_designs)
def test_json_round_trip_of_random_designs(d: Design) -> None:
    back = Design.from_json(d.to_json(), "<test>")
    assert back == d
    assert _through_json(d) == d  # through strict JSON text
    assert back.to_json() == d.to_json()


def test_json_round_trip_of_the_shipped_designs(shipped) -> None:
    d = shipped.document
    assert _through_json(d) == d
    assert d.to_json() == shipped.to_json()
    # the derived fields say what the design step computed
    j = d.to_json()
    assert j["control_period_max"] == pytest.approx(shipped.control_period_max, rel=1e-12)
    assert max(r["mu_residual"] for r in j["agents"]) == pytest.approx(
        float(shipped.mu.residual.max()), abs=1e-15)
    assert j["stress"]["ratio"] == pytest.approx(shipped.stress.ratio, rel=1e-12)
    assert d.agents[0] == shipped.agent_row(1) and len(d.agents) == shipped.n


def test_a_changed_design_is_not_equal() -> None:
    d = gen.zhao8().document
    j = d.to_json()
    j["agents"][3]["weights"][0] += 1e-12
    assert Design.from_json(j, "<test>") != d
    j = d.to_json()
    j["modes"]["rotate"]["T"][0][1] += 1e-12
    assert Design.from_json(j, "<test>") != d


def test_non_finite_numbers_are_written_as_null_and_read_back() -> None:
    d = gen.zhao8().document
    j = d.to_json()
    j["gain"]["per_mode"]["hold"]["theorem_bound"] = None  # inf: no Lyapunov bound
    back = Design.from_json(j, "<test>")
    assert back.per_mode["hold"].theorem_bound == float("inf")
    assert back.to_json()["gain"]["per_mode"]["hold"]["theorem_bound"] is None
    json.dumps(back.to_json(), allow_nan=False)  # strict JSON


# ---------------------------------------------------------------------------------- validation
def _doc() -> dict:
    return copy.deepcopy(gen.zhao8().document.to_json())


def _set(path: str, value):
    def change(j):
        *head, last = path.split(".")
        for k in head:
            j = j[int(k)] if isinstance(j, list) else j[k]
        if value is KeyError:
            del j[last]
        else:
            j[int(last) if isinstance(j, list) else last] = value
    return change


@pytest.mark.parametrize("change, words", [
    (_set("schema", "swarmctl.design/0"), ["d.json: schema: 'swarmctl.design/0' is not",
                                           "regenerate it with `swarmctl design"]),
    (_set("agents", KeyError), ["d.json: agents: missing; regenerate"]),
    (_set("dimension", 4), ["d.json: dimension: must be 2 or 3, got 4"]),
    (_set("n", 9), ["d.json: n: is 9 but `reference` has 8 agents"]),
    (_set("reference.2", [1.0]), ["reference[2] (agent 3): has 1 entries, expected 2"]),
    (_set("edges.0", [1, 1]), ["edges[0]: [1, 1] is not a pair of two different agents 1..8"]),
    (_set("edges.1", [1, 2]), ["edges[1]: duplicate edge [1, 2]"]),
    (_set("stress.weights", [0.1] * 14), ["stress.weights: has 14 entries, expected 15 (one "
                                          "per edge)"]),
    (_set("stress.route", "auto"), ["stress.route: unknown value 'auto' (expected psd, gain)"]),
    (_set("gain.h", -1.0), ["d.json: gain.h: must be > 0, got -1.0"]),
    (_set("gain.h", float("nan")), ["gain.h: must be a finite number"]),
    (_set("modes.rotate.T", [[0, 1]]), ["modes.rotate.T: has 1 entries, expected 2 (2 x 2)"]),
    (_set("modes.rotate.kind", "magic"), ["modes.rotate.kind: unknown value 'magic'"]),
    (_set("gain.per_mode.hold.on_shape_eigenvalues", [[0, 0]]),
     ["gain.per_mode.hold.on_shape_eigenvalues: has 1 entries, expected 3"]),
    (_set("agents.2.k", "one"), ["d.json: agents[2] (agent 3).k must be a finite number"]),
    (_set("agents.2.mu.E12", [0.0]), ["agents[2] (agent 3).mu.E12 must be a list of"]),
    (_set("agents.2.id", 4), ["agents[2] (agent 4).id: agent 3's row must come at position 2"]),
    (_set("agents.2.neighbours", [1, 5, 7]), ["agents[2] (agent 3).neighbours: [1, 5, 7] are not "
                                              "the agent's neighbours in `edges` ([1, 5, 6])"]),
    (_set("agents.0.neighbours", [2, 3, 4, 6]), ["are not the agent's neighbours in `edges` "
                                                 "([2, 3, 4, 5])"]),
    (_set("basis", ["t2", "t1", "E11", "E12", "E21", "E22"]), ["basis: ", "not this version's"]),
])
def test_from_json_names_the_field_and_the_fix(change, words) -> None:
    j = _doc()
    change(j)
    with pytest.raises(DesignError) as info:
        Design.from_json(j, "d.json")
    for w in words:
        assert w in str(info.value), (w, str(info.value))


def test_from_json_refuses_what_is_not_a_document() -> None:
    for raw in ([], "design", None):
        with pytest.raises(DesignError, match="d.json: a design document must be a JSON object"):
            Design.from_json(raw, "d.json")


def test_unknown_fields_are_ignored_for_later_versions() -> None:
    j = _doc()
    j["new_field"] = {"anything": 1}
    j["agents"][0]["new_row_field"] = 2
    assert Design.from_json(j, "d.json") == gen.zhao8().document


# ---------------------------------------------------------------------------------- stability
def _old_row_abscissa(design: dict, h: float, T, t) -> float:
    """The ground station's former check, kept here as an independent oracle: K L and the basis
    Lmu rebuilt from the JSON rows, U_perp from a QR of [p*, 1] as written (not centred)."""
    n = int(design["n"])
    KL = np.zeros((n, n))
    basis: dict[str, np.ndarray] = {}
    for row in design["agents"]:
        i = int(row["id"]) - 1
        for k, j in enumerate(row["neighbours"]):
            KL[i, j - 1] -= row["k"] * row["weights"][k]
            KL[i, i] += row["k"] * row["weights"][k]
            for name, values in row["mu"].items():
                M = basis.setdefault(name, np.zeros((n, n)))
                M[i, j - 1] -= values[k]
                M[i, i] += values[k]
    ref = np.asarray(design["reference"], dtype=float)
    pbar = np.hstack([ref, np.ones((ref.shape[0], 1))])
    q, _ = np.linalg.qr(pbar, mode="complete")
    U = q[:, pbar.shape[1]:]
    m = len(t)
    A = -h * KL
    for a in range(m):
        A = A + t[a] * basis[f"t{a + 1}"]
        for b in range(m):
            A = A + T[a][b] * basis[f"E{a + 1}{b + 1}"]
    return float(np.linalg.eigvals(U.T @ A @ U).real.max())


@settings(max_examples=15, deadline=None)
@given(random_designs, st.floats(0.01, 50.0), st.data())
def test_stability_from_the_rows_agrees_with_the_old_rebuild(d: Design, h: float, data) -> None:
    f = _field(data, d.dimension)
    new = d.off_shape_abscissa(f, h)
    old = _old_row_abscissa(d.to_json(), h, f.T.tolist(), f.t.tolist())
    scale = 1.0 + h * d.stress.lambda_max + np.abs(d.lmu(f)).max()
    assert new == pytest.approx(old, abs=1e-9 * scale)


def test_stability_from_the_rows_is_the_designs_own(shipped) -> None:
    d = shipped.document
    for name, mode in d.modes.items():
        a = d.off_shape_abscissa(mode.field, d.h)
        assert a < 0, name  # the design's h keeps every file mode
        assert a == pytest.approx(shipped.per_mode[name].off_shape_abscissa, rel=1e-6, abs=1e-9)
        assert a == pytest.approx(_old_row_abscissa(d.to_json(), d.h, mode.field.T.tolist(),
                                                    mode.field.t.tolist()), rel=1e-9, abs=1e-12)
        assert d.max_period(mode.field, d.h) == pytest.approx(d.per_mode[name].max_period,
                                                              rel=1e-6)
        assert d.h_critical(mode.field) == pytest.approx(d.per_mode[name].h_critical, rel=1e-4,
                                                         abs=1e-9)
    # and the rows' K L is the design's
    assert np.allclose(d.KL, shipped.KL, atol=1e-14)


def test_h_for_decay_is_where_the_abscissa_reaches_minus_the_rate() -> None:
    d = gen.zhao8().document
    zero = AffineField.zero(2)
    h = d.h_for_decay(zero, 0.1)
    assert h == pytest.approx(0.1 / d.stress.margin, rel=1e-4)  # -h K L alone: decay h margin
    assert d.off_shape_abscissa(zero, h) == pytest.approx(-0.1, rel=1e-4)
    f = d.modes["coverage"].field
    Ak, M = d.off_shape_blocks(f)
    assert d.h_critical(f) == pytest.approx(largest_root(Ak, M))


# ---------------------------------------------------------------------------------- mode names
def test_one_resolver_for_every_mode_name() -> None:
    d = gen.zhao8().document
    assert d.mode_field(FORM) == AffineField.zero(2)
    assert d.mode_field("rotate") == d.modes["rotate"].field  # as designed
    assert d.mode_field("r", {"rate": 0.5}) == AffineField(np.array([[0, -0.5], [0.5, 0]]),
                                                           np.zeros(2))
    esc = d.mode_field("escort", {"agent": 4, "omega": 0.2})  # the file's escort, re-set
    assert np.allclose(esc.velocity(d.centred)[3], 0)
    names = d.mode_names()
    assert names[0] == FORM and names[1:9] == list(d.modes) and "E12" in names
    with pytest.raises(FormationError, match="unknown mode 'warp'; known modes: form, consensus"):
        d.mode_field("warp")


def test_a_design_document_is_immutable() -> None:
    d = gen.zhao8().document
    with pytest.raises(AttributeError):
        d.h = 2.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        d.modes["new"] = d.modes["hold"]  # type: ignore[index]
    with pytest.raises(ValueError):
        d.modes["rotate"].field.T[0, 0] = 1.0
