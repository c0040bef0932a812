"""The receive path's budgets on real loopback sockets: shape check, read budget, flooding,
per-sender token buckets, replies to one address."""

from __future__ import annotations

import os
import socket
import time

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim import link
from sim.config import Faults
from sim.link import DelayQueue, Endpoint, whole_frames

ENC = mav.MAVLink(None, 255, 190)


def frame(v1=False):
    return mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(ENC, force_mavlink1=v1)


def endpoint():
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    ep = Endpoint(1, "offboard", 0, client.getsockname()[1], Faults(), np.random.default_rng(),
                  DelayQueue())
    return ep, client


def test_whole_frames_reads_headers_only():
    one, old = frame(), frame(v1=True)
    assert whole_frames(one) == 1 and whole_frames(old) == 1
    assert whole_frames(one + old + one) == 3
    assert whole_frames(one[:-1]) == 0 and whole_frames(one + b"\x00") == 0
    assert whole_frames(b"\xfd" * 300) == 0 and whole_frames(b"") == 0


@given(st.binary(max_size=600))
def test_whole_frames_never_raises(data):
    assert whole_frames(data) >= 0


def sender():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def test_read_budget_bounds_the_work_per_tick():
    ep, client = endpoint()
    flooder = sender()
    target = ("127.0.0.1", ep.local_port)
    try:
        for _ in range(100):
            flooder.sendto(frame(), target)
        time.sleep(0.05)
        got = []
        assert ep.receive(lambda m, s: got.append(s.addr), 0) is False   # budget used up
        assert ep.datagrams == len(got) == link.READ_BUDGET              # a burst of 32 passes
        assert ep.receive(lambda m, s: got.append(s.addr), 1) is False
        assert ep.flooding and ep.datagrams == link.READ_BUDGET + link.FLOOD_BUDGET
        for tick in range(2, 40):
            ep.receive(lambda m, s: got.append(s.addr), tick)
        assert len(got) == 100 and ep.receive(lambda m, s: None, 41) and not ep.flooding
    finally:
        flooder.close()
        client.close()
        ep.close()


def test_a_sender_over_its_rate_loses_its_surplus_not_the_others():
    ep, client = endpoint()
    busy, calm = sender(), sender()
    target = ("127.0.0.1", ep.local_port)
    got = []
    try:
        for tick in range(30):
            for _ in range(20):                     # 2000 frames/s, inside the read budget
                busy.sendto(frame(), target)
            calm.sendto(frame(), target)
            time.sleep(0.01)
            ep.receive(lambda m, s: got.append(s.addr), tick)
        from_busy = sum(a == busy.getsockname() for a in got)
        assert sum(a == calm.getsockname() for a in got) == 30            # all served
        assert ep.over_budget == 600 - from_busy > 0
        assert from_busy <= link.SOURCE_BURST + 30 * link.SOURCE_RATE
        assert not ep.flooding
    finally:
        busy.close()
        calm.close()
        client.close()
        ep.close()


def test_garbage_is_counted_and_replies_go_to_one_address():
    ep, client = endpoint()
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    other.settimeout(0.5)
    client.settimeout(0.5)
    target = ("127.0.0.1", ep.local_port)
    try:
        other.sendto(os.urandom(50), target)
        other.sendto(frame()[:-2] + b"\x00\x00", target)                  # bad CRC
        other.sendto(frame(v1=True), target)
        time.sleep(0.05)
        got = []
        ep.receive(lambda m, s: got.append(s), 0)
        assert ep.malformed == 2 and len(got) == 1 and got[0].v1
        ep.add_peer(got[0].addr)
        ep.send(b"to-one", to=got[0].addr)
        assert other.recv(100) == b"to-one"
        ep.send(b"to-all")
        assert client.recv(100) == b"to-all" and other.recv(100) == b"to-all"
    finally:
        other.close()
        client.close()
        ep.close()


def test_a_jittery_link_delays_but_never_reorders():
    """Latency 10 ms + 0..50 ms jitter on frames sent every ms: each arrives 10-60 ms late
    (or, behind a later-drawn earlier one, when that one is due), always in the order sent."""
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    client.settimeout(1.0)
    delays = DelayQueue()
    ep = Endpoint(1, "offboard", 0, client.getsockname()[1], Faults(latency=0.01, jitter=0.05),
                  np.random.default_rng(3), delays)
    try:
        for k in range(60):
            ep.send(mav.MAVLink_heartbeat_message(6, 8, 0, k, 4, 3).pack(ENC))
            time.sleep(0.001)
        while len(delays):
            delays.run_due(time.monotonic())
            time.sleep(0.001)
        got = [mav.MAVLink(None).decode(bytearray(client.recv(4096))).custom_mode
               for _ in range(60)]
    finally:
        ep.close()
        client.close()
    assert got == list(range(60))
