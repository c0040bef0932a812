"""The kinematic model: first-order lag, limits, ground, wind, yaw and attitude."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.physics import LAND, POS, TAU, VEL, Fleet


def fleet(n=1, wind=(0.0, 0.0, 0.0)):
    f = Fleet(np.zeros((n, 3)), np.zeros(n), np.tile(wind, (n, 1)))
    f.armed[:] = True
    return f


def run(f, seconds, dt=0.01):
    for _ in range(int(round(seconds / dt))):
        f.step(dt)


def test_velocity_follows_with_a_first_order_lag_and_lifts_off():
    f = fleet()
    f.ctrl[0] = VEL
    f.v_sp[0] = (1.0, 0.0, 0.5)
    run(f, TAU)
    assert 0.4 < f.vel[0, 0] < 0.8          # about 1 - 1/e after one time constant
    run(f, 3.0)
    assert np.allclose(f.vel[0], (1.0, 0.0, 0.5), atol=1e-3)
    assert not f.landed[0] and f.pos[0, 2] > 1.0


def test_position_control_converges_and_respects_limits():
    f = fleet()
    f.ctrl[0] = POS
    f.p_sp[0] = (100.0, 0.0, 10.0)
    max_h = max_up = 0.0
    for _ in range(3000):
        f.step(0.01)
        max_h = max(max_h, np.hypot(*f.vel[0, :2]))
        max_up = max(max_up, f.vel[0, 2])
    assert max_h <= f.vmax_xy[0] + 1e-9 and max_up <= f.vmax_up[0] + 1e-9
    assert np.allclose(f.pos[0], (100.0, 0.0, 10.0), atol=0.05)


def test_land_touches_down_and_stays():
    f = fleet()
    f.landed[0] = False
    f.pos[0] = (0.0, 0.0, 2.0)
    f.p_sp[0] = f.pos[0]
    f.ctrl[0] = LAND
    run(f, 6.0)
    assert f.landed[0] and f.pos[0, 2] == 0.0 and np.all(f.vel[0] == 0)


def test_wind_drifts_in_velocity_control_only_in_the_air():
    f = fleet(wind=(1.0, 0.0, 0.0))
    run(f, 1.0)
    assert f.pos[0, 0] == 0.0                      # on the ground: no drift
    f.ctrl[0] = VEL
    f.v_sp[0] = (0.0, 0.0, 1.0)
    run(f, 3.0)
    assert f.pos[0, 0] > 1.5


def test_yaw_setpoint_and_tilt_direction():
    f = fleet()
    f.landed[0] = False
    f.pos[0, 2] = 5.0
    f.ctrl[0] = VEL
    f.yaw_sp[0] = np.pi / 2                        # face east
    run(f, 3.0)
    assert abs(f.yaw[0] - np.pi / 2) < 0.01
    f.v_sp[0] = (2.0, 0.0, 0.0)                    # accelerate east = forward
    f.step(0.01)
    assert f.pitch[0] < -0.05 and abs(f.roll[0]) < 0.02 * abs(f.pitch[0])


def test_disarmed_in_the_air_falls():
    f = fleet()
    f.armed[0] = False
    f.landed[0] = False
    f.pos[0, 2] = 20.0
    run(f, 1.0)
    assert 14.0 < f.pos[0, 2] < 16.5


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.floats(-30, 30), st.floats(-30, 30), st.floats(-10, 10)),
                min_size=1, max_size=5))
def test_random_velocity_setpoints_never_break_limits(sps):
    f = fleet(len(sps))
    f.ctrl[:] = VEL
    f.v_sp[:] = np.array(sps)
    for _ in range(200):
        f.step(0.01)
        assert np.all(np.hypot(f.vel[:, 0], f.vel[:, 1]) <= f.vmax_xy + 1e-9)
        assert np.all(f.vel[:, 2] <= f.vmax_up + 1e-9)
        assert np.all(f.pos[:, 2] >= f.home[:, 2])
        assert np.all(np.isfinite(f.pos))
