"""Kinematic multicopter model for N vehicles at once (numpy arrays, one row per vehicle).

Commanded velocity v_c comes from the active control (ENU, metres, seconds):
  VEL:  v_c = v_sp
  POS:  v_c = K_p (p_sp - p) + v_ff          (horizontal and vertical parts clamped apart)
  LAND: v_c = (K_p (p_sp - p)_xy, -v_land(h))
  ACC:  v_c = v                              (no velocity loop: the acceleration setpoint acts)
and the velocity follows it with a first-order lag, an acceleration feed-forward a_ff and
acceleration limits
  dv/dt = sat_a((v_c - v) / tau + a_ff),   |v_xy| <= v_max_xy,  -v_max_dn <= v_z <= v_max_up,
where the landing descent rate depends on the height h above the ground: v_land_high above
land_alt_hi, v_land below land_alt_lo, linear between (ArduPilot: LAND_SPEED_HIGH above
LAND_ALT_LOW, LAND_SPEED below, a step; PX4: MPC_Z_VEL_MAX_DN above MPC_LAND_ALT1, MPC_LAND_SPEED
below MPC_LAND_ALT2),
the ground velocity adds the wind, p' = v + w (only in the air), and the ground (each vehicle's
home altitude) stops any descent. Roll/pitch are the tilt that produces the horizontal
acceleration, tan(pitch) = -a_fwd / g, tan(roll) = a_right / g; yaw follows a yaw or yaw-rate
setpoint with a rate limit (yaw_rate_max, per vehicle: CONDITION_YAW sets it).
"""

from __future__ import annotations

import numpy as np

G = 9.80665
KP_POS = 1.0          # 1/s: position error -> velocity
KP_YAW = 2.0          # 1/s
TAU = 0.3             # s: velocity lag
ACC_XY = 5.0          # m/s^2
ACC_Z = 3.0
YAW_RATE_MAX = np.radians(90.0)

IDLE, VEL, POS, LAND, ACC = 0, 1, 2, 3, 4


class Fleet:
    """The true state of every vehicle, plus what its controller is tracking."""

    def __init__(self, homes: np.ndarray, yaws_deg: np.ndarray, wind: np.ndarray) -> None:
        n = homes.shape[0]
        self.n = n
        self.home = homes.astype(float).copy()
        self.pos = self.home.copy()
        self.vel = np.zeros((n, 3))     # air-relative velocity (what the controller shapes)
        self.gvel = np.zeros((n, 3))    # ground velocity = vel + wind
        self.acc = np.zeros((n, 3))
        self.yaw = np.radians(yaws_deg.astype(float))  # heading: clockwise from north
        self.yaw_rate = np.zeros(n)
        self.roll = np.zeros(n)
        self.pitch = np.zeros(n)
        self.wind = wind.astype(float).copy()
        self.armed = np.zeros(n, bool)
        self.landed = np.ones(n, bool)
        self.taking_off = np.zeros(n, bool)
        self.ctrl = np.full(n, IDLE, np.int8)
        self.v_sp = np.zeros((n, 3))
        self.p_sp = self.home.copy()
        self.v_ff = np.zeros((n, 3))
        self.a_ff = np.zeros((n, 3))    # acceleration setpoint / feed-forward, ENU m/s^2
        self.yaw_sp = np.full(n, np.nan)
        self.yaw_rate_sp = np.full(n, np.nan)
        self.yaw_rate_max = np.full(n, YAW_RATE_MAX)
        self.vmax_xy = np.full(n, 5.0)
        self.vmax_up = np.full(n, 2.5)
        self.vmax_dn = np.full(n, 1.5)
        self.land_speed = np.full(n, 0.5)       # final descent rate, m/s
        self.land_speed_high = np.full(n, 1.5)  # descent rate high above the ground, m/s
        self.land_alt_lo = np.full(n, 10.0)     # below this height: land_speed, m
        self.land_alt_hi = np.full(n, 10.0)     # above this height: land_speed_high, m
        self.battery_used_mah = np.zeros(n)
        self.battery_capacity_mah = np.full(n, 5000.0)

    def hold_here(self, i: int) -> None:
        """Position control at the current position (what 'stop and hold' means)."""
        self.p_sp[i] = self.pos[i]
        self.v_ff[i] = 0.0
        self.a_ff[i] = 0.0
        self.ctrl[i] = POS if not self.landed[i] else IDLE

    def step(self, dt: float) -> None:
        n = self.n
        vc = np.zeros((n, 3))
        ctrl = self.ctrl
        vel_m = ctrl == VEL
        vc[vel_m] = self.v_sp[vel_m]
        pos_m = ctrl == POS
        vc[pos_m] = KP_POS * (self.p_sp[pos_m] - self.pos[pos_m]) + self.v_ff[pos_m]
        land_m = ctrl == LAND
        vc[land_m, :2] = KP_POS * (self.p_sp[land_m, :2] - self.pos[land_m, :2])
        vc[land_m, 2] = -self.descent_rate(land_m)
        acc_m = ctrl == ACC
        vc[acc_m] = self.vel[acc_m]
        vc[~self.armed] = 0.0
        vc = self._clamp_velocity(vc)
        a_ff = np.where((self.armed & ((ctrl == VEL) | pos_m | acc_m))[:, None], self.a_ff, 0.0)

        # lift-off: an armed vehicle on the ground leaves it only when asked to climb
        lift = self.landed & self.armed & ((vc[:, 2] > 0.05) | (acc_m & (a_ff[:, 2] > 0.05)))
        self.landed &= ~lift
        vc[self.landed] = 0.0

        a = (vc - self.vel) / TAU + a_ff
        axy = np.hypot(a[:, 0], a[:, 1])
        scale = np.minimum(1.0, ACC_XY / np.maximum(axy, 1e-9))
        a[:, :2] *= scale[:, None]
        a[:, 2] = np.clip(a[:, 2], -ACC_Z, ACC_Z)
        a[self.landed] = 0.0
        falling = ~self.armed & ~self.landed  # motors off in the air: ballistic fall
        vz_fall = self.vel[falling, 2] - G * dt
        self.vel = self._clamp_velocity(self.vel + a * dt)
        self.vel[falling, 2] = vz_fall
        a[falling] = (0.0, 0.0, -G)
        self.vel[self.landed] = 0.0
        self.acc = a
        air = ~self.landed
        self.gvel = self.vel + self.wind * air[:, None]
        self.pos += self.gvel * dt

        ground = self.home[:, 2]
        touch = air & (self.pos[:, 2] <= ground) & (self.gvel[:, 2] <= 0.0)
        self.pos[touch, 2] = ground[touch]
        self.vel[touch] = 0.0
        self.gvel[touch] = 0.0
        self.landed |= touch

        rate = np.zeros(n)
        has_yaw = np.isfinite(self.yaw_sp)
        err = np.angle(np.exp(1j * (self.yaw_sp[has_yaw] - self.yaw[has_yaw])))
        rate[has_yaw] = KP_YAW * err
        has_rate = ~has_yaw & np.isfinite(self.yaw_rate_sp)
        rate[has_rate] = self.yaw_rate_sp[has_rate]
        rate = np.clip(rate, -self.yaw_rate_max, self.yaw_rate_max)
        rate[self.landed | ~self.armed] = 0.0
        self.yaw_rate = rate
        self.yaw = np.mod(self.yaw + rate * dt, 2 * np.pi)

        fwd = a[:, 0] * np.sin(self.yaw) + a[:, 1] * np.cos(self.yaw)
        right = a[:, 0] * np.cos(self.yaw) - a[:, 1] * np.sin(self.yaw)
        self.pitch = -np.arctan2(fwd, G)
        self.roll = np.arctan2(right, G)

        current = np.where(self.armed, np.where(self.landed, 2.0, 18.0), 0.5)  # A
        self.battery_used_mah += current * dt / 3.6

    def descent_rate(self, rows) -> np.ndarray:
        """The landing descent rate (m/s, positive down) of the vehicles rows at their height."""
        h = self.pos[rows, 2] - self.home[rows, 2]
        lo, hi = self.land_alt_lo[rows], self.land_alt_hi[rows]
        frac = np.clip((h - lo) / np.maximum(hi - lo, 1e-6), 0.0, 1.0)
        slow, fast = self.land_speed[rows], self.land_speed_high[rows]
        return slow + (np.maximum(fast, slow) - slow) * frac

    def _clamp_velocity(self, v: np.ndarray) -> np.ndarray:
        sxy = np.hypot(v[:, 0], v[:, 1])
        scale = np.minimum(1.0, self.vmax_xy / np.maximum(sxy, 1e-9))
        out = v.copy()
        out[:, :2] *= scale[:, None]
        out[:, 2] = np.clip(out[:, 2], -self.vmax_dn, self.vmax_up)
        return out

    def battery(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(voltage V, current A, remaining %) of a 4S pack, linear in the charge used."""
        frac = np.clip(1.0 - self.battery_used_mah / self.battery_capacity_mah, 0.0, 1.0)
        volts = 14.0 + 2.8 * frac
        current = np.where(self.armed, np.where(self.landed, 2.0, 18.0), 0.5)
        return volts, current, 100.0 * frac
