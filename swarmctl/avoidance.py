"""Collision avoidance: a minimally invasive safety filter on one agent's formation command.

Control barrier functions, decentralised (L. Wang, A. D. Ames, M. Egerstedt, "Safety barrier
certificates for collisions-free multirobot systems", IEEE T-RO 33(3):661-674, 2017; the
Robotarium's single-integrator barrier certificates). For agents i, j with z = p_i - p_j

    h_ij = |z|^2 - D_s^2 >= 0                     (the pair is at least D_s apart)

is kept invariant by  dh/dt = 2 z.(u_i - u_j) >= -gamma h_ij.  The pair constraint is split
between the two agents: agent i takes the share s_ij (1/2 when j runs the same filter, 1 when j
stands still), so agent i alone enforces

    -2 z.u_i <= s_ij gamma h_ij      i.e.   n_ij.u_i <= s_ij gamma h_ij / (2 |z|),  n_ij = -z/|z|

(the speed towards j is bounded by a budget that shrinks to 0 at |z| = D_s). Agent i flies

    u_i = argmin |u - u_nom|^2   s.t.   n_ij.u <= c_ij  (every j within the sensing radius),
                                       |u| <= v_max  (and optional extra half-spaces: geofence)

with u_nom its formation command. Solved exactly (:func:`safe_velocity`): the linear part by the
dual active-set method of Goldfarb and Idnani (Math. Programming 27, 1983) with the identity
Hessian (at most m constraints are ever active, m = 2 or 3); the speed ball then by the exact
one-dimensional parametrisation u(s) = Proj_poly(s u_nom), |u(s)| = v_max (the ball's
multiplier is 1/s - 1), in closed form on the active set (a bisection over s finds that set
when the unconstrained guess is not it).

Contract
- Continuous time: if every pair starts with h >= 0 and both agents of a pair satisfy their
  shares, h never becomes negative (Nagumo); u = 0 is then feasible (the geofence half-spaces
  of :func:`fence_constraints` admit it too), so the QP is always feasible.
- Sampled (zero-order hold, period dt, the agents' ticks): with a command held over a period,
  h(t + s) = h + 2 s z.(u_i - u_j) + s^2 |u_i - u_j|^2 >= (1 - gamma s) h, so the guarantee holds
  exactly between ticks when gamma dt <= 1 (:meth:`Barrier.check_period`).
- What it does not cover: vehicle lag, position error and the age of neighbours' states. Fold
  them into D_s (d_safe = vehicle size + margin ~ v_max x (lag + latency)).
- A neighbour whose constraint is implied by the speed ball (c_ij >= v_max, i.e. farther than
  :attr:`Barrier.relevant_distance`) cannot change the result and is skipped without a square
  root. A sensing radius at least that distance (plus what two vehicles close in one state age)
  therefore loses nothing.
- Infeasible (some pair already closer than D_s, boxed in): the formation command is dropped
  and the least-violating stop is returned: the slowest command whose worst normalised
  violation max_j (n_ij.u - c_ij) is the smallest achievable within the speed ball; flagged.
- When no constraint is near (the common case) u_nom comes back untouched (the same values),
  after one squared distance per sensed vehicle.

Why a CBF and not ORCA or buffered Voronoi cells: the formation law already produces the desired
velocity, and the CBF QP is the closed-form-small, minimally invasive correction of exactly that
velocity (zero change when nothing is near, so S stays invariant away from other vehicles); it
needs only neighbours' positions, the same data the formation law uses. ORCA (van den Berg et al.
2011) needs neighbours' velocities and a time horizon and changes commands whenever velocity
obstacles overlap within the horizon; buffered Voronoi cells (Zhou et al. 2017) are a
position-goal planner (move towards the closest point of one's cell), not a velocity filter, and
confine agents even when nothing is on a collision course.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from operator import mul
from typing import TYPE_CHECKING, NamedTuple

from swarmctl.errors import SwarmctlError

if TYPE_CHECKING:  # numpy only for the whole-swarm filter: an agent process imports no numpy
    import numpy as np

_TOL = 1e-10  # feasibility / multiplier tolerance (relative to max(1, v_max))
STALL_FRACTION = 0.2  # an intervention leaving at most this fraction of the wanted speed stalls
# how an agent's status note says the filter has held it still past report_after (the GCS and
# the run report look for it)
HELD_NOTE = "collision avoidance has held this agent still"


class AvoidanceError(SwarmctlError):
    """A barrier or filter input that cannot be flown (names the field and the fix)."""


@dataclass(frozen=True)
class Barrier:
    """Parameters of the pairwise barrier.

    d_safe     D_s, the centre-to-centre distance kept between two vehicles [m]
    gamma      class-K gain of dh/dt >= -gamma h [1/s]; larger lets agents approach faster
    max_speed  radius of the speed ball |u| <= v_max [m/s] (the agent's speed limit)
    share      default share of each pair's constraint (1/2: the other agent filters too)
    """

    d_safe: float
    gamma: float = 4.0
    max_speed: float = 5.0
    share: float = 0.5
    _rel2: float = field(init=False, repr=False, compare=False, default=0.0)

    def __post_init__(self) -> None:
        for name in ("d_safe", "gamma", "max_speed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (
                    math.isfinite(v) and v > 0):
                raise AvoidanceError(f"avoidance.{name} must be a positive number, got {v!r}")
        if not (isinstance(self.share, int | float) and 0 < self.share <= 1):
            raise AvoidanceError(f"avoidance.share must be in (0, 1], got {self.share!r}; "
                                 "use 0.5 when every agent filters")
        object.__setattr__(self, "_rel2", self.relevant_distance() ** 2)

    def budget(self, d: float, share: float | None = None) -> float:
        """c = s gamma (d^2 - D_s^2) / (2 d): the allowed speed towards a vehicle d away."""
        s = self.share if share is None else share
        return s * self.gamma * (d * d - self.d_safe * self.d_safe) / (2.0 * d)

    def relevant_distance(self, share: float | None = None) -> float:
        """The distance beyond which a neighbour's constraint is implied by the speed ball
        (budget >= v_max): d = (v + sqrt(v^2 + (s gamma D_s)^2)) / (s gamma)."""
        s = self.share if share is None else share
        sg, v = s * self.gamma, self.max_speed
        return (v + math.sqrt(v * v + (sg * self.d_safe) ** 2)) / sg

    def check_period(self, dt: float) -> None:
        """The sampled-data guarantee needs gamma dt <= 1 (see the module docstring)."""
        if not (math.isfinite(dt) and dt > 0):
            raise AvoidanceError(f"control period must be > 0 s, got {dt!r}")
        if self.gamma * dt > 1.0 + 1e-12:
            raise AvoidanceError(
                f"avoidance.gamma = {self.gamma:g} 1/s with a control period of {dt:g} s gives "
                f"gamma dt = {self.gamma * dt:.3g} > 1: separation is not guaranteed between "
                f"ticks; lower gamma to <= {1.0 / dt:g} or raise the control rate")


class Filtered(NamedTuple):
    """One filtered command.

    v              the command (length m)
    intervened     a separation constraint is active: the formation command was changed
    speed_limited  the speed ball is active at the solution
    fenced         one of the extra half-spaces (geofence) is active
    infeasible     no command satisfies every constraint: v is the least-violating stop
    active         indices (into `others`) of the active separation constraints
    violation      infeasible: the worst remaining violation n.v - c [m/s]; else 0
    """

    v: tuple[float, ...]
    intervened: bool = False
    speed_limited: bool = False
    fenced: bool = False
    infeasible: bool = False
    active: tuple[int, ...] = ()
    violation: float = 0.0


# --------------------------------------------------------------------------- small linear algebra
def _solve(G: list[list[float]], r: list[float]) -> list[float] | None:
    """G x = r for a tiny (<= 4) system by Gaussian elimination with pivoting; None if singular."""
    k = len(r)
    if k == 1:
        return [r[0] / G[0][0]] if abs(G[0][0]) >= 1e-12 else None
    M = [row[:] + [r[i]] for i, row in enumerate(G)]
    for c in range(k):
        p = max(range(c, k), key=lambda i: abs(M[i][c]))
        if abs(M[p][c]) < 1e-12:
            return None
        M[c], M[p] = M[p], M[c]
        piv = M[c][c]
        for i in range(c + 1, k):
            f = M[i][c] / piv
            if f:
                for j in range(c, k + 1):
                    M[i][j] -= f * M[c][j]
    x = [0.0] * k
    for i in range(k - 1, -1, -1):
        s = M[i][k] - sum(M[i][j] * x[j] for j in range(i + 1, k))
        x[i] = s / M[i][i]
    return x


def _dot(a: Sequence[float], b: Sequence[float]) -> float:
    return sum(map(mul, a, b))


def _gram_solve(N: list[tuple[float, ...]], act: list[int], r: list[float]) -> list[float] | None:
    """(N_A N_A^T)^-1 r."""
    G = [[_dot(N[a], N[b]) for b in act] for a in act]
    return _solve(G, r)


# --------------------------------------------------------------------------- the exact solvers
def _polytope_projection(u0: Sequence[float], N: list[tuple[float, ...]], c: list[float],
                         tol: float) -> tuple[list[float], list[int], list[float]] | None:
    """argmin |u - u0|^2 s.t. N_k.u <= c_k (Goldfarb-Idnani, identity Hessian).

    Returns (u, active set, multipliers) or None when the constraints are inconsistent.
    """
    m = len(u0)
    x = list(u0)
    act: list[int] = []
    lam: list[float] = []
    for _ in range(8 * (len(N) + m) + 8):
        # most violated constraint
        p, worst = -1, tol
        for k, (nk, ck) in enumerate(zip(N, c, strict=True)):
            if k in act:
                continue
            s = _dot(nk, x) - ck
            if s > worst:
                p, worst = k, s
        if p < 0:
            return x, act, lam
        lam_p = 0.0
        while True:
            n_p = N[p]
            s_p = _dot(n_p, x) - c[p]
            if s_p <= tol:
                break
            # dual direction r = (N_A N_A^T)^-1 N_A n_p, primal z = -(n_p - N_A^T r)
            if act:
                r = _gram_solve(N, act, [_dot(N[a], n_p) for a in act])
                if r is None:
                    return None
                z = list(n_p)
                for ra, a in zip(r, act, strict=True):
                    for i in range(m):
                        z[i] -= ra * N[a][i]
            else:
                r, z = [], list(n_p)
            zz = _dot(z, z)
            t2 = s_p / zz if zz > 1e-14 else math.inf  # full step: constraint p becomes tight
            t1, drop = math.inf, -1  # partial step: an active multiplier reaches 0
            for idx, ra in enumerate(r):
                if ra > 1e-14 and lam[idx] / ra < t1:
                    t1, drop = lam[idx] / ra, idx
            t = min(t1, t2)
            if math.isinf(t):
                return None  # n_p is a positive combination of active normals: inconsistent
            for i in range(m):
                x[i] -= t * z[i]
            for idx, ra in enumerate(r):
                lam[idx] -= t * ra
            lam_p += t
            if t2 <= t1:
                act.append(p)
                lam.append(lam_p)
                break
            act.pop(drop)
            lam.pop(drop)
    return None  # cycling (degenerate input): treat as infeasible


def _ball_solution(u0: Sequence[float], N: list[tuple[float, ...]], c: list[float],
                   act: list[int], r: float, tol: float) -> list[float] | None:
    """The point s P_A u0 + q_A with |.| = r for active set A, if it satisfies the KKT
    conditions of the ball-constrained problem (s in (0, 1], multipliers >= 0, feasible)."""
    m = len(u0)
    if act:
        lamc = _gram_solve(N, act, [c[a] for a in act])
        lamu = _gram_solve(N, act, [_dot(N[a], u0) for a in act])
        if lamc is None or lamu is None:
            return None
        q = [sum(lamc[k] * N[a][i] for k, a in enumerate(act)) for i in range(m)]
        w = [u0[i] - sum(lamu[k] * N[a][i] for k, a in enumerate(act)) for i in range(m)]
    else:
        lamc, lamu, q, w = [], [], [0.0] * m, list(u0)
    rho2 = r * r - _dot(q, q)
    ww = _dot(w, w)
    if rho2 <= 0 or ww <= 1e-30:
        return None
    s = math.sqrt(rho2 / ww)
    if s > 1.0 + tol:
        return None
    u = [s * w[i] + q[i] for i in range(m)]
    # multipliers of the scaled projection: mu = G^-1 (N_A s u0 - c_A) = s lamu - lamc >= 0
    if any(s * lu - lc < -tol for lu, lc in zip(lamu, lamc, strict=True)):
        return None
    for k, (nk, ck) in enumerate(zip(N, c, strict=True)):
        if k not in act and _dot(nk, u) - ck > tol:
            return None
    return u


def _project(u0: Sequence[float], N: list[tuple[float, ...]], c: list[float], r: float,
             tol: float) -> tuple[list[float], list[int], bool] | None:
    """argmin |u - u0|^2 s.t. N u <= c, |u| <= r: (u, active linear set, ball active) or None."""
    lin = _polytope_projection(u0, N, c, tol)
    if lin is None:
        return None
    x, act, _ = lin
    if _dot(x, x) <= r * r * (1 + tol):
        return x, act, False
    # the ball is active: find s in (0, 1) with |Proj_poly(s u0)| = r
    u = _ball_solution(u0, N, c, act, r, tol)
    if u is not None:
        return u, act, True
    base = _polytope_projection([0.0] * len(u0), N, c, tol)
    if base is None or _dot(base[0], base[0]) > r * r * (1 + tol):
        return None  # even the slowest feasible command is too fast
    lo, hi = 0.0, 1.0  # |Proj(lo u0)| <= r < |Proj(hi u0)|
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        sol = _polytope_projection([mid * v for v in u0], N, c, tol)
        if sol is None:
            return None
        u = _ball_solution(u0, N, c, sol[1], r, tol)
        if u is not None:
            return u, sol[1], True
        if _dot(sol[0], sol[0]) > r * r:
            hi = mid
        else:
            lo = mid
    sol = _polytope_projection([lo * v for v in u0], N, c, tol)
    if sol is None:
        return None
    return sol[0], sol[1], True  # |u| = r to within the bisection's resolution


def _least_violating(m: int, N: list[tuple[float, ...]], c: list[float], r: float,
                     tol: float) -> tuple[list[float], float]:
    """(u, delta): the slowest u with max_k (N_k.u - c_k) = delta minimal over |u| <= r.

    phi(delta) = |min-norm point of {N u <= c + delta}| is non-increasing; delta* is the least
    delta with phi <= r. On one active set A the min-norm point is N_A^T G^-1 (c_A + delta 1),
    so phi^2 is a quadratic whose root is exact; a bracket keeps the search safe when the
    active set changes in between.
    """
    lo = max(-r - ck for ck in c)  # each constraint alone: min over the ball; phi(lo) >= r
    hi = max(-ck for ck in c)  # u = 0 satisfies all: phi(hi) = 0
    zero = [0.0] * m
    best = zero
    eps = 1e-9 * max(1.0, r)  # delta resolution: the command moves by about as much
    if _ok(zero, N, c, hi - 1e3 * eps, r, tol) is None:
        lo = hi  # boxed in: nothing beats the stop u = 0 (the common infeasible case)
    for _ in range(60):
        if hi - lo <= eps:
            break
        trial = 0.5 * (lo + hi)
        sol = _polytope_projection(zero, N, [ck + hi for ck in c], tol)
        if sol is not None and sol[1]:
            act = sol[1]
            gc = _gram_solve(N, act, [c[a] for a in act])
            g1 = _gram_solve(N, act, [1.0] * len(act))
            if gc is not None and g1 is not None:
                q = [sum(gc[k] * N[a][i] for k, a in enumerate(act)) for i in range(m)]
                ones_dir = [sum(g1[k] * N[a][i] for k, a in enumerate(act)) for i in range(m)]
                # |q + delta w|^2 = r^2, the root below hi
                qa, qb, qc = _dot(ones_dir, ones_dir), _dot(q, ones_dir), _dot(q, q) - r * r
                disc = qb * qb - qa * qc
                if qa > 1e-18 and disc >= 0:
                    root = (-qb + math.sqrt(disc)) / qa
                    if not lo < root < hi:
                        root = (-qb - math.sqrt(disc)) / qa
                    if lo < root < hi:
                        trial = root
        u = _ok(zero, N, c, trial, r, tol)
        if u is None:
            lo = trial
            continue
        hi, best = trial, u
        if _dot(u, u) >= r * r * (1 - 1e-9):  # on the ball: phi(delta) = r, the least delta
            break
    return best, max(_dot(nk, best) - ck for nk, ck in zip(N, c, strict=True))


def _ok(zero: list[float], N: list[tuple[float, ...]], c: list[float], delta: float, r: float,
        tol: float) -> list[float] | None:
    """The min-norm point of {N u <= c + delta} if it lies in the speed ball, else None."""
    sol = _polytope_projection(zero, N, [ck + delta for ck in c], tol)
    if sol is None or _dot(sol[0], sol[0]) > r * r * (1 + tol):
        return None
    return sol[0]


# --------------------------------------------------------------------------- the filter
def _near(own: Sequence[float], others: Sequence[Sequence[float]], m: int,
          lim2: float) -> list[int]:
    """Indices of the others closer than sqrt(lim2) (the hot loop: unrolled, no square root)."""
    ox, oy = own[0], own[1]
    out = []
    if m == 3:
        oz = own[2]
        for j, p in enumerate(others):
            x, y, z = ox - p[0], oy - p[1], oz - p[2]
            if x * x + y * y + z * z < lim2:
                out.append(j)
    else:
        for j, p in enumerate(others):
            x, y = ox - p[0], oy - p[1]
            if x * x + y * y < lim2:
                out.append(j)
    return out


def safe_velocity(
    own: Sequence[float],
    u_nom: Sequence[float],
    others: Sequence[Sequence[float]],
    barrier: Barrier,
    shares: Sequence[float] | None = None,
    extra: Sequence[tuple[Sequence[float], float]] = (),
) -> Filtered:
    """Filter agent i's command u_nom (length m = 2 or 3, the formation's dimension).

    own      agent i's position (at least m coordinates; the first m are used)
    others   finite positions of the other vehicles it senses, never agent i itself (any
             number; far ones cost one squared distance each)
    shares   per-vehicle share of the pair constraint (default barrier.share)
    extra    further half-spaces a.u <= b in the same m coordinates (e.g.
             :func:`fence_constraints`), kept with the same priority as separation
    """
    m = len(u_nom)
    r = barrier.max_speed
    near = _near(own, others, m, barrier._rel2) if shares is None else [
        j for j, pj in enumerate(others)
        if sum((own[k] - pj[k]) ** 2 for k in range(m)) < barrier.relevant_distance(shares[j]) ** 2]
    if not near and not extra:  # the common case: nothing can constrain the command
        if m == 3:
            speed2 = u_nom[0] * u_nom[0] + u_nom[1] * u_nom[1] + u_nom[2] * u_nom[2]
        else:
            speed2 = u_nom[0] * u_nom[0] + u_nom[1] * u_nom[1]
        if speed2 <= r * r:
            return Filtered(tuple(u_nom))
        k = r / math.sqrt(speed2)
        return Filtered(tuple(k * v for v in u_nom), speed_limited=True)
    tol = _TOL * max(1.0, r)
    N: list[tuple[float, ...]] = []
    c: list[float] = []
    tags: list[int] = []  # index into others, or -1 - e for extra[e]
    for j in near:
        pj = others[j]
        z = [own[k] - pj[k] for k in range(m)]
        d = math.sqrt(_dot(z, z))
        if d < 1e-9:  # coincident: no direction to separate along; take the first axis
            n = (1.0,) + (0.0,) * (m - 1)
        else:
            n = tuple(-v / d for v in z)
        N.append(n)
        c.append(barrier.budget(max(d, 1e-9), None if shares is None else shares[j]))
        tags.append(j)
    for e, (a, b) in enumerate(extra):
        na = math.sqrt(_dot(a, a))
        if na < 1e-12:
            if b < 0:
                raise AvoidanceError(f"extra constraint {e} is 0.u <= {b:g}: never satisfiable")
            continue
        if b / na >= r:
            continue  # implied by the speed ball
        N.append(tuple(float(v) / na for v in a))
        c.append(float(b) / na)
        tags.append(-1 - e)
    speed2 = _dot(u_nom, u_nom)
    if not N:
        if speed2 <= r * r:
            return Filtered(tuple(u_nom))
        k = r / math.sqrt(speed2)
        return Filtered(tuple(k * v for v in u_nom), speed_limited=True)
    if speed2 <= r * r and all(_dot(nk, u_nom) <= ck + tol for nk, ck in zip(N, c, strict=True)):
        return Filtered(tuple(u_nom))
    sol = _project(u_nom, N, c, r, tol)
    if sol is None:
        u, worst = _least_violating(m, N, c, r, tol)
        act = [k for k, (nk, ck) in enumerate(zip(N, c, strict=True))
               if _dot(nk, u) - ck > -1e-6 * max(1.0, r)]
        pairs = tuple(tags[k] for k in act if tags[k] >= 0)
        return Filtered(tuple(u), intervened=bool(pairs), speed_limited=_dot(u, u) >= r * r * (
            1 - 1e-9), fenced=any(tags[k] < 0 for k in act), infeasible=True, active=pairs,
            violation=max(worst, 0.0))
    u, act, ball = sol
    pairs = tuple(sorted(tags[k] for k in act if tags[k] >= 0))
    return Filtered(tuple(u), intervened=bool(pairs), speed_limited=ball,
                    fenced=any(tags[k] < 0 for k in act), active=pairs)


def fence_constraints(own: Sequence[float], m: int, dt: float,
                      fence_min: Sequence[float] | None = None,
                      fence_max: Sequence[float] | None = None,
                      fence_radius: float | None = None) -> list[tuple[tuple[float, ...], float]]:
    """The geofence of control.command as half-spaces on the m-dimensional command, so the
    filter's result is never clipped (and so never made unsafe) by the fence afterwards:
    box: lo_a <= v_a <= hi_a with hi = max(0, (max - p)/dt), lo = min(0, (min - p)/dt);
    radius: the outward radial speed <= max(0, (R - r)/dt)."""
    out: list[tuple[tuple[float, ...], float]] = []
    if fence_min is not None and fence_max is not None:
        for a in range(m):
            e = tuple(1.0 if k == a else 0.0 for k in range(m))
            out.append((e, max(0.0, (fence_max[a] - own[a]) / dt)))
            out.append((tuple(-v for v in e), -min(0.0, (fence_min[a] - own[a]) / dt)))
    if fence_radius is not None:
        rad = math.hypot(own[0], own[1])
        if rad > 1e-9:
            a = (own[0] / rad, own[1] / rad) + (0.0,) * (m - 2)
            out.append((a, max(0.0, (fence_radius - rad) / dt)))
    return out


# --------------------------------------------------------------------------- per-agent state
@dataclass(frozen=True, slots=True)
class SafetyStep:
    """The filtered command of one tick and how long the filter has been holding the agent."""

    out: Filtered
    stalled: bool  # this tick: the filter reduced a real command to (almost) a stop
    stopped_for: float  # seconds the filter has held the agent without a break (0 if not)


class SafetyFilter:
    """Agent i's filter across ticks: counts interventions (like speed clips) and times stops.

    A tick is *stalled* when the filter intervened (or was infeasible) and the command's speed
    is at most ``stall_fraction`` of the formation command's (capped at v_max): the formation
    wants to move and safety keeps the agent (almost) still. ``stopped_for`` is the time since
    the first of an unbroken run of stalled ticks; the agent reports it once it exceeds a few
    seconds (a deadlock the formation will not resolve by itself). Time is passed in (tick
    time); the filter reads no clock.
    """

    def __init__(self, barrier: Barrier, stall_fraction: float = STALL_FRACTION) -> None:
        self.barrier = barrier
        self.stall_fraction = stall_fraction
        self.ticks = 0
        self.interventions = 0
        self.infeasible = 0
        self.stalled_since: float | None = None

    def step(self, now: float, own: Sequence[float], u_nom: Sequence[float],
             others: Sequence[Sequence[float]], shares: Sequence[float] | None = None,
             extra: Sequence[tuple[Sequence[float], float]] = ()) -> SafetyStep:
        out = safe_velocity(own, u_nom, others, self.barrier, shares, extra)
        self.ticks += 1
        stalled = False
        if out.intervened or out.infeasible:
            self.interventions += out.intervened
            self.infeasible += out.infeasible
            want = min(math.sqrt(sum(v * v for v in u_nom)), self.barrier.max_speed)
            got = math.sqrt(sum(v * v for v in out.v))
            stalled = want > 1e-6 and got <= self.stall_fraction * want
        if stalled:
            if self.stalled_since is None:
                self.stalled_since = now
            return SafetyStep(out, True, now - self.stalled_since)
        self.stalled_since = None
        return SafetyStep(out, False, 0.0)


# --------------------------------------------------------------------------- the whole swarm
class SwarmFilter:
    """Every agent's filter at once, as the ``filter`` hook of formation.simulate.Variant:
    ``U = hook(t, P, U_nom)`` with P, U (n, m). Each agent senses every other vehicle within
    the barrier's relevant distance (found on a spatial grid), with the same share; counters
    accumulate over calls (RK4 calls the hook at every stage, ZOH once per period). Use it with
    ``Variant(saturate=barrier.max_speed)``: an agent with nothing within reach keeps its
    command, and the speed limit comes from the simulator's saturation as on the agents.
    """

    def __init__(self, barrier: Barrier) -> None:
        self.barrier = barrier
        self.calls = 0
        self.interventions: np.ndarray | None = None  # per agent: calls where it intervened
        self.infeasible: np.ndarray | None = None
        self.stalled: np.ndarray | None = None

    def __call__(self, t: float, P: np.ndarray, U: np.ndarray) -> np.ndarray:
        import numpy as np

        from sim.separation import pairs_within

        n, m = U.shape
        if self.interventions is None:
            self.interventions = np.zeros(n, int)
            self.infeasible = np.zeros(n, int)
            self.stalled = np.zeros(n, int)
        self.calls += 1
        pairs, _ = pairs_within(P[:, :m], self.barrier.relevant_distance())
        if pairs.size == 0:
            return U
        near: dict[int, list[int]] = {}
        for a, b in pairs.tolist():
            near.setdefault(a, []).append(b)
            near.setdefault(b, []).append(a)
        out = U.copy()
        for i, js in near.items():
            res = safe_velocity(P[i].tolist(), U[i].tolist(), P[js].tolist(), self.barrier)
            if res.intervened or res.infeasible or res.speed_limited:
                out[i] = res.v
            self.interventions[i] += res.intervened
            self.infeasible[i] += res.infeasible
            want = min(float(np.linalg.norm(U[i])), self.barrier.max_speed)
            self.stalled[i] += (res.intervened and want > 1e-6
                                and math.hypot(*res.v) <= STALL_FRACTION * want)
        return out
