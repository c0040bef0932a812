"""The fast path of the hot messages against pymavlink, the reference: the same bytes out, the
same fields in, and everything else left to pymavlink."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from swarmctl.link.fastpath import decode_position, encode_setpoint, x25
from swarmctl.link.vehicle import _MAVLink

KEY = bytes(range(32))
u8, u16, u32 = st.integers(0, 255), st.integers(0, 65535), st.integers(0, 2**32 - 1)
i32, i16 = st.integers(-2**31, 2**31 - 1), st.integers(-2**15, 2**15 - 1)
f32 = st.floats(width=32, allow_nan=False) | st.sampled_from([0.0, -0.0, math.inf, -1.5])
TS = st.integers(0, 2**48 - 1000)


def _mav(sysid: int = 1, comp: int = 1, key: bytes | None = None, ts: int = 0, link: int = 0):
    m = _MAVLink(None, srcSystem=sysid, srcComponent=comp)
    m.robust_parsing = True
    if key is not None:
        m.signing.secret_key, m.signing.sign_outgoing, m.signing.link_id = key, True, link
        m.signing.timestamp = ts
        m.signing.allow_unsigned_callback = None
    return m


@given(st.binary(max_size=300), u8)
def test_crc_is_pymavlinks_x25_with_crc_extra(data: bytes, extra: int) -> None:
    ref = mav.x25crc(data)
    ref.accumulate(bytes((extra,)))
    assert x25(data, extra) == ref.crc


SETPOINT = st.tuples(u32, u8, u8, u8, u16, *([f32] * 11))


@settings(max_examples=300)
@given(SETPOINT, u8, u8, u8, st.booleans(), TS, u8)
def test_setpoint_bytes_are_pymavlinks(fields, sysid, comp, seq, signed, ts, link) -> None:
    a = _mav(sysid, comp, KEY if signed else None, ts, link)
    b = _mav(sysid, comp, KEY if signed else None, ts, link)
    a.seq = b.seq = seq
    t, ts_, tc, frame, mask, *floats = fields
    ref = a.set_position_target_local_ned_encode(t, ts_, tc, frame, mask, *floats).pack(a)
    assert encode_setpoint(b, t, ts_, tc, frame, mask, *floats) == ref
    assert a.signing.timestamp == b.signing.timestamp  # + 1 per signed frame, like pymavlink
    back = _mav(9, key=KEY if signed else None, ts=0).decode(bytearray(ref))  # and it decodes
    assert (back.target_system, back.type_mask) == (ts_, mask)


POSITION = st.tuples(u32, i32, i32, i32, i32, i16, i16, i16, u16)


@settings(max_examples=300)
@given(POSITION, u8, u8, st.booleans(), TS, u8)
def test_position_fields_are_pymavlinks(fields, sysid, comp, signed, ts, link) -> None:
    tx = _mav(sysid, comp, KEY if signed else None, ts, link)
    frame = tx.global_position_int_encode(*fields).pack(tx)  # zero tails cut: short payloads
    rx_ref, rx = _mav(200, key=KEY if signed else None), _mav(200, key=KEY if signed else None)
    ref = rx_ref.decode(bytearray(frame))
    got = decode_position(frame, rx if signed else None)
    assert got is not None
    names = mav.MAVLink_global_position_int_message.ordered_fieldnames
    assert got == (ref.get_srcSystem(), ref.get_srcComponent(),
                   tuple(getattr(ref, n) for n in names))
    assert rx.signing.stream_timestamps == rx_ref.signing.stream_timestamps  # replay state
    if signed:
        assert decode_position(frame, rx) is None  # a replay: pymavlink decides (and refuses)


def _position_frame(signed: bool = False) -> bytes:
    tx = _mav(3, key=KEY if signed else None, ts=10**12)
    return tx.global_position_int_encode(1, 2, 3, 4, 5, 6, 7, 8, 9).pack(tx)


@given(st.integers(0, 100), u8)
def test_a_corrupt_position_frame_is_left_to_pymavlink(pos: int, value: int) -> None:
    good = _position_frame()
    bad = bytearray(good)
    bad[pos % len(bad)] = value
    if bytes(bad) == good:
        return
    got = decode_position(bytes(bad), None)
    if got is not None:  # only if pymavlink accepts the same bytes with the same fields
        ref = _mav(200).decode(bytearray(bad))
        assert got[2] == tuple(getattr(ref, n) for n in
                               mav.MAVLink_global_position_int_message.ordered_fieldnames)


def test_what_is_not_the_hot_path_is_left_to_pymavlink() -> None:
    m = _mav()
    hb = m.heartbeat_encode(2, 3, 0, 0, 0).pack(m)
    assert decode_position(hb, None) is None
    v1 = mav.MAVLink_global_position_int_message(1, 2, 3, 4, 5, 6, 7, 8, 9).pack(
        m, force_mavlink1=True)
    assert decode_position(v1, None) is None
    good = _position_frame()
    assert decode_position(good[:-1], None) is None and decode_position(good + b"\0", None) is None
    assert decode_position(good, _mav(key=KEY)) is None  # unsigned, signing on
    signed = _position_frame(signed=True)
    assert decode_position(signed, None) is None  # signed, signing off: pymavlink's rules
    assert decode_position(signed, _mav(key=bytes(32))) is None  # another key
    forged = bytearray(signed)
    forged[-1] ^= 1
    assert decode_position(bytes(forged), _mav(key=KEY)) is None
    assert decode_position(signed, _mav(key=KEY)) is not None


def test_the_velocity_setpoint_frame_as_before() -> None:
    m = _mav(255, 190)
    frame = encode_setpoint(m, 5, 1, 1, mav.MAV_FRAME_LOCAL_NED, 3527, 0, 0, 0, 1.0, 2.0, -0.5,
                            0, 0, 0, 0, 0)
    msg = _mav(1).decode(bytearray(frame))
    assert (msg.vx, msg.vy, msg.vz, msg.type_mask) == (1.0, 2.0, -0.5, 3527)
    assert struct.unpack_from("<I", frame, 10)[0] == 5
    with pytest.raises(struct.error):
        encode_setpoint(m, -1, 1, 1, 1, 0, *([0.0] * 11))


def test_the_vehicle_decodes_its_position_on_the_fast_path_and_the_rest_with_pymavlink(
        ) -> None:
    import socket as so

    from swarmctl.link.config import VehicleConfig
    from swarmctl.link.frames import Origin
    from swarmctl.link.vehicle import Vehicle
    from tests.helpers import free_udp_port

    port = free_udp_port()
    v = Vehicle(VehicleConfig(url=f"udpin:127.0.0.1:{port}", sysid=3), Origin())
    tx = _mav(3)
    with so.socket(so.AF_INET, so.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        try:
            s.sendto(tx.heartbeat_encode(2, 3, 0, 0, 0).pack(tx), ("127.0.0.1", port))
            v.wait_until(lambda: v.heartbeats > 0, 2.0, "a heartbeat")  # pymavlink: locks
            calls = []
            real = v.mav.decode
            v.mav.decode = lambda buf: calls.append(1) or real(buf)
            s.sendto(tx.global_position_int_encode(0, 473977420, 85455940, 490000, 0, 100, 0, 0,
                                                   0).pack(tx), ("127.0.0.1", port))
            v.wait_until(lambda: v.position is not None, 2.0, "a position")
            assert calls == [] and v.velocity == pytest.approx((0.0, 1.0, 0.0))
            s.sendto(tx.heartbeat_encode(2, 3, 0, 0, 0).pack(tx), ("127.0.0.1", port))
            v.wait_until(lambda: v.heartbeats > 1, 2.0, "a heartbeat")
            assert calls == [1]
        finally:
            v.close()
