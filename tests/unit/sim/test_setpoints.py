"""SET_POSITION_TARGET_LOCAL_NED decoding: every mask gives a target or a reason, never a crash."""

from __future__ import annotations

import math
from types import SimpleNamespace

from hypothesis import given
from hypothesis import strategies as st

from sim.setpoints import Target, decode

FRAMES = (1, 7, 8, 9)


def msg(mask, frame=1, x=1.0, y=2.0, z=-3.0, vx=0.5, vy=-0.5, vz=0.1, yaw=0.3, yaw_rate=0.2):
    return SimpleNamespace(type_mask=mask, coordinate_frame=frame, x=x, y=y, z=z, vx=vx, vy=vy,
                           vz=vz, yaw=yaw, yaw_rate=yaw_rate)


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


def test_offsets_and_refusals():
    off = decode(msg(3576, frame=7), FRAMES, HERE, HOME, 0.0)
    assert off.position == (13.0, 20.0, 8.0)
    assert "acceleration" in decode(msg(0), FRAMES, HERE, HOME, 0.0)
    assert "frame" in decode(msg(3527, frame=6), FRAMES, HERE, HOME, 0.0)
    assert "frame" in decode(msg(3527, frame=7), (1, 8), HERE, HOME, 0.0)
    assert "NaN" in decode(msg(3527, vx=float("nan")), FRAMES, HERE, HOME, 0.0)
    assert "partial" in decode(msg(3527 & ~1), FRAMES, HERE, HOME, 0.0)
    assert "neither" in decode(msg(0x0FFF), FRAMES, HERE, HOME, 0.0)


@given(st.integers(0, 0xFFFF), st.sampled_from([0, 1, 6, 7, 8, 9, 12]),
       st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=8, max_size=8))
def test_any_mask_frame_and_values_give_a_target_or_a_reason(mask, frame, values):
    out = decode(msg(mask, frame, *values), FRAMES, HERE, HOME, 1.0)
    if isinstance(out, Target):
        assert mask & 0x1C0 == 0x1C0 and frame in FRAMES
        for vec in (out.position, out.velocity):
            assert vec is None or all(math.isfinite(c) for c in vec)
    else:
        assert isinstance(out, str) and out
