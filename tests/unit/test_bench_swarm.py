"""The swarm benchmark's end-to-end latency: the agents' CSVs joined on the shared clock."""

from __future__ import annotations

import numpy as np
import pytest

from swarmctl.bench.swarm import end_to_end_latency

P = 0.05


def _csv(ticks, published, sent, **ages):
    k = np.array(ticks, float)
    out = {"t": k * P, "tick": k, "published": np.array(published), "sent": np.array(sent)}
    out.update({name: np.array(v, float) for name, v in ages.items()})
    return out


def test_sent_minus_the_publication_of_the_newest_state_used() -> None:
    csvs = {
        # agent 1 used agent 2's state of the same tick: sample age = sent offset
        1: _csv([9, 10], [0.001, 0.002], [0.005, 0.006], age_2=[0.005, 0.006]),
        # agent 2 at tick 10 used agent 1's state of tick 9 (one period older)
        2: _csv([9, 10], [0.003, 0.004], [0.008, 0.010], age_1=[0.008, 0.060]),
    }
    got = end_to_end_latency(csvs, P, t_a=10 * P, t_b=10 * P)
    assert sorted(got) == pytest.approx([0.006 - 0.004, 0.010 + P - 0.001])
    # a neighbour with no row for the sample's tick (not in its CSV) is left out, never guessed
    csvs[2]["tick"] = csvs[2]["tick"] + 100
    assert len(end_to_end_latency(csvs, P, 10 * P, 10 * P)) == 0
    csvs[1].pop("age_2")
    assert len(end_to_end_latency({1: csvs[1]}, P, 10 * P, 10 * P)) == 0
