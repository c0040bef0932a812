"""Autopilot behaviour without sockets: refusal codes, modes, timeouts, per flavour."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.autopilot import ACCEPTED, DENIED, FAILED, TEMP_REJECTED, UNSUPPORTED
from sim.physics import POS, VEL
from tests.unit.sim.fakes import deliver, fly, vehicle


def sp(mask=3527, frame=1, vx=1.0):
    return SimpleNamespace(type_mask=mask, coordinate_frame=frame, x=0, y=0, z=0, vx=vx, vy=0,
                           vz=0, afx=0, afy=0, afz=0, yaw=0, yaw_rate=0)


def cmd(v, command, *params):
    p = tuple(params) + (0.0,) * (7 - len(params))
    return v.command(command, p, None)[0]


def test_ardupilot_refusals_match_copter():
    v, fleet = vehicle()
    assert cmd(v, 22, 0, 0, 0, 0, 0, 0, 5) == FAILED            # disarmed
    assert cmd(v, 176, 1, 9) == ACCEPTED                         # LAND
    assert cmd(v, 400, 1) == FAILED                              # LAND is not armable
    assert cmd(v, 176, 1, 4) == ACCEPTED
    assert cmd(v, 400, 1) == ACCEPTED
    assert cmd(v, 400, 7) == DENIED
    assert cmd(v, 176, 1, 42) == DENIED
    assert cmd(v, 31337) == UNSUPPORTED
    assert cmd(v, 22, 0, 0, 0, 0, 0, 0, float("nan")) == DENIED
    assert cmd(v, 22, 0, 0, 0, 0, 0, 0, 5) == ACCEPTED
    assert cmd(v, 176, 1, 4) == ACCEPTED                         # GUIDED again: no change
    assert cmd(v, 22, 0, 0, 0, 0, 0, 0, 5) == ACCEPTED           # a retransmission
    fleet.landed[0] = False                                      # now climbing
    assert cmd(v, 22, 0, 0, 0, 0, 0, 0, 7) == FAILED             # a new takeoff while flying
    assert fleet.ctrl[0] == POS and fleet.p_sp[0, 2] == 5.0 and fleet.taking_off[0]
    assert v.state.base_mode[0] & 128 and v.state.custom_mode[0] == 4


def test_setpoints_ignored_until_flying_then_timeout_stops():
    v, fleet = vehicle()
    v.on_setpoint(sp())
    assert v.io.setpoints[-1] == (False, "mode STABILIZE is not GUIDED")
    cmd(v, 176, 1, 4)
    cmd(v, 400, 1)
    v.on_setpoint(sp())
    assert v.io.setpoints[-1][0] is False and "landed" in v.io.setpoints[-1][1]
    fleet.landed[0] = False
    fleet.pos[0, 2] = 5.0
    v.on_setpoint(sp())
    assert v.io.setpoints[-1] == (True, "velocity") and fleet.ctrl[0] == VEL
    v.tick(time.monotonic() + 2.0)
    assert fleet.ctrl[0] == VEL
    v.tick(time.monotonic() + 3.5)
    assert fleet.ctrl[0] == POS and "failsafe" in v.io.events


def test_px4_offboard_needs_a_stream_and_falls_back_to_hold():
    v, fleet = vehicle("px4")
    assert cmd(v, 22) == TEMP_REJECTED                            # disarmed
    assert cmd(v, 400, 1) == ACCEPTED
    assert cmd(v, 176, 1, 6) == TEMP_REJECTED                     # no setpoints yet
    v.on_setpoint(sp())
    assert v.io.setpoints[-1][0] is False                         # stored, not applied
    assert cmd(v, 176, 1, 6) == ACCEPTED
    v.on_setpoint(sp())
    assert v.io.setpoints[-1] == (True, "velocity")
    assert not fleet.landed[0] or fleet.ctrl[0] == VEL            # PX4 may lift off from here
    v.tick(time.monotonic() + 1.5)
    assert v.mode.name == "AUTO.LOITER"


def test_px4_takeoff_param7_is_amsl():
    v, fleet = vehicle("px4")
    cmd(v, 400, 1)
    assert cmd(v, 22, 0, 0, 0, 0, 0, 0, 498.0) == ACCEPTED       # home is 488 m AMSL
    assert fleet.p_sp[0, 2] == pytest.approx(10.0)
    assert v.mode.name == "AUTO.TAKEOFF"


def test_px4_takeoff_below_the_minimum_climbs_to_it_with_a_warning():
    v, fleet = vehicle("px4")
    cmd(v, 400, 1)
    assert cmd(v, 22, 0, 0, 0, 0, 0, 0, 5.0) == ACCEPTED         # MAVProxy `takeoff 5`
    assert fleet.p_sp[0, 2] == pytest.approx(2.5)                 # MIS_TAKEOFF_ALT
    assert (2, "Using minimum takeoff altitude: 2.50 m") in v.io.texts


any_float = st.floats(allow_nan=True, allow_infinity=True, width=32)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(["ardupilot", "px4"]),
       st.lists(st.tuples(st.sampled_from([400, 176, 22, 21, 20, 189, 178, 511, 512, 520, 410,
                                           0, 65535]),
                          st.lists(any_float, min_size=7, max_size=7), st.integers(0, 2)),
                min_size=1, max_size=8))
def test_any_command_sequence_is_acked_and_never_raises(flavour, commands):
    from pymavlink.dialects.v20 import ardupilotmega as mav

    v, fleet = vehicle(flavour)
    io = v.io
    for command, params, target in commands:
        msg = mav.MAVLink_command_long_message(target, 1, command, 0, *params)
        deliver(v, msg)
        v.tick(time.monotonic())
        fleet.step(0.01)
    acks = io.sent("COMMAND_ACK")
    assert len(acks) == sum(1 for _, _, t in commands if t in (0, 1))
    assert all(a.result in (ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED) for a in acks)
    assert np.all(np.isfinite(fleet.pos))


def airborne(flavour="ardupilot", up=15.0):
    """A vehicle armed and hovering `up` m above home in the guided mode."""
    v, fleet = vehicle(flavour)
    cmd(v, 176, 1, 4) if flavour == "ardupilot" else None
    cmd(v, 400, 1)
    fleet.landed[0] = False
    fleet.pos[0] = (0.0, 0.0, up)
    fleet.hold_here(0)
    if flavour == "px4":
        v.set_mode(v.flavour.by_name("AUTO.LOITER"), "test")
    return v, fleet


def test_rtl_descends_fast_to_land_alt_low_then_slowly():
    v, fleet = airborne(up=15.0)
    fleet.pos[0, 0] = 20.0
    fleet.hold_here(0)
    assert cmd(v, 20) == ACCEPTED and v.mode.name == "RTL"
    t = time.monotonic()
    rates = {}
    for _ in range(1200):
        t = fly(v, fleet, 0.05, t0=t)
        h = fleet.pos[0, 2]
        if 11.5 < h < 12.5 and fleet.vel[0, 2] < 0:
            rates.setdefault("high", -fleet.vel[0, 2])
        if 4.5 < h < 5.5:
            rates.setdefault("low", -fleet.vel[0, 2])
        if not v.armed:
            break
    assert not v.armed and np.allclose(fleet.pos[0], (0, 0, 0), atol=0.35)
    assert rates["high"] == pytest.approx(1.5, abs=0.1)      # WPNAV_SPEED_DN above 10 m
    assert rates["low"] == pytest.approx(0.5, abs=0.05)      # LAND_SPEED below LAND_ALT_LOW
    assert "landed" in " ".join(v.io.events) or "disarmed" in v.io.events


def test_land_speed_high_and_land_alt_low_take_effect():
    v, fleet = airborne(up=30.0)
    v.params.set("LAND_SPEED_HIGH", 300)
    v.params.set("LAND_ALT_LOW", 500)
    from sim import params as P
    v.timing = P.apply("ardupilot", v.params, fleet, 0)
    assert fleet.land_speed_high[0] == 3.0 and fleet.land_alt_lo[0] == 5.0
    assert fleet.descent_rate(np.array([0]))[0] == 3.0
    fleet.pos[0, 2] = 4.0
    assert fleet.descent_rate(np.array([0]))[0] == 0.5


def test_reposition_as_copter_takes_it():
    v, fleet = airborne()
    lat, lon, _ = v.origin.to_global(30.0, 40.0, 0.0)
    p_int = (0, 0, 0, 0, float(round(float(lat) * 1e7)), float(round(float(lon) * 1e7)),
             v.origin.alt + 12.0)
    assert v.command(192, p_int, None, 5)[0] == ACCEPTED        # GUIDED, GLOBAL_INT, AMSL
    assert np.allclose(fleet.p_sp[0], (30.0, 40.0, 12.0), atol=0.01)
    assert v.command(192, p_int[:6] + (8.0,), None, 6)[0] == ACCEPTED   # relative altitude
    assert fleet.p_sp[0, 2] == pytest.approx(8.0)
    assert v.command(192, p_int, None, None)[0] == UNSUPPORTED   # Copter: COMMAND_INT only
    v.set_mode(v.flavour.by_name("LOITER"), "test")
    assert v.command(192, p_int, None, 5)[0] == DENIED           # not GUIDED, no flag
    with_flag = (0, 1) + p_int[2:]
    assert v.command(192, with_flag, None, 5)[0] == ACCEPTED and v.mode.name == "GUIDED"
    assert v.command(192, (0, 0, 0, 0, 95e7, 0, 10.0), None, 5)[0] == DENIED
    t = fly(v, fleet, 40.0)
    assert np.allclose(fleet.pos[0], (30.0, 40.0, 12.0), atol=0.1)
    v.tick(t + 10.0)
    assert fleet.ctrl[0] == POS                                  # no GUID_TIMEOUT for a goto


def test_px4_reposition_holds_there_with_yaw_and_speed():
    v, fleet = airborne("px4")
    lat, lon, _ = v.origin.to_global(10.0, 0.0, 0.0)
    p = (3.0, 1, 0, 1.5708, float(round(float(lat) * 1e7)), float(round(float(lon) * 1e7)),
         v.origin.alt + 15.0)
    assert v.command(192, p, None, 5)[0] == ACCEPTED and v.mode.name == "AUTO.LOITER"
    assert fleet.vmax_xy[0] == 3.0 and fleet.yaw_sp[0] == pytest.approx(1.5708)


def test_condition_yaw_and_set_home():
    v, fleet = airborne()
    assert cmd(v, 115, 90, 30, 1, 0) == ACCEPTED
    assert fleet.yaw_sp[0] == pytest.approx(np.pi / 2)
    assert fleet.yaw_rate_max[0] == pytest.approx(np.radians(30))
    assert cmd(v, 115, 400, 30, 1, 0) == FAILED
    fly(v, fleet, 1.0)
    assert fleet.yaw[0] == pytest.approx(np.radians(30), abs=0.05)   # 30 deg/s
    assert vehicle("px4")[0].command(115, (90, 0, 1, 0, 0, 0, 0), None)[0] == UNSUPPORTED
    fleet.pos[0] = (5.0, 6.0, 15.0)
    assert cmd(v, 179, 1) == ACCEPTED
    assert np.allclose(v.state.home[0], (5.0, 6.0, 15.0)) and v.io.homes == 1
    lat, lon, _ = v.origin.to_global(-3.0, 2.0, 0.0)
    assert cmd(v, 179, 0, 0, 0, 0, float(lat), float(lon), v.origin.alt + 1) == ACCEPTED
    assert np.allclose(v.state.home[0], (-3.0, 2.0, 1.0), atol=0.01)
    assert np.allclose(fleet.home[0], 0.0)                        # the ground did not move


def test_acceleration_setpoint_accelerates_then_times_out():
    v, fleet = airborne(up=10.0)
    acc = SimpleNamespace(type_mask=0x0C3F, coordinate_frame=1, x=0, y=0, z=0, vx=0, vy=0,
                          vz=0, afx=1.0, afy=0.0, afz=0.0, yaw=0, yaw_rate=0)
    v.on_setpoint(acc)
    assert v.io.setpoints[-1] == (True, "acceleration")
    for _ in range(100):
        fleet.step(0.01)
    assert fleet.vel[0, 1] == pytest.approx(1.0, abs=0.05)       # 1 m/s^2 north for 1 s
    v.tick(time.monotonic() + 4.0)                               # GUID_TIMEOUT 3 s
    assert fleet.ctrl[0] == POS and "failsafe" in v.io.events


def test_refusal_reason_is_sent_before_the_ack_and_replies_go_to_the_asker():
    from pymavlink.dialects.v20 import ardupilotmega as mav

    v, _ = vehicle()
    order = []
    v.io.statustext = lambda row, sev, text: order.append("text")
    v.io.reply = lambda src, msg: order.append((src, msg.get_type()))
    msg = mav.MAVLink_command_long_message(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, 5)
    msg.pack(mav.MAVLink(None, 255, 190))
    v.handle(msg, "the asker")
    assert order == ["text", ("the asker", "COMMAND_ACK")]


def test_boot_and_arming_statustexts():
    v, _ = vehicle()
    v.tick(time.monotonic() + 2.0)
    assert (6, "EKF3 IMU0 is using GPS") in v.io.texts
    cmd(v, 176, 1, 4)
    cmd(v, 400, 1)
    assert any(t.startswith("Arming motors") for _, t in v.io.texts)
    assert (6, "Mode GUIDED") in v.io.texts
