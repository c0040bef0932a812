"""SET_POSITION_TARGET_* decoding: every mask gives a target or a reason, never a crash."""

from __future__ import annotations

import math
from types import SimpleNamespace

from hypothesis import given
from hypothesis import strategies as st

from sim.geo import Origin
from sim.setpoints import Target, decode, decode_global

FRAMES = (1, 7, 8, 9)
ORIGIN = Origin()


def msg(mask, frame=1, x=1.0, y=2.0, z=-3.0, vx=0.5, vy=-0.5, vz=0.1, yaw=0.3, yaw_rate=0.2,
        afx=0.2, afy=0.1, afz=-0.3):
    return SimpleNamespace(type_mask=mask, coordinate_frame=frame, x=x, y=y, z=z, vx=vx, vy=vy,
                           vz=vz, yaw=yaw, yaw_rate=yaw_rate, afx=afx, afy=afy, afz=afz)


def gmsg(mask, frame=6, lat=ORIGIN.lat + 1e-4, lon=ORIGIN.lon, alt=10.0, **kw):
    m = msg(mask, frame, **kw)
    m.lat_int, m.lon_int, m.alt = int(round(lat * 1e7)), int(round(lon * 1e7)), alt
    return m


HOME = (10.0, 20.0, 0.0)
HERE = (11.0, 19.0, 5.0)


def test_the_masks_real_clients_send():
    v = decode(msg(3527), FRAMES, HERE, HOME, 0.0)            # velocity only
    assert v.kind == "velocity" and v.velocity == (-0.5, 0.5, -0.1) and v.yaw is None
    mavsdk = decode(msg(2503), FRAMES, HERE, HOME, 0.0)       # MAVSDK: velocity + yaw
    assert mavsdk.yaw == 0.3 and mavsdk.yaw_rate is None
    rate = decode(msg(1479), FRAMES, HERE, HOME, 0.0)         # velocity + yaw rate
    assert rate.yaw is None and rate.yaw_rate == 0.2
    pos = decode(msg(3576), FRAMES, HERE, HOME, 0.0)          # position only, from home
    assert pos.kind == "position" and pos.position == (12.0, 21.0, 3.0)
    proxy = decode(msg(4039, frame=8), FRAMES, HERE, HOME, math.pi / 2)  # MAVProxy, body frame
    assert isinstance(proxy, Target)
    assert math.isclose(proxy.velocity[0], 0.5) and math.isclose(proxy.velocity[1], 0.5)


def test_acceleration_setpoints_as_copter_and_px4_take_them():
    full = decode(msg(0), FRAMES, HERE, HOME, 0.0)            # type_mask 0: everything used
    assert full.kind == "position+velocity+acceleration"
    assert full.acceleration == (0.1, 0.2, 0.3)
    acc = decode(msg(0x0C3F), FRAMES, HERE, HOME, 0.0)        # acceleration only
    assert acc.kind == "acceleration" and acc.position is None and acc.velocity is None
    velacc = decode(msg(0x0C07), FRAMES, HERE, HOME, 0.0)
    assert velacc.kind == "velocity+acceleration"
    posacc = msg(0x0C38)                                      # position + acceleration
    assert "needs velocity" in decode(posacc, FRAMES, HERE, HOME, 0.0)
    assert decode(posacc, FRAMES, HERE, HOME, 0.0, px4=True).kind == "position+acceleration"
    force = msg(0x0C3F | 0x200)                               # a force setpoint
    assert "force" in decode(force, FRAMES, HERE, HOME, 0.0)
    assert "force" in decode(force, FRAMES, HERE, HOME, 0.0, px4=True)
    body = decode(msg(0x0C3F, frame=8, afx=1.0, afy=0.0), FRAMES, HERE, HOME, math.pi / 2)
    assert math.isclose(body.acceleration[0], 1.0) and abs(body.acceleration[1]) < 1e-12


def test_offsets_and_refusals():
    off = decode(msg(3576, frame=7), FRAMES, HERE, HOME, 0.0)
    assert off.position == (13.0, 20.0, 8.0)
    assert "frame" in decode(msg(3527, frame=6), FRAMES, HERE, HOME, 0.0)
    assert "frame" in decode(msg(3527, frame=7), (1, 8), HERE, HOME, 0.0)
    assert "NaN" in decode(msg(3527, vx=float("nan")), FRAMES, HERE, HOME, 0.0)
    assert "partial" in decode(msg(3527 & ~1), FRAMES, HERE, HOME, 0.0)
    assert "no position" in decode(msg(0x0FFF), FRAMES, HERE, HOME, 0.0)


def test_global_int_frames():
    rel = decode_global(gmsg(3576, frame=6, alt=10.0), ORIGIN.to_local, HOME)
    assert rel.kind == "position"
    assert abs(rel.position[0]) < 1e-6 and 11.0 < rel.position[1] < 11.2
    assert rel.position[2] == 10.0                               # above home (up 0)
    terrain = decode_global(gmsg(3576, frame=11, alt=10.0), ORIGIN.to_local, (0, 0, 4.0))
    assert terrain.position[2] == 14.0                           # treated as relative
    amsl = decode_global(gmsg(3576, frame=5, alt=ORIGIN.alt + 7.0), ORIGIN.to_local, HOME)
    assert math.isclose(amsl.position[2], 7.0)
    vel = decode_global(gmsg(3527, frame=6), ORIGIN.to_local, HOME)
    assert vel.velocity == (-0.5, 0.5, -0.1)
    posvel = decode_global(gmsg(0x0DC0, frame=6), ORIGIN.to_local, HOME)
    assert posvel.kind == "position+velocity"
    assert decode_global(gmsg(0, frame=6), ORIGIN.to_local, HOME).acceleration is None  # Copter
    assert "frame" in decode_global(gmsg(3576, frame=1), ORIGIN.to_local, HOME)
    assert "out of range" in decode_global(gmsg(3576, lat=95.0), ORIGIN.to_local, HOME)


@given(st.integers(0, 0xFFFF), st.sampled_from([0, 1, 6, 7, 8, 9, 12]),
       st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=11, max_size=11),
       st.booleans())
def test_any_mask_frame_and_values_give_a_target_or_a_reason(mask, frame, values, px4):
    names = ("x", "y", "z", "vx", "vy", "vz", "yaw", "yaw_rate", "afx", "afy", "afz")
    m = msg(mask, frame, **dict(zip(names, values, strict=True)))
    out = decode(m, FRAMES, HERE, HOME, 1.0, px4=px4)
    if isinstance(out, Target):
        assert frame in FRAMES
        assert not (mask & 0x200 and out.acceleration is not None)
        for vec in (out.position, out.velocity, out.acceleration):
            assert vec is None or all(math.isfinite(c) for c in vec)
    else:
        assert isinstance(out, str) and out


@given(st.integers(0, 0xFFFF), st.sampled_from([0, 5, 6, 11, 3]),
       st.integers(-2**31, 2**31 - 1), st.integers(-2**31, 2**31 - 1),
       st.floats(allow_nan=True, allow_infinity=True), st.booleans())
def test_any_global_setpoint_gives_a_target_or_a_reason(mask, frame, lat, lon, alt, px4):
    m = gmsg(mask, frame)
    m.lat_int, m.lon_int, m.alt = lat, lon, alt
    out = decode_global(m, ORIGIN.to_local, HOME, px4=px4)
    if isinstance(out, Target):
        assert out.position is None or all(math.isfinite(c) for c in out.position)
    else:
        assert isinstance(out, str) and out
