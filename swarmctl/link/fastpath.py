"""A struct-based fast path for the two messages of every tick: GLOBAL_POSITION_INT in,
SET_POSITION_TARGET_LOCAL_NED out (MAVLink 2, signed or not).

pymavlink stays the reference: the bytes are the ones its ``pack`` writes and its ``decode``
reads (tests/unit/link/test_fastpath.py compares both ways on random fields, signed frames
included). Anything else — another message, MAVLink 1, a truncated or over-long frame, a bad
CRC, unknown flags, a signature that does not verify — is not decoded here (None), and the
caller hands the datagram to pymavlink, which accepts or rejects it as before.

The CRC is MAVLink's CRC-16/MCRF4XX (X.25: polynomial 0x1021 reflected, initial 0xFFFF, no final
XOR) followed by the message's CRC_EXTRA byte. ``binascii.crc_hqx`` is the same polynomial
unreflected, so the reflected CRC is crc_hqx over bit-reversed bytes, bit-reversed: C speed
without pymavlink's byte loop in Python (fastcrc is not installed with pymavlink).

Signing (mavlink.io "Message signing", as pymavlink's ``sign_packet``): incompat flag 0x01, then
link id (1 byte), timestamp (6 bytes, little-endian, 10 µs units) and the first 6 bytes of
SHA-256(secret key + frame from the magic byte through the timestamp); the sender's timestamp
goes up by one per signed frame.
"""

from __future__ import annotations

import binascii
import hashlib
import struct

from pymavlink.dialects.v20 import ardupilotmega as mav

_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_SIG_HEAD = struct.Struct("<BQ")  # link id, timestamp (the first 7 bytes of its packing)

POSITION_ID = mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
_POSITION = mav.MAVLink_global_position_int_message.unpacker  # <IiiiihhhH, 28 bytes
_POSITION_EXTRA = mav.MAVLink_global_position_int_message.crc_extra
_POSITION_TAIL = bytes(_POSITION.size)
_POSITION_EXTRA_REV = bytes((_REV8[_POSITION_EXTRA],))

SETPOINT_ID = mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
_SETPOINT = mav.MAVLink_set_position_target_local_ned_message.unpacker  # <I11fHBBB, 53 bytes
_SETPOINT_EXTRA = mav.MAVLink_set_position_target_local_ned_message.crc_extra


def x25(data: bytes, crc_extra: int) -> int:
    """MAVLink's frame CRC of ``data`` (the frame after the magic byte, through the payload)
    with the message's CRC_EXTRA byte."""
    c = binascii.crc_hqx(bytes((_REV8[crc_extra],)),
                         binascii.crc_hqx(data.translate(_REV8), 0xFFFF))
    return _REV8[c & 0xFF] << 8 | _REV8[c >> 8]


def decode_position(data: bytes, m: mav.MAVLink | None
                    ) -> tuple[int, int, tuple[int, ...]] | None:
    """(source system, source component, GLOBAL_POSITION_INT fields in wire order: time_boot_ms,
    lat, lon, alt, relative_alt, vx, vy, vz, hdg) of one whole unsigned MAVLink 2 frame, or with
    ``m`` (the link's MAVLink object, signing on) one whose signature ``m.check_signature``
    accepts (which records its timestamp); None for anything else (pymavlink decides)."""
    n = len(data)
    if n < 12 or data[0] != 0xFD or data[7] != POSITION_ID or data[8] or data[9] or data[3]:
        return None
    mlen, flags = data[1], data[2]
    if not 0 < mlen <= 28 or flags != (0 if m is None else 1):
        return None
    end = 10 + mlen
    if n != end + 2 + (13 if flags else 0):
        return None
    c = binascii.crc_hqx(_POSITION_EXTRA_REV,
                         binascii.crc_hqx(data[1:end].translate(_REV8), 0xFFFF))
    if data[end] != _REV8[c >> 8] or data[end + 1] != _REV8[c & 0xFF]:
        return None
    if m is not None and not m.check_signature(data, data[5], data[6]):
        return None
    payload = data[10:end]
    if mlen < 28:
        payload += _POSITION_TAIL[mlen:]
    return data[5], data[6], _POSITION.unpack(payload)


def encode_setpoint(m: mav.MAVLink, time_boot_ms: int, target_system: int,
                    target_component: int, coordinate_frame: int, type_mask: int,
                    x: float, y: float, z: float, vx: float, vy: float, vz: float,
                    afx: float, afy: float, afz: float, yaw: float, yaw_rate: float) -> bytes:
    """SET_POSITION_TARGET_LOCAL_NED as ``m.set_position_target_local_ned_encode(...).pack(m)``
    writes it (same arguments): MAVLink 2, trailing zero bytes of the payload cut, sequence
    ``m.seq``, signed when ``m.signing.sign_outgoing`` (and then ``m.signing.timestamp`` + 1)."""
    payload = _SETPOINT.pack(time_boot_ms, x, y, z, vx, vy, vz, afx, afy, afz, yaw, yaw_rate,
                             type_mask, target_system, target_component, coordinate_frame)
    plen = len(payload)
    while plen > 1 and payload[plen - 1] == 0:
        plen -= 1
    s = m.signing
    frame = _HEADER.pack(0xFD, plen, 1 if s.sign_outgoing else 0, 0, m.seq, m.srcSystem,
                         m.srcComponent, SETPOINT_ID, 0) + payload[:plen]
    frame += _CRC.pack(x25(frame[1:], _SETPOINT_EXTRA))
    if not s.sign_outgoing:
        return frame
    frame += _SIG_HEAD.pack(s.link_id, s.timestamp)[:7]
    s.timestamp += 1
    return frame + hashlib.sha256(s.secret_key + frame).digest()[:6]
