"""The vehicle link against spoofing and forgery, over real UDP sockets and real MAVLink bytes.

A second local process (a socket on another port) must not move the agent or pull its setpoints;
with a signing key, unsigned, wrongly signed and replayed frames are dropped and counted.
"""

from __future__ import annotations

import os
import socket
import struct
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from swarmctl.link.config import VehicleConfig
from swarmctl.link.errors import LinkError, SigningError
from swarmctl.link.signing import (
    create_vehicle_keys,
    key_from_passphrase,
    load_key,
    signing_timestamp,
    write_key,
)
from swarmctl.link.vehicle import Origin, Vehicle
from swarmctl.schema import SchemaError
from tests.helpers import free_udp_port
from tests.unit.link.fake_vehicle import ORIGIN, FakeVehicle

NORTH_10M = 898  # 1e-7 deg of latitude ~ 10 m


def _vehicle(port: int, **kw) -> Vehicle:
    cfg = VehicleConfig(url=f"udpin:127.0.0.1:{port}", sysid=kw.pop("sysid", 1),
                        heartbeat_timeout=5.0, command_timeout=1.0, **kw)
    return Vehicle(cfg, Origin(*ORIGIN))


def _sender(sysid: int = 1, key: bytes | None = None, timestamp: int | None = None):
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.timestamp = signing_timestamp() if timestamp is None else timestamp
    return m


def _position(sender, lat_e7: int) -> bytes:
    return bytes(sender.global_position_int_encode(0, lat_e7, 85455940, 492000, 4000, 0, 0, 0,
                                                   0).pack(sender))


def _poll_for(v: Vehicle, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        v.poll()
        v.transport.wait_readable(0.01)


@pytest.fixture
def keyfile(tmp_path):
    return str(write_key(tmp_path / "vehicle-1.key"))


# ---------------------------------------------------------------- endpoint lock (no signing)
def test_a_spoofed_position_from_another_port_is_ignored_and_setpoints_stay() -> None:
    port = free_udp_port()
    with FakeVehicle(port, sysid=1, home=(0.0, 0.0, 0.0)) as fake, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
        attacker.bind(("127.0.0.1", 0))
        attacker.setblocking(False)
        v = _vehicle(port)
        try:
            v.wait_heartbeat()
            v.wait_until(lambda: v.position is not None, 2, "a position")
            assert v.transport.peer == fake.sock.getsockname()
            spoof = _position(_sender(1), round((ORIGIN[0]) * 1e7) + NORTH_10M)
            for _ in range(50):
                attacker.sendto(spoof, ("127.0.0.1", port))
                v.send_velocity(0.5, 0.0, 0.0)
                v.poll()
                time.sleep(0.002)
            _poll_for(v, 0.2)
            assert v.transport.spoofed >= 50
            assert v.transport.last_spoofer == attacker.getsockname()
            assert abs(v.position[1]) < 1.0  # never 10 m north
            v.wait_until(lambda: len(fake.setpoints) >= 50, 2, "the setpoints at the vehicle")
            with pytest.raises(BlockingIOError):
                attacker.recvfrom(65535)  # not one datagram re-targeted to the sender
            assert v.link_counters()["spoofed"] == v.transport.spoofed
        finally:
            v.close()


def test_with_a_configured_peer_an_earlier_sender_never_becomes_the_peer() -> None:
    port = free_udp_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
        attacker.bind(("127.0.0.1", 0))
        with FakeVehicle(port, sysid=1, silent=True) as fake:
            v = _vehicle(port, peer="{}:{}".format(*fake.sock.getsockname()))
            try:
                hb = _sender(1).heartbeat_encode(mav.MAV_TYPE_QUADROTOR,
                                                 mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4)
                attacker.sendto(bytes(hb.pack(_sender(1))), ("127.0.0.1", port))
                _poll_for(v, 0.2)
                assert v.heartbeats == 0 and v.transport.spoofed == 1
                assert v.transport.peer == fake.sock.getsockname()
            finally:
                v.close()


def test_without_a_peer_the_first_frame_of_the_vehicle_locks_not_a_foreign_system() -> None:
    port = free_udp_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
        other.bind(("127.0.0.1", 0))
        with FakeVehicle(port, sysid=4) as fake:
            v = _vehicle(port, sysid=4)
            try:
                other.sendto(_position(_sender(9), 473977000), ("127.0.0.1", port))  # sysid 9
                v.wait_heartbeat()
                assert v.foreign >= 1 and v.transport.peer == fake.sock.getsockname()
            finally:
                v.close()


def test_vehicle_peer_is_validated() -> None:
    with pytest.raises(SchemaError, match="peer: 'nowhere' is not HOST:PORT"):
        VehicleConfig(url="udpin:127.0.0.1:14541", peer="nowhere")
    with pytest.raises(SchemaError, match="peer: is for udpin links only"):
        VehicleConfig(url="udpout:127.0.0.1:14541", peer="127.0.0.1:1")
    with pytest.raises(LinkError, match="vehicle.peer: 'x' is not HOST:PORT"):
        VehicleConfig.from_dict({"url": "udpin:127.0.0.1:14541", "peer": "x"}, 1)


# ---------------------------------------------------------------- signing
def test_signed_link_round_trip(keyfile) -> None:
    port = free_udp_port()
    with FakeVehicle(port, sysid=1, key=load_key(keyfile)) as fake:
        v = _vehicle(port, signing_key=keyfile)
        try:
            v.wait_heartbeat()
            v.set_offboard()
            v.arm()
            v.takeoff(2.0)
            v.wait_until(lambda: v.position is not None and v.position[2] > 1.5, 10, "climb")
            for _ in range(10):
                v.send_velocity(1.0, 0.0, 0.0)
            v.wait_until(lambda: len(fake.setpoints) >= 10, 2, "signed setpoints")
            assert fake.rejected == 0 and fake.signed_received >= 13  # 3 commands + 10 setpoints
            c = v.link_counters()
            assert c["unsigned"] == c["badsig"] == c["bad"] == 0
        finally:
            v.close()


def test_an_unsigned_vehicle_is_not_heard_by_a_signing_link(keyfile) -> None:
    port = free_udp_port()
    with FakeVehicle(port, sysid=1) as fake:  # no key: everything it sends is unsigned
        v = _vehicle(port, signing_key=keyfile)
        try:
            with pytest.raises(LinkError, match="HEARTBEAT"):
                v.wait_heartbeat(0.5)
            assert v.unsigned > 0 and v.position is None
            assert not v.transport.locked  # never locked to an unproven sender
            v.send_velocity(1.0, 0.0, 0.0)
            time.sleep(0.1)
            assert fake.setpoints == []
        finally:
            v.close()


def test_unsigned_wrongly_signed_and_replayed_frames_are_dropped_and_counted(keyfile) -> None:
    key = load_key(keyfile)
    port = free_udp_port()
    with FakeVehicle(port, sysid=1, key=key, silent=True) as fake:
        v = _vehicle(port, signing_key=keyfile)
        try:
            good = _sender(1, key)
            lat0 = round(ORIGIN[0] * 1e7)
            first = _position(good, lat0)
            fake.sock.sendto(first, ("127.0.0.1", port))  # from the vehicle's own address
            v.wait_until(lambda: v.position is not None, 2, "the signed position")
            assert v.transport.locked
            fake.sock.sendto(_position(good, lat0 + NORTH_10M), ("127.0.0.1", port))
            v.wait_until(lambda: v.position[1] > 9, 2, "the newer signed position")
            forged = [
                _position(_sender(1), lat0 + 5 * NORTH_10M),  # unsigned MAVLink 2
                bytes(_sender(1).global_position_int_encode(
                    0, lat0 + 5 * NORTH_10M, 85455940, 492000, 0, 0, 0, 0, 0).pack(
                    _sender(1), force_mavlink1=True)),  # MAVLink 1 (cannot be signed)
                _position(_sender(1, key_from_passphrase("another-key-0123456789")),
                          lat0 + 5 * NORTH_10M),  # signed with another key
                first,  # a replay of a recorded, correctly signed frame
            ]
            for frame in forged:
                fake.sock.sendto(frame, ("127.0.0.1", port))
            _poll_for(v, 0.3)
            assert v.position[1] == pytest.approx(10, abs=1.0)  # none applied
            assert (v.unsigned, v.badsig) == (2, 2)
            assert fake.rejected == 0
        finally:
            v.close()


def test_a_forged_far_future_timestamp_does_not_block_the_genuine_stream(keyfile) -> None:
    """pymavlink's own check would store the forged timestamp and then reject every genuine
    frame as a replay; ours checks the signature first."""
    key = load_key(keyfile)
    port = free_udp_port()
    with FakeVehicle(port, sysid=1, key=key, silent=True) as fake:
        v = _vehicle(port, signing_key=keyfile)
        try:
            good = _sender(1, key)
            lat0 = round(ORIGIN[0] * 1e7)
            fake.sock.sendto(_position(good, lat0), ("127.0.0.1", port))
            v.wait_until(lambda: v.position is not None, 2, "a signed position")
            frame = bytearray(_position(_sender(1, key, timestamp=(1 << 48) - 2), lat0))
            frame[-1] ^= 0x55  # the signature no longer verifies; its timestamp is huge
            fake.sock.sendto(bytes(frame), ("127.0.0.1", port))
            _poll_for(v, 0.1)
            fake.sock.sendto(_position(good, lat0 + NORTH_10M), ("127.0.0.1", port))
            v.wait_until(lambda: v.position[1] > 9, 2, "the genuine frame after the forgery")
            assert v.badsig == 1
        finally:
            v.close()


def test_a_packed_datagram_with_a_forged_frame_applies_only_the_signed_one(keyfile) -> None:
    key = load_key(keyfile)
    port = free_udp_port()
    with FakeVehicle(port, sysid=1, key=key, silent=True) as fake:
        v = _vehicle(port, signing_key=keyfile)
        try:
            lat0 = round(ORIGIN[0] * 1e7)
            packed = _position(_sender(1, key), lat0 + NORTH_10M) + _position(
                _sender(1), lat0 + 5 * NORTH_10M)
            fake.sock.sendto(packed, ("127.0.0.1", port))
            v.wait_until(lambda: v.position is not None and v.unsigned == 1, 2, "both frames")
            assert v.position[1] == pytest.approx(10, abs=1.0)
        finally:
            v.close()


# ---------------------------------------------------------------- key files
def test_key_files_are_private_and_load_back(tmp_path) -> None:
    keys = create_vehicle_keys(tmp_path / "mavlink", [1, 2, 3])
    assert sorted(keys) == [1, 2, 3]
    assert oct(os.stat(tmp_path / "mavlink").st_mode & 0o777) == "0o700"
    loaded = {load_key(p, i) for i, p in keys.items()}
    assert len(loaded) == 3 and all(len(k) == 32 for k in loaded)  # one distinct key each
    for p in keys.values():
        assert os.stat(p).st_mode & 0o777 == 0o600


def test_the_key_is_mavproxys_passphrase_hash() -> None:
    import hashlib

    assert key_from_passphrase("swarm-secret-passphrase") == hashlib.sha256(
        b"swarm-secret-passphrase").digest()
    signing = pytest.importorskip("MAVProxy.modules.mavproxy_signing")
    assert signing.SigningModule.passphrase_to_key(None, "swarm-secret-passphrase") == \
        key_from_passphrase("swarm-secret-passphrase")


def test_bad_key_files_name_the_vehicle_the_file_and_the_fix(tmp_path) -> None:
    missing = tmp_path / "vehicle-3.key"
    with pytest.raises(SigningError, match=r"vehicle 3: signing key .*vehicle-3.key does not "
                                           r"exist; fix: use the key the launcher wrote"):
        load_key(missing, 3)
    p = write_key(tmp_path / "open.key")
    os.chmod(p, 0o644)
    with pytest.raises(SigningError, match=r"mode 0644.*fix: run `chmod 600 "):
        load_key(p, 3)
    bad = tmp_path / "bad.key"
    fd = os.open(bad, os.O_WRONLY | os.O_CREAT, 0o600)
    os.write(fd, b"short\n")
    os.close(fd)
    with pytest.raises(SigningError, match="malformed"):
        load_key(bad, 3)
    with pytest.raises(SigningError, match="vehicle 1: signing key"):
        _vehicle(free_udp_port(), signing_key=str(missing))


def test_signing_timestamp_units() -> None:
    assert signing_timestamp(1420070400 + 1.5) == 150000
    assert struct.calcsize("<Q") == 8 and signing_timestamp(0) == 0
