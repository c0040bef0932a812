"""Requested streams are phase-aligned to the UNIX clock (one batch per stream, fresh positions)."""

from __future__ import annotations

import math

import pytest

from sim.server import ALIGN_LEAD, aligned_due


@pytest.mark.parametrize("interval", [0.02, 0.05, 0.1, 1.0])
@pytest.mark.parametrize("now", [1797171300.0, 1797171300.0137, 1797171301.999])
def test_first_send_is_lead_before_a_multiple_of_the_interval(interval, now):
    mono = 500.0
    due = aligned_due(interval, now, mono)
    assert mono <= due < mono + interval
    unix_at_due = now + (due - mono)
    phase = (unix_at_due + ALIGN_LEAD) % interval
    assert min(phase, interval - phase) < 1e-6


def test_vehicles_asking_at_different_times_share_the_send_instants():
    a = aligned_due(0.05, 1000.003, 10.003)
    b = aligned_due(0.05, 1000.031, 10.031)  # 28 ms later, same clocks
    assert abs((b - a) % 0.05) < 1e-9 or abs((b - a) % 0.05 - 0.05) < 1e-9
    assert aligned_due(math.inf, 1000.0, 10.0) == math.inf
