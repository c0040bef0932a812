"""`swarmctl bench safety`: cost of the collision-avoidance filter per call and of the separation
monitor per physics tick.

Filter (swarmctl.avoidance.safe_velocity, one agent, 10 sensed vehicles, 2D and 3D):
  clear      every vehicle beyond the barrier's reach: the command comes back untouched
  1 active   one vehicle ahead inside the reach: one constraint binds
  1 + speed  the same with a command above the speed limit: constraint and speed ball bind
  2 active   two vehicles ahead on both sides
  boxed in   six vehicles around, closer than d_safe: infeasible, least-violating stop
Monitor (sim.separation.SeparationMonitor.update, warn 2 m, collision 0.5 m) at 8, 100 and 1000
vehicles spread like a formation (nearest neighbour ~3 m, a few pairs inside the warning
distance), with the exact minimum separation on every sample and without it.

Times are CPU seconds of this process (time.process_time: another process's load on a shared
machine does not count, its cache and memory-bus contention still does), the best of several
repeats with the median beside it.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
import timeit

import numpy as np

from sim.separation import SeparationMonitor, pairs_within
from swarmctl.avoidance import Barrier, safe_velocity


def _time(fn, number: int, repeat: int) -> tuple[float, float]:
    runs = [t / number for t in timeit.repeat(fn, number=number, repeat=repeat,
                                              timer=time.process_time)]
    return min(runs), statistics.median(runs)


def filter_cases(m: int, barrier: Barrier, seed: int = 0) -> dict[str, tuple]:
    """(own, u_nom, others) of each filter scenario in m dimensions."""
    rng = np.random.default_rng(seed)
    own = (0.0, 0.0, 10.0)
    reach = barrier.relevant_distance()
    dirs = rng.standard_normal((10, 3))
    if m == 2:
        dirs[:, 2] = 0.0
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    far = [tuple(np.array(own) + d * rng.uniform(1.2, 2.5) * reach) for d in dirs]
    u = np.array([1.0, 0.4, 0.2][:m])
    e = u / np.linalg.norm(u)

    def at(direction: np.ndarray, dist: float) -> tuple:
        p = np.array(own)
        p[:m] += dist * direction
        return tuple(p)

    side = np.array([-e[1], e[0]]) if m == 2 else np.cross(e, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    # where the allowed closing speed is 40 % of the command's: the constraint binds
    beta, sg = 0.4 * float(np.linalg.norm(u)), barrier.share * barrier.gamma
    near = (beta + math.sqrt(beta * beta + (sg * barrier.d_safe) ** 2)) / sg
    ring = [at(np.array([math.cos(a), math.sin(a), 0.0][:m]), 0.9 * barrier.d_safe)
            for a in np.linspace(0, 2 * math.pi, 7)[:-1]]
    if m == 3:
        ring += [at(np.array([0.0, 0.0, 1.0]), 0.9 * barrier.d_safe),
                 at(np.array([0.0, 0.0, -1.0]), 0.9 * barrier.d_safe)]
    fast = 2.0 * barrier.max_speed * (e + side) / np.linalg.norm(e + side)
    return {
        "clear": (own, tuple(u), far),
        "1 active": (own, tuple(u), [at(e, near)] + far[:9]),
        "1 + speed": (own, tuple(fast), [at(e, near)] + far[:9]),
        "2 active": (own, tuple(u), [at((e + 0.6 * side) / np.linalg.norm(e + 0.6 * side), near),
                                     at((e - 0.6 * side) / np.linalg.norm(e - 0.6 * side), near)]
                     + far[:8]),
        "boxed in": (own, tuple(u), ring + far[: 10 - len(ring)]),
    }


def formation_positions(n: int, seed: int = 0) -> np.ndarray:
    """n vehicles on a jittered 3D lattice, ~3 m apart, a few pairs within 2 m."""
    rng = np.random.default_rng(seed)
    side = math.ceil(n ** (1 / 3))
    g = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)[:n]
    return g * 3.0 + rng.normal(0, 0.4, (n, 3)) + np.array([0.0, 0.0, 10.0])


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sizes", type=int, nargs="*", default=[8, 100, 1000],
                        help="monitor fleet sizes (8 100 1000)")
    parser.add_argument("--repeat", type=int, default=7, help="repeats per timing (7)")


def run(args: argparse.Namespace) -> int:
    barrier = Barrier(d_safe=1.0, gamma=4.0, max_speed=3.0)
    print(f"safety filter: d_safe {barrier.d_safe:g} m, gamma {barrier.gamma:g} 1/s, v_max "
          f"{barrier.max_speed:g} m/s, reach {barrier.relevant_distance():.2f} m; 10 sensed "
          "vehicles; per call, best / median [us]")
    for m in (2, 3):
        for name, (own, u, others) in filter_cases(m, barrier).items():
            out = safe_velocity(own, u, others, barrier)
            number = 2000 if name != "boxed in" else 100
            best, med = _time(lambda: safe_velocity(own, u, others, barrier),  # noqa: B023
                              number, args.repeat)
            flags = [f for f, on in (("intervened", out.intervened),
                                     ("speed", out.speed_limited),
                                     ("infeasible", out.infeasible)) if on]
            print(f"  {m}D {name:10s} {best * 1e6:8.1f} / {med * 1e6:8.1f}   "
                  f"{', '.join(flags) or 'untouched'}")
    print("separation monitor: warn 2 m, collision 0.5 m; per update, best / median [us]")
    for n in args.sizes:
        P = formation_positions(n)
        pairs, _ = pairs_within(P, 2.0)
        number = max(5, 2000 // max(n, 1))
        row = [f"  n = {n:5d} ({len(pairs)} pairs < 2 m):"]
        for exact in (True, False):
            mon = SeparationMonitor(2.0, 0.5, exact_min=exact)
            clock = iter(range(10**9))
            best, med = _time(lambda: mon.update(float(next(clock)), P),  # noqa: B023
                              number, args.repeat)
            row.append(f"{'exact min' if exact else 'pairs only'} {best * 1e6:8.0f} / "
                       f"{med * 1e6:8.0f}")
        far = P * 2.0  # no pair within the warning distance: the exact minimum searches wider
        mon = SeparationMonitor(2.0, 0.5, exact_min=True)
        clock = iter(range(10**9))
        best, med = _time(lambda: mon.update(float(next(clock)), far),  # noqa: B023
                          number, args.repeat)
        row.append(f"spread x2 {best * 1e6:8.0f} / {med * 1e6:8.0f}")
        print("   ".join(row))
    return 0
