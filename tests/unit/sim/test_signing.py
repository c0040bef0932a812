"""The emulator-side signing rules (sim/signing.py) on real frames built by pymavlink."""

from __future__ import annotations

import hashlib
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.signing import (
    ACCEPT_UNSIGNED,
    NEW_STREAM_WINDOW,
    VehicleSigning,
    Verdict,
    parse,
    signing_timestamp,
)

KEY = hashlib.sha256(b"vehicle-3-passphrase").digest()


def _mav(key: bytes | None = None, link_id: int = 0, timestamp: int | None = None,
         sysid: int = 255, compid: int = 191):
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        m.signing.secret_key, m.signing.sign_outgoing = key, True
        m.signing.link_id = link_id
        m.signing.timestamp = signing_timestamp(time.time()) if timestamp is None else timestamp
    return m


def _land(m) -> bytes:
    return bytes(m.command_long_encode(3, 1, mav.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
                 .pack(m))


def test_parse_reads_what_signing_needs() -> None:
    m = _mav(KEY, link_id=7, timestamp=123456)
    h = parse(_land(m))
    assert (h.version, h.msgid, h.sysid, h.compid, h.signed, h.link_id, h.timestamp) == (
        2, mav.MAVLINK_MSG_ID_COMMAND_LONG, 255, 191, True, 7, 123456)
    assert parse(b"\xfd\x09garbage") is None
    assert parse(_land(_mav())).signed is False


def test_a_vehicle_without_a_key_accepts_everything() -> None:
    assert VehicleSigning().check(_land(_mav())) is Verdict.UNSIGNED_ALLOWED


def test_signed_accepted_unsigned_and_other_keys_dropped() -> None:
    v = VehicleSigning(KEY)
    assert v.check(_land(_mav(KEY))) is Verdict.SIGNED
    assert v.check(_land(_mav())) is Verdict.UNSIGNED
    assert v.check(_land(_mav(hashlib.sha256(b"other").digest()))) is Verdict.BAD_SIGNATURE
    m1 = bytes(_mav().command_long_encode(3, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0).pack(
        _mav(), force_mavlink1=True))
    assert v.check(m1) is Verdict.UNSIGNED
    assert v.counts == {"signed": 1, "unsigned": 2, "bad signature": 1}


def test_a_replayed_frame_is_dropped_per_stream() -> None:
    v = VehicleSigning(KEY)
    m = _mav(KEY, link_id=0)
    first, second = _land(m), _land(m)
    assert v.check(first) is Verdict.SIGNED and v.check(second) is Verdict.SIGNED
    assert v.check(first) is Verdict.REPLAY and v.check(second) is Verdict.REPLAY
    other_link = _mav(KEY, link_id=1, timestamp=parse(first).timestamp)  # another stream
    assert v.check(_land(other_link)) is Verdict.SIGNED


def test_a_new_stream_over_a_minute_old_is_dropped() -> None:
    v = VehicleSigning(KEY)
    old = _mav(KEY, timestamp=v.timestamp - NEW_STREAM_WINDOW - 10)
    assert v.check(_land(old)) is Verdict.OLD_STREAM


def test_a_forged_future_timestamp_does_not_advance_the_stream() -> None:
    v = VehicleSigning(KEY)
    m = _mav(KEY)
    assert v.check(_land(m)) is Verdict.SIGNED
    forged = bytearray(_land(_mav(KEY, timestamp=(1 << 48) - 2)))
    forged[-1] ^= 0xFF
    assert v.check(bytes(forged)) is Verdict.BAD_SIGNATURE
    assert v.check(_land(m)) is Verdict.SIGNED  # the genuine stream goes on


def test_radio_status_is_the_only_unsigned_message_accepted() -> None:
    v = VehicleSigning(KEY)
    radio = _mav(sysid=51, compid=68)
    frame = bytes(radio.radio_status_encode(200, 190, 90, 10, 12, 0, 0).pack(radio))
    assert parse(frame).msgid in ACCEPT_UNSIGNED
    assert v.check(frame) is Verdict.UNSIGNED_ALLOWED
    hb = bytes(radio.heartbeat_encode(6, 8, 0, 0, 0).pack(radio))
    assert v.check(hb) is Verdict.UNSIGNED


def test_a_trusted_channel_accepts_unsigned_and_may_set_the_key() -> None:
    v = VehicleSigning(KEY)
    verdict = v.check(_land(_mav()), trusted=True)
    assert verdict is Verdict.UNSIGNED_ALLOWED
    new = hashlib.sha256(b"new").digest()
    assert v.setup_signing(new, signing_timestamp(time.time()), verdict, trusted=True)
    assert v.check(_land(_mav(new))) is Verdict.SIGNED


def test_setup_signing_from_an_unproven_sender_is_ignored() -> None:
    v = VehicleSigning(KEY)
    verdict = v.check(_land(_mav()))
    assert not v.setup_signing(bytes(32), 0, verdict, trusted=False)
    assert v.key == KEY
    signed = v.check(_land(_mav(KEY)))
    assert v.setup_signing(bytes(32), 0, signed, trusted=False)  # signed with the key: disable
    assert not v.enabled


def test_the_key_must_be_32_bytes() -> None:
    with pytest.raises(ValueError):
        VehicleSigning(b"short")


@given(st.binary(min_size=0, max_size=80))
def test_any_bytes_get_a_verdict_never_an_exception(data: bytes) -> None:
    assert not VehicleSigning(KEY).check(data).accepted or parse(data) is not None
