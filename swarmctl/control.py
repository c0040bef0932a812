"""The per-agent control law: a pure function of the agent's own row, its neighbours' newest
states, the active mode and the limits.

With the mode given as the field v = T p + t (its coordinates on the complete basis
{t_a, E_ab} are t_a and T_ab, docs/architecture.md), agent i commands

    u_i = -h k_i sum_j w_ij (p_i - p_j) + sum_a t_a sum_j mu^{t_a}_ij (p_i - p_j)
                                        + sum_ab T_ab sum_j mu^{E_ab}_ij (p_i - p_j)

Every term is a scalar times z_ij = p_i - p_j, so per mode the law collapses to
``u_i = sum_j c_ij z_ij`` with ``c_ij = -h k_i w_ij + sum_c kappa_c mu^c_ij`` computed once per
mode switch (:func:`coefficients`); the hot path is a few float multiply-adds (:func:`command`).

Per-agent clipping (speed limit, geofence) breaks the invariance of the affine set S: a clipped
agent distorts the shape. Scaling the mode for the whole swarm does not.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from swarmctl.formation.errors import DesignError
from swarmctl.formation.row import AgentRow

# control.py is the mathematics layer's, with formation/ (docs/architecture.md): one error type for
# the layer, so a row or a mode that cannot be flown is a DesignError, named ControlError here.
ControlError = DesignError

__all__ = ["AgentRow", "ControlError", "Limits", "ModeSchedule", "Output", "coefficients",
           "command", "formation_velocity", "stale_neighbours", "tick_index"]


def coefficients(
    row: AgentRow, h: float, T: Sequence[Sequence[float]], t: Sequence[float]
) -> tuple[float, ...]:
    """c_ij = -h k_i w_ij + sum_a t_a mu^{t_a}_ij + sum_ab T_ab mu^{E_ab}_ij, one per neighbour."""
    m = len(t)
    kappa = [float(v) for v in t] + [float(T[a][b]) for a in range(m) for b in range(m)]
    if len(kappa) != len(row.mu):
        raise ControlError(
            f"agent {row.id}: mode of dimension {m} but the row is {row.dimension}D"
        )
    out = []
    for j, w in enumerate(row.weights):
        c = -h * row.k * w
        for kc, mu_c in zip(kappa, row.mu, strict=True):
            if kc:
                c += kc * mu_c[j]
        out.append(c)
    return tuple(out)


@dataclass(frozen=True)
class Limits:
    """Speed limit (m/s), geofence in the swarm frame (ENU), altitude hold for 2D formations.

    The geofence is a box ``fence_min``..``fence_max`` and/or a horizontal radius around the swarm
    origin. ``altitude`` is the 2D layer (swarm-frame z); ``altitude_gain`` the P gain of its vz
    loop (1/s).
    """

    max_speed: float
    fence_min: tuple[float, float, float] | None = None
    fence_max: tuple[float, float, float] | None = None
    fence_radius: float | None = None
    altitude: float = 5.0
    altitude_gain: float = 1.0


@dataclass(frozen=True)
class Output:
    """One tick's velocity command (ENU) and why it was changed."""

    v: tuple[float, float, float]
    speed_clipped: bool
    fence_clipped: bool
    hold: bool


def formation_velocity(
    own: Sequence[float], others: Sequence[Sequence[float]], coeffs: Sequence[float], m: int
) -> list[float]:
    """u_i = sum_j c_ij (p_i - p_j) over the first m coordinates (plain floats: tiny sizes)."""
    u = [0.0] * m
    for c, pj in zip(coeffs, others, strict=True):
        for a in range(m):
            u[a] += c * (own[a] - pj[a])
    return u


def command(
    own: Sequence[float],
    others: Sequence[Sequence[float]],
    coeffs: Sequence[float],
    m: int,
    limits: Limits,
    dt: float,
    hold: bool = False,
    u: Sequence[float] | None = None,
) -> Output:
    """The velocity setpoint of one tick: formation law (or zero in hold), altitude loop in 2D,
    then the geofence (never cross a face within the next period dt), then the speed limit.

    ``u`` (length m), when given, is the formation velocity to fly instead of the law's (or
    the hold's zero): the collision-avoidance filter's output (swarmctl/avoidance.py), which
    already respects the fence and the speed limit, so they find nothing to clip."""
    if u is not None:
        u = list(u)
    elif hold:
        u = [0.0] * m
    else:
        u = formation_velocity(own, others, coeffs, m)
    if m == 2:
        vz = limits.altitude_gain * (limits.altitude - own[2])
        vz = max(-limits.max_speed, min(limits.max_speed, vz))
        v = [u[0], u[1], vz]
    else:
        v = u
    fence = False
    if limits.fence_min is not None and limits.fence_max is not None:
        for a in range(3):
            hi = max(0.0, (limits.fence_max[a] - own[a]) / dt)
            lo = min(0.0, (limits.fence_min[a] - own[a]) / dt)
            if v[a] > hi:
                v[a] = hi
                fence = True
            elif v[a] < lo:
                v[a] = lo
                fence = True
    if limits.fence_radius is not None:
        # radial component outward, limited so that the next period never ends beyond the circle
        r = math.hypot(own[0], own[1])
        if r > 1e-9:
            ex, ey = own[0] / r, own[1] / r
            radial = v[0] * ex + v[1] * ey
            allowed = max(0.0, (limits.fence_radius - r) / dt)
            if radial > allowed:
                v[0] -= (radial - allowed) * ex
                v[1] -= (radial - allowed) * ey
                fence = True
    speed = False
    axes = 2 if m == 2 else 3  # 2D: the altitude loop is limited on its own
    norm = math.sqrt(sum(v[a] * v[a] for a in range(axes)))
    if norm > limits.max_speed:
        scale = limits.max_speed / norm
        for a in range(axes):
            v[a] *= scale
        speed = True
    return Output((v[0], v[1], v[2]), speed, fence, hold)


def tick_index(now: float, period: float) -> int:
    """Index of the first tick strictly after ``now``; tick k runs at k * period (shared clock)."""
    return math.floor(now / period) + 1


def stale_neighbours(
    ids: Sequence[int], sample_times: Sequence[float | None], now: float, stale_after: float
) -> tuple[int, ...]:
    """Neighbours never heard from or whose newest state is older than stale_after."""
    return tuple(
        nid
        for nid, t in zip(ids, sample_times, strict=True)
        if t is None or now - t > stale_after
    )


# A tick at k*period counts as "at or after" t_a if it is within this of t_a: every agent computes
# k*period identically, so all of them decide the same way even when t_a sits exactly on a tick.
ACTIVATION_EPS = 1e-6


# Bounds on what a ground station can plausibly send: it numbers its modes one by one and
# schedules them a fraction of a second ahead; its epoch is its start time.
MAX_SEQ_JUMP = 1000
MAX_ACTIVATION_AHEAD = 60.0  # s
MAX_CLOCK_SKEW = 5.0  # s an epoch may lie ahead of this host's clock


def _order(mode: Any) -> tuple[int, int]:
    return getattr(mode, "epoch", 0), mode.seq


class ModeSchedule:
    """Which mode is active on a tick: the newest mode, by (epoch, seq), whose activation time
    has come.

    A mode with activation time t_a takes effect on the first tick at or after t_a on every agent,
    so all agents switch on the same tick. Modes not newer than one already seen are ignored
    (duplicates, replays, late joiners' query answers racing the publication); a newer epoch (a
    restarted ground station) supersedes everything of the older ones, pending modes included.
    """

    def __init__(self, initial: Any) -> None:
        self.active = initial
        self.pending: list[Any] = []
        self.newest = _order(initial)

    def implausible(self, mode: Any, now: float) -> str | None:
        """Why `mode` cannot come from a working ground station (to be dropped and counted):
        a sequence jump, an activation time or an epoch far beyond what a GCS sends."""
        epoch, seq = _order(mode)
        if epoch == self.newest[0] and seq > self.newest[1] + MAX_SEQ_JUMP:
            return f"sequence number {seq} jumps more than {MAX_SEQ_JUMP} past {self.newest[1]}"
        if mode.activate_at > now + MAX_ACTIVATION_AHEAD:
            return (f"activation {mode.activate_at - now:.0f} s ahead (at most "
                    f"{MAX_ACTIVATION_AHEAD:g})")
        if epoch > now + MAX_CLOCK_SKEW:
            return f"epoch {epoch} lies {epoch - now:.0f} s in the future"
        return None

    def offer(self, mode: Any) -> bool:
        order = _order(mode)
        if order <= self.newest:
            return False
        if order[0] > self.newest[0]:
            self.pending = []
        self.newest = order
        self.pending.append(mode)
        return True

    def at_tick(self, tick_time: float) -> bool:
        """Advance to ``tick_time``; True when the active mode changed on this tick."""
        due = [m for m in self.pending if m.activate_at <= tick_time + ACTIVATION_EPS]
        if not due:
            return False
        newest = max(due, key=_order)
        self.pending = [m for m in self.pending if _order(m) > _order(newest)]
        self.active = newest
        return True
