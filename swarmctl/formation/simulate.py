"""Offline closed-loop trajectories of an affine formation.

The closed loop of the paper (sign corrected, paper-notes §1) for positions P (n x m, one row per
agent) is linear:

    dP/dt = A P,    A = -h K L + kappa Lmu        (i.e. p' = (A ⊗ I_m) p)

so the reference solution is exact, P(t) = expm(A t) P(0) (`simulate_exact`). Forward Euler is
not used for reference trajectories: on a rotation it multiplies the size by sqrt(1 + (kappa dt)^2)
every step (paper-notes §7; `euler_growth_factor`).

What a real swarm adds breaks linearity or continuity, and is integrated by `simulate` with RK4
(or the exact per-period map where that is exact):

* per-agent speed saturation  u_i <- u_i min(1, v_max / |u_i|)   (breaks the invariance of S),
* zero-order hold with control period dt: u held between ticks t_k = k dt; for the integrator
  plant this is exactly P_{k+1} = P_k + dt A P_k (Euler is the *true* discrete-time system here),
* transport delay tau: u(t) = A P(t - tau), with P(s) = P(0) for s < 0 (history buffer),
* first-order vehicle velocity lag T_v: dV/dt = (u - V) / T_v, dP/dt = V, V(0) = 0,
* a per-agent command filter u <- F(t, P, u) (e.g. collision avoidance, swarmctl.avoidance):
  a callable, so this module stays pure mathematics and knows nothing of what it filters.

A swarm-level scaling kappa (multiplying the whole Lmu) keeps S invariant; per-agent saturation
does not.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse

from swarmctl.formation.errors import FormationError


class SimulationError(FormationError):
    """Bad simulation input (times, initial condition, variant parameters)."""


Matrix = np.ndarray | scipy.sparse.spmatrix | scipy.sparse.sparray


@dataclass(frozen=True)
class Trajectory:
    """Sampled trajectory: positions and velocities at `times`, shape (T, n, m)."""

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    method: str  # "expm", "zoh" (exact per-period map) or "rk4"
    steps: int = 0  # matrix products (expm) or integration steps taken

    @property
    def final(self) -> np.ndarray:
        return self.positions[-1]

    def speeds(self) -> np.ndarray:
        """|v_i(t)| for every sample and agent, shape (T, n)."""
        return np.linalg.norm(self.velocities, axis=2)


@dataclass(frozen=True)
class Variant:
    """What the simulated swarm adds to the ideal continuous linear loop (None/0 = absent)."""

    saturate: float | None = None  # per-agent speed limit v_max [m/s]
    period: float | None = None  # zero-order-hold control period [s]
    delay: float = 0.0  # transport delay tau [s]
    lag: float | None = None  # first-order vehicle velocity time constant [s]
    step: float | None = None  # RK4 step [s]; default from the spectral radius of A
    # command filter U = filter(t, P, U_nom), (n, m) arrays, applied before the speed limit
    # (every RK4 stage; once per period with a ZOH period). P: the current true positions.
    filter: Callable[[float, np.ndarray, np.ndarray], np.ndarray] | None = None

    def __post_init__(self) -> None:
        for name in ("saturate", "period", "lag", "step"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise SimulationError(
                    f"{name} must be a positive finite number, got {value!r}; "
                    f"omit it to leave that effect out"
                )
        if not (math.isfinite(self.delay) and self.delay >= 0):
            raise SimulationError(f"delay must be >= 0 seconds, got {self.delay!r}")

    @property
    def is_linear(self) -> bool:
        """True when the loop is the ideal continuous linear one (exact expm applies)."""
        return (
            self.saturate is None and self.period is None and self.delay == 0 and self.lag is None
            and self.filter is None
        )


def closed_loop_matrix(h: float, KL: Matrix, Lmu: Matrix, scale: float = 1.0) -> Matrix:
    """A = -h K L + kappa Lmu (paper-notes §1), the n x n matrix of dP/dt = A P."""
    return -h * KL + scale * Lmu


def sample_times(
    duration: float, dt: float | None = None, samples: int | None = None
) -> np.ndarray:
    """Uniform sample times 0..duration, either every `dt` seconds or `samples` of them."""
    if not (math.isfinite(duration) and duration > 0):
        raise SimulationError(f"duration must be a positive number of seconds, got {duration!r}")
    if dt is not None and samples is not None:
        raise SimulationError("give either dt or samples, not both")
    if samples is not None:
        if samples < 2:
            raise SimulationError(f"samples must be at least 2, got {samples}")
        return np.linspace(0.0, duration, int(samples))
    dt = duration / 500 if dt is None else dt
    if not (math.isfinite(dt) and dt > 0):
        raise SimulationError(f"dt must be a positive number of seconds, got {dt!r}")
    count = int(round(duration / dt))
    if count < 1:
        raise SimulationError(f"dt = {dt} s is longer than the duration {duration} s")
    if count > 200_000:
        raise SimulationError(
            f"{count + 1} samples (duration {duration} s / dt {dt} s) is too many; raise dt"
        )
    return np.linspace(0.0, count * dt, count + 1)


def euler_growth_factor(omega: float, dt: float) -> float:
    """|1 + i omega dt| = sqrt(1 + (omega dt)^2): Euler's size gain per step on a rotation."""
    return math.hypot(1.0, omega * dt)


def spectral_bound(A: Matrix) -> float:
    """Cheap upper bound of the spectral radius of A: min(||A||_1, ||A||_inf)."""
    if scipy.sparse.issparse(A):
        absA = abs(A)
        return float(min(absA.sum(axis=0).max(), absA.sum(axis=1).max()))
    absA = np.abs(A)
    return float(min(absA.sum(axis=0).max(), absA.sum(axis=1).max()))


def _check(A: Matrix, P0: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    P0 = np.asarray(P0, dtype=float)
    times = np.asarray(times, dtype=float)
    if P0.ndim != 2:
        raise SimulationError(f"initial positions must be an (n, m) array, got shape {P0.shape}")
    n = P0.shape[0]
    if A.shape != (n, n):
        raise SimulationError(
            f"closed-loop matrix is {A.shape[0]}x{A.shape[1]} but the initial condition has "
            f"{n} agents; give one initial position per agent"
        )
    if not np.all(np.isfinite(P0)):
        raise SimulationError("initial positions contain NaN or infinity")
    if times.ndim != 1 or times.size < 1 or times[0] < 0 or np.any(np.diff(times) < 0):
        raise SimulationError("sample times must be a non-empty, non-decreasing list from t >= 0")
    return P0, times


def simulate_exact(A: Matrix, P0: np.ndarray, times: np.ndarray) -> Trajectory:
    """P(t) = expm(A t) P(0) at every sample time, V(t) = A P(t).

    One expm per distinct sample gap (one only for uniform times), then repeated multiplication:
    P(t_{k+1}) = expm(A (t_{k+1} - t_k)) P(t_k). Exact up to round-off for any n.
    """
    P0, times = _check(A, P0, times)
    if not np.all(np.isfinite(A.data if scipy.sparse.issparse(A) else A)):
        raise SimulationError("the closed-loop matrix contains NaN or infinity")
    Ad = A.toarray() if scipy.sparse.issparse(A) else np.asarray(A, dtype=float)
    gaps = np.diff(np.concatenate([[0.0], times]))
    cache: dict[float, np.ndarray] = {}
    positions = np.empty((times.size, *P0.shape))
    P = P0
    for k, gap in enumerate(gaps):
        if gap > 0:
            key = round(float(gap), 12)
            if key not in cache:
                cache[key] = scipy.linalg.expm(Ad * gap)
            with np.errstate(over="ignore", invalid="ignore"):
                P = cache[key] @ P
            if not np.all(np.isfinite(P)):
                raise SimulationError(
                    f"the trajectory overflowed at t = {times[k]:.4g} s (an unstable or growing "
                    f"mode); shorten the duration or lower the motion scale"
                )
        positions[k] = P
    # V = A P for all samples in one product (n x n) @ (n x T m); sparse A stays sparse
    flat = positions.transpose(1, 0, 2).reshape(P0.shape[0], -1)
    velocities = np.asarray(A @ flat).reshape(P0.shape[0], times.size, -1).transpose(1, 0, 2)
    return Trajectory(times, positions, velocities, "expm", int(np.count_nonzero(gaps)))


def _saturate(U: np.ndarray, vmax: float | None) -> np.ndarray:
    if vmax is None:
        return U
    speed = np.linalg.norm(U, axis=1, keepdims=True)
    return U * np.minimum(1.0, vmax / np.maximum(speed, 1e-300))


@dataclass(frozen=True)
class _Interval:
    """One integration step [t0, t0 + h]: positions and their derivatives at both ends."""

    t0: float
    P0: np.ndarray
    D0: np.ndarray
    P1: np.ndarray
    D1: np.ndarray


def _hermite(iv: _Interval, h: float, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Hermite interpolation of P and dP/dt inside one step (exact for a held command)."""
    s = (t - iv.t0) / h
    s2, s3 = s * s, s * s * s
    P = (
        (2 * s3 - 3 * s2 + 1) * iv.P0
        + (s3 - 2 * s2 + s) * h * iv.D0
        + (-2 * s3 + 3 * s2) * iv.P1
        + (s3 - s2) * h * iv.D1
    )
    D = (
        (6 * s2 - 6 * s) / h * iv.P0
        + (3 * s2 - 4 * s + 1) * iv.D0
        + (-6 * s2 + 6 * s) / h * iv.P1
        + (3 * s2 - 2 * s) * iv.D1
    )
    return P, D


class _History:
    """The last few steps, so that P(t - tau) can be read back (P(s) = P(0) for s <= 0)."""

    def __init__(self, h: float, P0: np.ndarray, keep: int) -> None:
        self.h = h
        self.P0 = P0
        self.steps: deque[_Interval] = deque(maxlen=keep)
        self.first = 0  # index of steps[0]

    def push(self, iv: _Interval) -> None:
        if len(self.steps) == self.steps.maxlen:
            self.first += 1
        self.steps.append(iv)

    def at(self, s: float) -> np.ndarray:
        if s <= 1e-12 * self.h:
            return self.P0
        j = min(max(int(math.ceil(s / self.h - 1e-9)) - 1, 0), self.first + len(self.steps) - 1)
        iv = self.steps[j - self.first]
        return _hermite(iv, self.h, s)[0]


def _step_size(A: Matrix, variant: Variant, times: np.ndarray) -> float:
    """RK4 step: h rho(A) <= 1.5 (stable), aligned to the control period, the delay or else the
    sample spacing (so that samples fall on steps)."""
    span = float(times[-1])
    # RK4 is stable for |h lambda| <= 2 anywhere in the left half-plane; rho <= the norm bound
    h = variant.step or min(0.1, 1.5 / max(spectral_bound(A), 1e-9), span / 10 if span else 0.1)
    if variant.lag is not None and variant.step is None:
        h = min(h, variant.lag / 10)
    gaps = np.diff(times)
    if (
        variant.period is None
        and variant.delay == 0
        and gaps.size
        and gaps[0] > 0
        and np.allclose(gaps, gaps[0], rtol=1e-9, atol=0)
    ):
        h = gaps[0] / math.ceil(gaps[0] / h - 1e-9)
    if variant.period is not None and variant.lag is None:
        h = variant.period  # the held command makes each period an exact linear step
    elif variant.period is not None:
        h = variant.period / math.ceil(variant.period / h - 1e-9)
    elif variant.delay > 0:
        h = variant.delay / math.ceil(variant.delay / h - 1e-9)  # stages never look ahead
    return h


def simulate(
    A: Matrix, P0: np.ndarray, times: np.ndarray, variant: Variant | None = None
) -> Trajectory:
    """Closed loop with the effects in `variant`: exact expm when linear, RK4 otherwise.

    The command is u(t) = sat(F(t, P(t), A P(t - tau))) (F the optional filter, else the
    identity), held over each control period if one is given; the
    vehicle follows it exactly (dP/dt = u) or through a first-order lag (dV/dt = (u - V)/T_v).
    With a period and no lag each step is the exact map P_{k+1} = P_k + dt sat(A P(t_k - tau)).
    """
    variant = variant or Variant()
    P0, times = _check(A, P0, times)
    if variant.is_linear:
        return simulate_exact(A, P0, times)
    if not scipy.sparse.issparse(A):
        A = np.asarray(A, dtype=float)
        if A.shape[0] >= 200 and np.count_nonzero(A) < 0.1 * A.size:
            A = scipy.sparse.csr_array(A)  # the loop is local: neighbours only
    h = _step_size(A, variant, times)
    lag, tau, period = variant.lag, variant.delay, variant.period
    substeps = round(period / h) if period is not None else 1
    history = _History(h, P0, keep=int(math.ceil(tau / h)) + 3)

    def command(t: float, P: np.ndarray) -> np.ndarray:
        Pd = P if tau == 0 else history.at(t - tau)
        U = np.asarray(A @ Pd)
        if variant.filter is not None:
            U = np.asarray(variant.filter(t, P, U), dtype=float)
        return _saturate(U, variant.saturate)

    def rhs(t: float, P: np.ndarray, V: np.ndarray | None, held: np.ndarray | None):
        u = held if held is not None else command(t, P)
        if lag is None:
            return u, None
        return V, (u - V) / lag

    n_steps = int(math.ceil(times[-1] / h - 1e-9))
    positions = np.empty((times.size, *P0.shape))
    velocities = np.empty_like(positions)
    P, V = P0.copy(), (np.zeros_like(P0) if lag is not None else None)
    held = None
    k_out = 0
    while k_out < times.size and times[k_out] <= 0:  # samples at t = 0
        positions[k_out] = P0
        velocities[k_out] = 0.0 if lag is not None else command(0.0, P0)
        k_out += 1
    dP, dV = None, None
    for k in range(n_steps):
        t = k * h
        if period is not None and k % substeps == 0:
            held = command(t, P)
        if dP is None or held is not None:
            dP, dV = rhs(t, P, V, held)
        # classic RK4 on (P, V); k1 = (dP, dV)
        P2 = P + 0.5 * h * dP
        V2 = V + 0.5 * h * dV if lag is not None else None
        a2, b2 = rhs(t + 0.5 * h, P2, V2, held)
        P3 = P + 0.5 * h * a2
        V3 = V + 0.5 * h * b2 if lag is not None else None
        a3, b3 = rhs(t + 0.5 * h, P3, V3, held)
        P4 = P + h * a3
        V4 = V + h * b3 if lag is not None else None
        a4, b4 = rhs(t + h, P4, V4, held)
        with np.errstate(over="ignore", invalid="ignore"):
            Pn = P + (h / 6) * (dP + 2 * a2 + 2 * a3 + a4)
        Vn = V + (h / 6) * (dV + 2 * b2 + 2 * b3 + b4) if lag is not None else None
        if not np.all(np.isfinite(Pn)):
            raise SimulationError(
                f"the trajectory diverged to infinity at t = {t + h:.3g} s; shorten the duration, "
                f"the control period or the step"
            )
        # derivative at the end of this step (the held command still applies there)
        eP, eV = rhs(t + h, Pn, Vn, held)
        iv = _Interval(t, P, dP, Pn, eP)
        history.push(iv)
        while k_out < times.size and times[k_out] <= t + h + 1e-9 * h:
            if times[k_out] >= t + h - 1e-9 * h:  # on the step grid: the values themselves
                positions[k_out], velocities[k_out] = Pn, eP
            else:
                positions[k_out], velocities[k_out] = _hermite(iv, h, float(times[k_out]))
            k_out += 1
        P, V, dP, dV = Pn, Vn, eP, eV
    method = "zoh" if period is not None and lag is None else "rk4"
    return Trajectory(times, positions, velocities, method, n_steps)
