"""The GCS's estimate of an agent's clock offset from its statuses (swarmctl/clockwatch.py)."""

from __future__ import annotations

from swarmctl.clockwatch import ClockWatch


def _feed(w: ClockWatch, offset: float, delays) -> list[str]:
    said = []
    for k, d in enumerate(delays):
        rx = 100.0 + k
        verdict = w.offer(rx - d + offset, rx)
        if verdict:
            said.append(verdict)
    return said


def test_an_agent_ahead_by_more_than_the_margin_is_reported_once():
    w = ClockWatch(margin=0.3)
    assert _feed(w, 0.45, [0.002, 0.01, 0.003, 0.2, 0.004, 0.002]) == ["off"]
    assert abs(w.offset - 0.448) < 1e-9 and w.off


def test_behind_counts_too_and_small_offsets_do_not():
    assert _feed(ClockWatch(margin=0.3), -0.5, [0.002] * 4) == ["off"]
    w = ClockWatch(margin=0.3)
    assert _feed(w, 0.2, [0.002] * 6) == [] and not w.off


def test_a_burst_of_delayed_statuses_raises_no_false_report():
    # a link back after a cut: the queued statuses arrive seconds late, the fresh ones not
    w = ClockWatch(margin=0.3)
    assert _feed(w, 0.0, [0.002, 0.003, 4.0, 3.0, 2.0, 1.0, 0.002]) == []


def test_too_few_samples_say_nothing_and_a_fixed_clock_clears_the_report():
    w = ClockWatch(margin=0.3)
    assert _feed(w, 1.0, [0.0, 0.0]) == [] and w.offset is None
    assert _feed(w, 1.0, [0.0]) == ["off"]
    assert _feed(w, 0.0, [0.0] * 5) == ["ok"] and not w.off


def test_a_backlog_delivered_at_once_is_no_evidence():
    # the receiver stalled for 8 s: five statuses sent 2 s apart arrive within 0.1 s
    w = ClockWatch(margin=0.3)
    said = [w.offer(100.0 + 2 * k, 108.5 + 0.02 * k) for k in range(5)]
    assert said == [None] * 5 and w.offset is None and not w.off
