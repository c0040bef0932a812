"""One agent's row of the design (swarmctl/formation/row.py): validation names the field, round
trip, and the basis names."""

from __future__ import annotations

import pytest

from swarmctl.formation.errors import DesignError
from swarmctl.formation.row import AgentRow, basis_names
from tests.e2e.test_agent_support import SQUARE, SQUARE_EDGES, SQUARE_W, design_rows


@pytest.mark.parametrize("mutate, match", [
    (lambda r: r.pop("k"), "k is missing"),
    (lambda r: r.update(k=0), "zero gain"),
    (lambda r: r.update(neighbours=[2, 2, 3]), "repeats"),
    (lambda r: r.update(weights=[1.0]), "list of 3 numbers"),
    (lambda r: r["mu"].pop("E12"), "missing"),
    (lambda r: r["mu"].update(t1=[0, float("nan"), 0]), "finite"),
    (lambda r: r.update(id=0), "1..65535"),
])
def test_row_validation_names_the_field(mutate, match) -> None:
    row = design_rows(SQUARE, SQUARE_EDGES, SQUARE_W)[0]
    mutate(row)
    with pytest.raises(DesignError, match=match) as info:
        AgentRow.from_dict(row, 2, where="settings.json: field 'row'")
    assert str(info.value).startswith("settings.json: field 'row'")


def test_row_round_trip() -> None:
    row = design_rows(SQUARE, SQUARE_EDGES, SQUARE_W)[2]
    r = AgentRow.from_dict(row, 2)
    assert AgentRow.from_dict(r.to_dict(), 2) == r and r.dimension == 2


def test_basis_names_are_translations_then_T_row_major() -> None:
    assert basis_names(2) == ["t1", "t2", "E11", "E12", "E21", "E22"]
    assert len(basis_names(3)) == 3 + 9 and basis_names(3)[3:6] == ["E11", "E12", "E13"]


def test_the_control_law_raises_the_rows_error_type() -> None:
    """control.py is in the mathematics layer: its ControlError is the layer's DesignError, so
    code catching either catches both (agent settings catch ControlError around from_dict)."""
    from swarmctl.control import ControlError, coefficients
    from swarmctl.errors import SwarmctlError

    row = AgentRow.from_dict(design_rows(SQUARE, SQUARE_EDGES, SQUARE_W)[0], 2)
    with pytest.raises(ControlError, match="mode of dimension 3 but the row is 2D"):
        coefficients(row, 1.0, [[0.0] * 3] * 3, [0.0] * 3)
    assert issubclass(ControlError, DesignError) and issubclass(DesignError, SwarmctlError)
