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
from tests.unit.sim.fakes import deliver, vehicle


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
