"""The link against a fake vehicle over real UDP bytes: heartbeat, modes, ACKs, setpoints."""

from __future__ import annotations

import math
import socket

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from swarmctl.link.config import VehicleConfig, parse_url
from swarmctl.link.errors import LinkError
from swarmctl.link.frames import enu_to_global, enu_to_ned, global_to_enu, ned_to_enu
from swarmctl.link.vehicle import VELOCITY_ONLY, Origin, Vehicle
from tests.helpers import free_udp_port
from tests.unit.link.fake_vehicle import ORIGIN, FakeVehicle


def _vehicle(port: int, flavour: str = "ardupilot", shared: bool = False, **kw) -> Vehicle:
    cfg = VehicleConfig(url=f"udpin:127.0.0.1:{port}", flavour=flavour, sysid=kw.pop("sysid", 1),
                        heartbeat_timeout=kw.pop("heartbeat_timeout", 5.0),
                        command_timeout=kw.pop("command_timeout", 1.0))
    return Vehicle(cfg, Origin(*ORIGIN), shared_origin=shared)


def test_velocity_only_mask_ignores_everything_but_velocity() -> None:
    assert VELOCITY_ONLY == 1 | 2 | 4 | 64 | 128 | 256 | 1024 | 2048 == 0x0DC7


@given(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4), st.floats(-100, 1e4))
def test_flat_earth_round_trip_and_ned(x: float, y: float, z: float) -> None:
    lat, lon, alt = enu_to_global(x, y, z, *ORIGIN)
    back = global_to_enu(lat, lon, alt, *ORIGIN)
    assert back == pytest.approx((x, y, z), abs=1e-6)
    assert ned_to_enu(*enu_to_ned(x, y, z)) == (x, y, z)


def test_flat_earth_matches_the_emulator_formula() -> None:
    sim_geo = pytest.importorskip("sim.geo")
    o = sim_geo.Origin(*ORIGIN)
    lat, lon, alt = o.to_global(120.0, -45.0, 12.0)
    assert global_to_enu(float(lat), float(lon), float(alt), *ORIGIN) == pytest.approx(
        (120.0, -45.0, 12.0), abs=1e-6)


@pytest.mark.parametrize("url", ["udp:1.2.3.4", "tcp:127.0.0.1:5760", "udpin:127.0.0.1:x",
                                 "udpout:127.0.0.1:70000", "serial"])
def test_bad_urls_are_refused_with_the_fix(url: str) -> None:
    with pytest.raises(LinkError, match="vehicle.url"):
        parse_url(url)


def test_udpin_port_collision_is_detected() -> None:
    port = free_udp_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))
        with pytest.raises(LinkError, match="already in use"):
            _vehicle(port)


def test_no_heartbeat_times_out_with_a_clear_error() -> None:
    port = free_udp_port()
    v = _vehicle(port, heartbeat_timeout=0.3)
    try:
        with pytest.raises(LinkError, match="timed out after 0.3 s waiting for a HEARTBEAT"):
            v.wait_heartbeat()
    finally:
        v.close()


def test_heartbeat_from_another_sysid_does_not_count() -> None:
    port = free_udp_port()
    with FakeVehicle(port, sysid=7):
        v = _vehicle(port, sysid=1, heartbeat_timeout=0.5)
        try:
            with pytest.raises(LinkError, match="sysid 1"):
                v.wait_heartbeat()
            assert v.foreign > 0
        finally:
            v.close()


def test_ardupilot_guided_arm_takeoff_setpoints_land() -> None:
    port = free_udp_port()
    with FakeVehicle(port, sysid=3, home=(5.0, -2.0, 0.0)) as fake:
        v = _vehicle(port, sysid=3)
        try:
            v.wait_heartbeat()
            v.set_offboard()
            assert fake.custom_mode == 4
            v.arm()
            v.takeoff(4.0)
            v.wait_until(lambda: v.position is not None and v.position[2] > 3.5, 10, "climb")
            assert v.position[0] == pytest.approx(5.0, abs=0.05)
            assert v.position[1] == pytest.approx(-2.0, abs=0.05)
            for _ in range(20):
                v.send_velocity(1.0, -0.5, 0.25)
                v.poll()
            v.wait_until(lambda: len(fake.setpoints) >= 20, 2, "setpoints")
            sp = fake.setpoints[-1]
            assert sp.type_mask == VELOCITY_ONLY and sp.coordinate_frame == mav.MAV_FRAME_LOCAL_NED
            assert (sp.target_system, sp.target_component) == (3, 1)
            assert (sp.vx, sp.vy, sp.vz) == pytest.approx((-0.5, 1.0, -0.25))  # ENU -> NED
            v.wait_until(lambda: v.velocity[0] > 0.9, 2, "velocity in telemetry")
            v.land()
            v.wait_until(v.on_ground, 10, "landing")
            assert mav.MAV_CMD_NAV_LAND in fake.commands
        finally:
            v.close()


def test_px4_offboard_mode_and_shared_origin_local_position() -> None:
    port = free_udp_port()
    with FakeVehicle(port, sysid=2, flavour="px4", home=(1.0, 2.0, 0.0)) as fake:
        v = _vehicle(port, flavour="px4", shared=True, sysid=2)
        try:
            v.wait_heartbeat()
            v.set_offboard(during=lambda: v.send_velocity(0, 0, 0))
            assert fake.custom_mode >> 16 == 6 and v.in_offboard_mode()
            v.wait_until(lambda: v.position is not None, 2, "LOCAL_POSITION_NED")
            assert v.position == pytest.approx((1.0, 2.0, 0.0), abs=1e-3)
        finally:
            v.close()


def test_refused_command_names_command_and_result() -> None:
    port = free_udp_port()
    with FakeVehicle(port, refuse=frozenset({mav.MAV_CMD_COMPONENT_ARM_DISARM})):
        v = _vehicle(port)
        try:
            v.wait_heartbeat()
            with pytest.raises(LinkError, match="MAV_CMD_COMPONENT_ARM_DISARM refused with "
                                                "MAV_RESULT_DENIED"):
                v.arm()
        finally:
            v.close()


def test_unanswered_command_is_retried_then_fails() -> None:
    port = free_udp_port()
    with FakeVehicle(port, mute=frozenset({mav.MAV_CMD_DO_SET_MODE})) as fake:
        v = _vehicle(port, command_timeout=0.2)
        try:
            v.wait_heartbeat()
            with pytest.raises(LinkError, match=r"no COMMAND_ACK for MAV_CMD_DO_SET_MODE after \d+ "
                                                "tries of 0.2 s"):
                v.set_offboard(deadline=1.0)  # re-sent until the deadline
            assert 3 <= fake.commands.count(mav.MAV_CMD_DO_SET_MODE) <= 6
            with pytest.raises(LinkError, match="no COMMAND_ACK for MAV_CMD_DO_SET_MODE after 3 "
                                                "tries of 0.2 s"):
                v.command(mav.MAV_CMD_DO_SET_MODE, 1, 4)  # no telemetry test: a fixed count
        finally:
            v.close()


def test_a_lost_ack_is_no_failure_when_the_telemetry_shows_it_took_effect() -> None:
    port = free_udp_port()
    lost = frozenset({mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_COMPONENT_ARM_DISARM})
    with FakeVehicle(port, lose_acks=lost) as fake:
        v = _vehicle(port, command_timeout=0.2)
        try:
            v.wait_heartbeat()
            v.set_offboard()
            v.arm()
            assert v.armed and v.in_offboard_mode()
            assert fake.commands.count(mav.MAV_CMD_COMPONENT_ARM_DISARM) <= 3
        finally:
            v.close()


def test_takeoff_unarmed_is_refused() -> None:
    port = free_udp_port()
    with FakeVehicle(port):
        v = _vehicle(port)
        try:
            v.wait_heartbeat()
            with pytest.raises(LinkError, match="NAV_TAKEOFF refused"):
                v.takeoff(5.0)
        finally:
            v.close()


def test_garbage_on_the_link_is_counted_not_fatal() -> None:
    port = free_udp_port()
    with FakeVehicle(port) as fake:
        v = _vehicle(port)
        try:
            v.wait_heartbeat()
            for _ in range(5):
                fake.sock.sendto(b"\xfd\x09garbage-bytes-not-mavlink" * 3, ("127.0.0.1", port))
            v.wait_until(lambda: v.bad > 0, 2, "bad data to be counted")
            v.wait_heartbeat()  # still alive
            assert math.isfinite(v.heartbeat_age())
        finally:
            v.close()


def _position_frame(sender, lat_e7: int, version: int = 2) -> bytes:
    msg = sender.global_position_int_encode(0, lat_e7, 85455000, 500000, 0, 0, 0, 0, 0)
    return bytes(msg.pack(sender, force_mavlink1=version == 1))


def _poll_datagrams(datagrams: list[bytes]) -> Vehicle:
    port = free_udp_port()
    v = _vehicle(port)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for d in datagrams:
            tx.sendto(d, ("127.0.0.1", port))
    v.wait_until(lambda: v.transport.received >= len(datagrams), 2, "the datagrams")
    return v


@pytest.mark.parametrize("version", [1, 2])
def test_whole_frame_datagrams_and_packed_datagrams_both_apply(version: int) -> None:
    sender = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    one = _position_frame(sender, 473977000, version)
    packed = _position_frame(sender, 473978000, version) + _position_frame(sender, 473979000,
                                                                           version)
    v = _poll_datagrams([one])
    try:
        first = v.position
        assert first is not None and v.bad == 0
    finally:
        v.close()
    v = _poll_datagrams([one, packed])  # a packed datagram (ArduPilot does it): both frames
    try:
        assert v.bad == 0 and v.position is not None
        assert v.position[1] > first[1] + 15  # the second packed frame won (22 m north)
    finally:
        v.close()


def test_a_whole_frame_with_a_bad_crc_is_counted_and_not_applied() -> None:
    sender = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = bytearray(_position_frame(sender, 473977000))
    frame[-1] ^= 0xFF
    v = _poll_datagrams([bytes(frame)])
    try:
        assert v.bad == 1 and v.position is None
    finally:
        v.close()
