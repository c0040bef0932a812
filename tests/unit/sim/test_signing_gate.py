"""Signing at the vehicle's one gate (Vehicle.refuse) and SETUP_SIGNING, with frames built by
pymavlink as a client sends them; key files; outgoing signatures that pymavlink verifies."""

from __future__ import annotations

import hashlib
import os
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.signing import (
    KeyFileError,
    VehicleSigning,
    key_from_passphrase,
    read_key_file,
    sign,
    signing_timestamp,
)
from tests.unit.sim.fakes import vehicle

PASS = "correct-horse-battery-staple"
KEY = key_from_passphrase(PASS)
OTHER = hashlib.sha256(b"someone else").digest()


def client(key: bytes | None = None, link_id: int = 1):
    m = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        m.signing.secret_key, m.signing.sign_outgoing, m.signing.link_id = key, True, link_id
        m.signing.timestamp = signing_timestamp(time.time())
    return m


def decoded(raw: bytes):
    return mav.MAVLink(None).parse_buffer(bytes(raw))[0]


def land(m) -> bytes:
    return bytes(m.command_long_encode(1, 1, mav.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0).pack(m))


def guided(m) -> bytes:
    return bytes(m.command_long_encode(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)
                 .pack(m))


def offer(v, raw: bytes):
    """The emulator's receive path: the gate, then (if accepted) the handler."""
    msg = decoded(raw)
    reason = v.refuse(msg, None)
    if reason is None:
        v.handle(msg, None)
    return reason


def test_a_signed_vehicle_acts_only_on_frames_signed_with_its_key():
    v, _ = vehicle()
    v.signing = VehicleSigning(KEY)
    assert offer(v, guided(client())) == "unsigned" and v.mode.name == "STABILIZE"
    assert offer(v, guided(client(OTHER))) == "bad signature" and v.mode.name == "STABILIZE"
    m1 = client()
    v1 = bytes(m1.command_long_encode(1, 1, 176, 0, 1, 4, 0, 0, 0, 0, 0).pack(
        m1, force_mavlink1=True))
    assert offer(v, v1) == "unsigned"  # MAVLink 1 cannot be signed
    good = guided(client(KEY))
    assert offer(v, good) is None and v.mode.name == "GUIDED"
    assert offer(v, good) == "replay"  # the same frame again
    radio = client().radio_status_encode(200, 190, 50, 20, 10, 0, 0).pack(client())
    assert offer(v, bytes(radio)) is None  # a SiK radio's own report, unsigned (as ArduPilot)


def test_a_foreign_frame_is_foreign_before_it_is_unsigned():
    v, _ = vehicle()
    v.signing = VehicleSigning(KEY)
    m = client()
    other = bytes(m.command_long_encode(7, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0).pack(m))
    assert offer(v, other) == "foreign"


def test_setup_signing_from_an_open_vehicle_and_from_the_key_holder_only():
    v, _ = vehicle()
    setup = lambda m, key, ts=1: bytes(m.setup_signing_encode(1, 1, list(key), ts).pack(m))
    assert offer(v, setup(client(), KEY)) is None and v.signing.key == KEY  # open: anyone
    assert "signing" in v.io.events
    assert offer(v, setup(client(), OTHER)) == "unsigned" and v.signing.key == KEY
    assert offer(v, setup(client(OTHER), OTHER)) == "bad signature" and v.signing.key == KEY
    assert offer(v, setup(client(KEY), OTHER)) is None and v.signing.key == OTHER  # key holder
    assert offer(v, setup(client(OTHER), bytes(32), 0)) is None and v.signing.key is None
    v.set_signing_key(KEY, "control channel")  # the trusted channel needs no old key
    assert v.signing.key == KEY
    v.set_signing_key(None, "control channel")
    assert v.signing.key is None


def test_sign_makes_frames_pymavlink_verifies_and_timestamps_only_grow():
    s = VehicleSigning(KEY)
    now = signing_timestamp(time.time())
    stamps = [s.stamp(now) for _ in range(3)]
    assert stamps == sorted(set(stamps)) and stamps[0] >= now
    m = mav.MAVLink(None, srcSystem=3, srcComponent=1)
    unsigned = bytearray(m.heartbeat_encode(2, 3, 0, 0, 0).pack(m))
    unsigned[2] |= 0x01  # the SIGNED flag is under the CRC: pack it that way
    crc = mav.x25crc(bytes(unsigned[1:-2]))
    crc.accumulate(bytes((mav.MAVLink_heartbeat_message.crc_extra,)))
    unsigned[-2:] = crc.crc.to_bytes(2, "little")
    frame = sign(bytes(unsigned), KEY, 1, stamps[-1])
    receiver = mav.MAVLink(None)
    receiver.signing.secret_key = KEY
    receiver.signing.timestamp = now - 1
    [msg] = receiver.parse_buffer(frame)
    assert msg.get_type() == "HEARTBEAT" and msg._signed and msg._link_id == 1
    assert VehicleSigning(KEY).check(frame).accepted


def test_key_files_are_refused_with_the_reason_and_the_fix(tmp_path):
    path = tmp_path / "vehicle-3.key"
    with pytest.raises(KeyFileError, match="does not exist"):
        read_key_file(path)
    path.write_text(PASS + "\n")
    os.chmod(path, 0o644)
    with pytest.raises(KeyFileError, match="mode 0644: readable by other users; run chmod 600"):
        read_key_file(path)
    os.chmod(path, 0o600)
    assert read_key_file(path) == KEY  # the same key MAVProxy's `signing key PASSPHRASE` makes
    path.write_text("short\n")
    with pytest.raises(KeyFileError, match="malformed"):
        read_key_file(path)
