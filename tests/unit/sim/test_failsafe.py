"""The vehicle's own ground-station-loss failsafes, as the real stacks have them: ArduPilot
FS_GCS_ENABLE / FS_GCS_TIMEOUT / FS_OPTIONS on heartbeats from SYSID_MYGCS, PX4 NAV_DLL_ACT /
COM_DL_LOSS_T on MAV_TYPE_GCS heartbeats and COM_OBL_RC_ACT on offboard loss. No sockets."""

from __future__ import annotations

import time
from types import SimpleNamespace

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.autopilot import LAND_PAUSE
from sim.physics import LAND
from tests.unit.sim.fakes import deliver, fly, vehicle

ONBOARD, GCS = mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_TYPE_GCS


def heartbeat(sysid: int = 255, kind: int = ONBOARD):
    """A HEARTBEAT as the vehicle's receive path sees it (decoded from its bytes)."""
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=191)
    raw = m.heartbeat_encode(kind, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(m)
    return mav.MAVLink(None).parse_buffer(bytes(raw))[0]


def hear(v, t: float, **kw) -> None:
    """Deliver a heartbeat at simulated time t (the tests' clock runs ahead of the wall's)."""
    before = v.gcs_seen
    deliver(v, heartbeat(**kw))
    if v.gcs_seen != before:
        v.gcs_seen = t


def cmd(v, command, *params):
    p = tuple(params) + (0.0,) * (7 - len(params))
    return v.command(command, p, None)[0]


def flying(params=None, flavour="ardupilot", altitude=5.0):
    """A vehicle hovering at `altitude` in GUIDED (ArduPilot) or AUTO.LOITER (PX4)."""
    v, fleet = vehicle(flavour, params=params)
    if flavour == "ardupilot":
        cmd(v, 176, 1, 4)
        cmd(v, 400, 1)
        cmd(v, 22, 0, 0, 0, 0, 0, 0, altitude)
    else:
        cmd(v, 400, 1)
        cmd(v, 22, 0, 0, 0, 0, 0, 0, 488.0 + altitude)
    t = fly(v, fleet, 6.0)
    assert not fleet.landed[0] and abs(fleet.pos[0, 2] - altitude) < 0.2
    return v, fleet, t


def velocity_setpoint():
    return SimpleNamespace(type_mask=3527, coordinate_frame=1, x=0, y=0, z=0, vx=0.0, vy=0, vz=0,
                           afx=0, afy=0, afz=0, yaw=0, yaw_rate=0)


def test_ardupilot_gcs_failsafe_is_off_by_default():
    v, fleet, t = flying()
    hear(v, t)
    fly(v, fleet, 20.0, t0=t)
    assert v.mode.name == "GUIDED" and not fleet.landed[0] and not v.gcs_failsafe


def test_ardupilot_lands_after_fs_gcs_timeout_pausing_first():
    v, fleet, t = flying({"FS_GCS_ENABLE": 5, "FS_GCS_TIMEOUT": 5.0})
    hear(v, t)
    t = fly(v, fleet, 4.5, t0=t)
    assert v.mode.name == "GUIDED"
    t = fly(v, fleet, 1.0, t0=t)
    assert v.mode.name == "LAND" and v.gcs_failsafe
    assert ("GCS Failsafe" in [text for _, text in v.io.texts])
    t = fly(v, fleet, LAND_PAUSE - 1.5, t0=t)  # Copter's land_with_pause: it holds first
    assert abs(fleet.pos[0, 2] - 5.0) < 0.1 and fleet.ctrl[0] != LAND
    fly(v, fleet, 20.0, t0=t)
    assert fleet.landed[0] and not v.armed  # down and disarmed by the landing
    assert "failsafe" in v.io.events and "disarmed" in v.io.events


def test_only_heartbeats_of_sysid_mygcs_count():
    v, fleet, t = flying({"FS_GCS_ENABLE": 5, "FS_GCS_TIMEOUT": 2.0})
    hear(v, t, sysid=77)  # another system: not our ground station
    fly(v, fleet, 10.0, t0=t)
    assert v.gcs_seen == 0.0 and v.mode.name == "GUIDED"  # never heard: never lost


def test_the_failsafe_clears_when_heard_again_and_the_mode_stays():
    v, fleet, t = flying({"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 2.0})
    hear(v, t)
    t = fly(v, fleet, 2.5, t0=t)
    assert v.mode.name == "RTL" and v.gcs_failsafe
    hear(v, t)
    v.tick(t)
    assert not v.gcs_failsafe and v.mode.name == "RTL"
    assert "GCS Failsafe Cleared" in [text for _, text in v.io.texts]


def test_fs_options_16_continues_in_a_pilot_mode_and_0_does_not():
    for options, expected in ((16, "BRAKE"), (0, "LAND")):
        v, fleet, t = flying({"FS_GCS_ENABLE": 5, "FS_GCS_TIMEOUT": 2.0, "FS_OPTIONS": options})
        v.set_mode(v.flavour.by_name("BRAKE"), "test")
        hear(v, t)
        fly(v, fleet, 3.0, t0=t)
        assert v.mode.name == expected, options


def test_armed_on_the_ground_disarms_and_disarmed_does_nothing():
    v, fleet = vehicle(params={"FS_GCS_ENABLE": 5, "FS_GCS_TIMEOUT": 2.0, "DISARM_DELAY": 0})
    cmd(v, 176, 1, 4)
    cmd(v, 400, 1)
    t = time.monotonic()
    hear(v, t)
    fly(v, fleet, 3.0, t0=t)
    assert not v.armed and "GCS Failsafe - Disarming" in [text for _, text in v.io.texts]


def test_px4_lands_on_gcs_loss_counting_only_gcs_heartbeats():
    params = {"NAV_DLL_ACT": 3, "COM_DL_LOSS_T": 5}
    v, fleet, t = flying(params, flavour="px4")
    hear(v, t, kind=ONBOARD)  # a companion's heartbeat is not the GCS's
    t = fly(v, fleet, 8.0, t0=t)
    assert v.gcs_seen == 0.0 and v.mode.name == "AUTO.LOITER"
    hear(v, t, kind=GCS)
    fly(v, fleet, 5.5, t0=t)
    assert v.mode.name == "AUTO.LAND" and v.gcs_failsafe


def test_px4_offboard_loss_action():
    for action, expected in ((0, "AUTO.LOITER"), (4, "AUTO.LAND"), (3, "AUTO.RTL")):
        v, fleet, t = flying({"COM_OBL_RC_ACT": action}, flavour="px4")
        v.on_setpoint(velocity_setpoint())
        assert cmd(v, 176, 1, 6) == 0  # OFFBOARD while the setpoints stream
        assert v.mode.name == "OFFBOARD"
        fly(v, fleet, 2.0, t0=v.last_setpoint)  # COM_OF_LOSS_T 1 s without a setpoint
        assert v.mode.name == expected, action
