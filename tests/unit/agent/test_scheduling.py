"""Real-time levels of a tick and the overload watch (the OS side of the agent)."""

from __future__ import annotations

import os
import threading

import pytest

from swarmctl.agent.scheduling import OverloadWatch, PublishFirst
from swarmctl.threads import realtime_refusal


def test_overload_watch_leaves_real_time_only_when_ticks_are_missed_windows_running() -> None:
    P = 0.05
    # a start 0.12 s late skips the ticks due at +0, +0.05 and +0.10: 3 due, 3 missed
    assert OverloadWatch(window=3, limit=0.5, sustain=1).tick(0.12, P) == (
        "3 of the last 3 ticks missed (started over a period late), over 50% in 1 window running")
    w = OverloadWatch(window=20, limit=0.25, sustain=2)
    # late on every tick but never by a whole period (the last to wake under round robin): stays
    assert all(w.tick(0.049, P) is None for _ in range(100))
    # one window with 12 of 20 due ticks missed (4 starts 0.12 s late), then good ones: stays
    bad = [0.12] * 4 + [0.001] * 8
    assert all(w.tick(x, P) is None for x in bad + [0.001] * 40)
    # two such windows running: leaves, and says so on the tick that ends the second
    said = [w.tick(x, P) for x in bad + bad]
    assert said[:-1] == [None] * (len(said) - 1)
    assert said[-1] == ("12 of the last 20 ticks missed (started over a period late), over 25% "
                        "in 2 windows running")
    # at the limit (5 of 20 missed) is not over it
    w = OverloadWatch(window=20, limit=0.25, sustain=1)
    assert [w.tick(x, P) for x in [0.12, 0.07] + [0.001] * 15][-1] is None


def test_publish_first_puts_the_other_threads_above_and_toggles_the_main_thread() -> None:
    if realtime_refusal() is not None:
        pytest.skip("this host refuses real-time scheduling")
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    stop, ready = threading.Event(), threading.Event()
    tids: list[int] = []

    def helper() -> None:  # stands for Zenoh's receive thread
        tids.append(threading.get_native_id())
        ready.set()
        stop.wait(5)

    th = threading.Thread(target=helper)
    th.start()
    ready.wait(5)
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(1))  # what the launcher does
        first = PublishFirst(os.sched_getparam(0).sched_priority)
        assert os.sched_getparam(tids[0]).sched_priority == 2
        assert os.sched_getscheduler(tids[0]) == os.SCHED_RR
        assert os.sched_getparam(0).sched_priority == 1  # unchanged until the tick says so
        first.publishing()
        assert os.sched_getparam(0).sched_priority == 2
        first.computing()
        assert os.sched_getparam(0).sched_priority == 1
    finally:
        stop.set()
        th.join()
        os.sched_setscheduler(0, *before)
