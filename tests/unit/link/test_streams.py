"""Stream requests confirmed by the telemetry (link/streams.py), on synthetic arrival times,
and against the fake vehicle over UDP (its ACKs of SET_MESSAGE_INTERVAL lost)."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from swarmctl.link.streams import MAX_TRIES, QUIET, SETTLE, StreamRequests, interval_us
from tests.helpers import free_udp_port
from tests.unit.link.fake_vehicle import FakeVehicle
from tests.unit.link.test_vehicle import _vehicle

POS, ESS, ATT = 33, 245, 30


def _feed(r: StreamRequests, mid: int, t0: float, t1: float, hz: float) -> None:
    t = t0
    while t < t1:
        r.heard(mid, t)
        t += 1.0 / hz


def test_all_requests_go_out_at_once_and_a_fast_stream_needs_its_rate() -> None:
    r = StreamRequests()
    r.want({POS: 50.0, ESS: 2.0, ATT: 0.0})
    assert sorted(r.due(0.0)) == [(ATT, -1.0), (POS, 20000.0), (ESS, 500000.0)]
    assert r.due(0.01) == []  # nothing again before its retry time
    _feed(r, POS, 0.0, SETTLE + 0.2, 10.0)  # the old 10 Hz default: not what was asked
    assert POS in r.pending
    _feed(r, POS, 0.2, 0.3, 50.0)
    assert POS not in r.pending and r.confirmed()[POS]
    r.heard(ESS, SETTLE + 0.01)  # a slow stream: being there is enough
    assert r.confirmed()[ESS]
    assert r.due(SETTLE + QUIET + 0.01) == []  # quiet since the request: off confirmed
    assert r.confirmed() == {POS: True, ESS: True, ATT: True} and not r.pending


def test_a_lost_off_request_is_sent_again_when_the_stream_goes_on() -> None:
    r = StreamRequests()
    r.want({ATT: 0.0})
    r.due(0.0)
    r.heard(ATT, 0.05)  # already under way when the request went out: ignored
    assert r.due(SETTLE + QUIET + 0.01) == [] and r.confirmed()[ATT]
    r.heard(ATT, 2.0)  # the request was lost after all (or the vehicle restored its default)
    assert ATT in r.pending and r.due(2.0) == [(ATT, -1.0)] and r.resent == 1


def test_a_request_the_vehicle_never_carries_out_is_given_up() -> None:
    r = StreamRequests()
    r.want({POS: 50.0})
    t, sent = 0.0, 0
    while r.pending and t < 60:
        sent += len(r.due(t))
        _feed(r, POS, t, t + 0.1, 10.0)
        t += 0.1
    assert sent == MAX_TRIES and not r.confirmed()[POS]
    r.heard(POS, t + 1)
    assert not r.pending  # given up: not sent again


def test_interval_units() -> None:
    assert interval_us(50.0) == 20000.0 and interval_us(0.0) == -1.0


def test_rates_confirmed_by_the_telemetry_when_every_ack_is_lost() -> None:
    port = free_udp_port()
    with FakeVehicle(port, lose_acks=frozenset({mav.MAV_CMD_SET_MESSAGE_INTERVAL})) as fake:
        v = _vehicle(port)
        try:
            v.wait_heartbeat()
            got = v.request_telemetry(25.0)
            assert got["GLOBAL_POSITION_INT"] and got["EXTENDED_SYS_STATE"], got
            assert got["LOCAL_POSITION_NED"], got  # off, quiet since
            assert fake.intervals[33] == pytest.approx(0.04)
            assert fake.intervals[32] == float("inf")
            v.landed_state_stream(False)
            v.wait_until(lambda: not v.streams.pending, 3.0, "ESS off")
            assert fake.intervals[245] == float("inf")
        finally:
            v.close()
