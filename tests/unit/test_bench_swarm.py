"""The swarm benchmark's end-to-end latency: the agents' CSVs joined on the shared clock."""

from __future__ import annotations

import numpy as np
import pytest

from swarmctl.bench.swarm import airborne_min_separation, avoidance_costs, end_to_end_latency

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


def _near(t, pub, rx, avoid):
    return {"t": np.array(t, float), "near_pub": np.array(pub, float),
            "near_rx": np.array(rx, float), "avoid": np.array(avoid, float)}


def test_proximity_traffic_is_the_running_counts_over_the_window_per_agent() -> None:
    csvs = {  # running counts: take-off (before t_a = 1) is left out
        1: _near([0.0, 1.0, 2.0, 3.0], [50, 60, 70, 80], [500, 600, 650, 700], [0, 1, 1, 0]),
        2: _near([0.0, 1.0, 2.0, 3.0], [0, 10, 30, 50], [0, 100, 200, 300], [0, 0, 0, 0]),
        3: {"t": np.array([0.0, 1.0, 2.0, 3.0])},  # filter off: no proximity columns, not counted
    }
    got = avoidance_costs(csvs, t_a=1.0, t_b=3.0)
    # agent 1: 20 pub, 100 rx, 2 of 3 ticks filtered; agent 2: 40 pub, 200 rx, none; 2 s
    assert got == {"near_pub_per_s": 15.0, "near_rx_per_s": 75.0, "filtered_pct": 33.33}
    assert avoidance_costs({3: csvs[3]}, 1.0, 3.0) == {
        "near_pub_per_s": 0.0, "near_rx_per_s": 0.0, "filtered_pct": 0.0}


def test_min_separation_counts_airborne_vehicles_only() -> None:
    P = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [5.0, 0.0, 3.0], [6.5, 0.0, 3.0]])
    assert airborne_min_separation(P) == pytest.approx(1.5)
    assert airborne_min_separation(P[:3]) == float("inf")
def test_cpu_per_tick_from_thread_readings_and_the_capacity_it_implies(monkeypatch) -> None:
    from swarmctl.bench import swarm
    from swarmctl.bench.host import calibration, cpu_between, thread_cpu

    s = swarm._Sampler.__new__(swarm._Sampler)
    s.pids = {"agent-1": 10, "agent-2": 20}
    s.threads = [(100.0, {"agent-1": {10: 1.0, 11: 0.5}, "agent-2": {20: 2.0}}),
                 (110.0, {"agent-1": {10: 1.2, 11: 0.6, 12: 0.1}, "agent-2": {20: 2.2}}),
                 (130.0, {"agent-1": {10: 9.0}, "agent-2": {20: 9.0}})]  # after t_b: unused
    csvs = {i: {"t": np.arange(95.0, 115.0, 0.02)} for i in (1, 2)}  # 500 ticks each in window
    monkeypatch.setattr(swarm, "usable_cores", lambda: 2)
    got = swarm.cpu_per_tick(s, csvs, t_b=120.0)
    assert got["cpu_tick_ms"] == pytest.approx(0.6 / 1000 * 1e3)
    assert got["cpu_tick_main_ms"] == pytest.approx(0.4 / 1000 * 1e3)
    assert got["capacity_ticks_s"] == pytest.approx(2 / 0.0006, rel=1e-3)
    assert cpu_between(10, {10: 1.0}, {10: 1.5, 11: 0.25}) == (0.5, 0.25)
    import os
    assert os.getpid() in thread_cpu(os.getpid())
    cal = calibration(repeats=1)
    assert cal["reference_ms"] > 0 and cal["cores"] >= 1 and cal["cpu_model"]
