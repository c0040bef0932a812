"""`swarmctl bench simulate`: offline closed-loop speed for n = 8, 100, 1000 agents.

What is timed: 100 s of swarm time of a generic 2D affine formation (random reference, sparse
graph, genuine PSD stress with kernel S, per-agent mu for a shaped-consensus field), built here so
that the timing does not depend on the design code. For each n:

* expm exact   simulate_exact, samples every 0.1 s (one dense expm, then repeated products),
* ZOH          control period = half the largest stable one, exact per-period map,
* RK4 sat      RK4 with a per-agent speed limit that binds at the start.

The speed-up is swarm time / wall time (target >= 10x at n = 1000). The machine may be shared:
numbers are indicative, run it when the machine is quiet for stable figures.

BLAS threads: OpenBLAS's spinning worker threads collapse on a shared 2-core machine (a dense
1000 x 1000 eig took 9.5 s with 2 threads against 1.6 s with 1 under the same load), so unless
OPENBLAS_NUM_THREADS is already set this benchmark asks for 1 thread. That only takes effect when
numpy is not yet imported (as under `swarmctl bench simulate`); the value in force is printed.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy is imported, see above

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import scipy.linalg  # noqa: E402
import scipy.sparse  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from swarmctl.formation.simulate import (  # noqa: E402
    SimulationError,
    Variant,
    sample_times,
    simulate,
)

W2 = np.array([[0.0, -1.0], [1.0, 0.0]])


def generic_loop(n: int, seed: int = 0, h: float = 1.0, kappa: float = 0.05):
    """(reference (n, 2), edges, A sparse n x n) of a stable generic affine formation.

    The stress is a sum of PSD stresses on patches of 6 agents (each agent with its 5 nearest
    neighbours, and as many random patches): Omega_patch = U2 U2^T with U2 an orthonormal basis
    of ker [p*_patch 1]^T. Each is PSD with [p* 1] in its kernel, so L = sum Omega is a PSD
    stress of the union graph and L [p* 1] = 0. The motion is v = kappa (-I - W) p (shaped
    consensus), mu by least squares.
    """
    rng = np.random.default_rng(seed)
    ref = rng.uniform(0, np.sqrt(n), size=(n, 2)) if n > 8 else rng.normal(size=(n, 2)) * 2
    ref -= ref.mean(axis=0)
    k = min(5, n - 1)
    _, near = cKDTree(ref).query(ref, k=k + 1)
    # plus as many random (long-range) patches: a purely local elastic net of 1000 agents has
    # near-floppy modes (lambda ~ 1e-5) that any motion destabilises; random patches stiffen it
    far = np.array([rng.choice(n, size=k + 1, replace=False) for _ in range(n if n > 8 else 0)])
    patches = [*near, *far]
    rows, cols, vals = [], [], []
    for patch in patches:
        U2 = scipy.linalg.null_space(np.hstack([ref[patch], np.ones((k + 1, 1))]).T)
        omega = U2 @ U2.T
        rows.append(np.repeat(patch, k + 1))
        cols.append(np.tile(patch, k + 1))
        vals.append(omega.ravel())
    L = scipy.sparse.coo_array(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
    ).tocsr()
    L.data[np.abs(L.data) < 1e-12] = 0.0
    L.eliminate_zeros()
    neighbours = [np.setdiff1d(L.indices[L.indptr[i] : L.indptr[i + 1]], [i]) for i in range(n)]
    T = kappa * (-np.eye(2) - W2)
    mrows, mcols, mvals = [], [], []
    for i, nb in enumerate(neighbours):
        mu = np.linalg.lstsq((ref[i] - ref[nb]).T, T @ ref[i], rcond=None)[0]
        mrows += [i] * (len(nb) + 1)
        mcols += [i, *nb]
        mvals += [mu.sum(), *(-mu)]
    Lmu = scipy.sparse.csr_array((mvals, (mrows, mcols)), shape=(n, n))
    A = (-h * L + Lmu).tocsr()
    edges = sorted({(min(i, j), max(i, j)) for i, nb in enumerate(neighbours) for j in nb})
    return ref, edges, A


def _critical_period(A, ref: np.ndarray) -> tuple[float, float]:
    """(largest stable ZOH period, max Re) of the off-shape eigenvalues, from a dense eig."""
    from swarmctl.commands.simulate import off_shape

    abscissa, period = off_shape(A.toarray() if scipy.sparse.issparse(A) else A, ref)
    return period, abscissa


def _timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t0


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sizes", type=int, nargs="+", default=[8, 100, 1000], help="agent counts")
    parser.add_argument("--duration", type=float, default=100.0, help="swarm seconds simulated")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--config",
        nargs="*",
        default=[],
        metavar="FILE:MODE",
        help="also time designed formations, e.g. configs/paper8.yaml:consensus (design time "
        "is not included)",
    )


def _time_loop(label: str, edges: int, A, ref: np.ndarray, T: float, seed: int) -> float:
    """Print one row per method for dP/dt = A P; returns the slowest speed-up."""
    (dt_max, abscissa), t_eig = _timed(_critical_period, A, ref)
    rng = np.random.default_rng(seed + 1)
    P0 = ref * 1.5 + rng.normal(size=ref.shape) * 0.5
    times = sample_times(T, dt=0.1)
    v0 = float(np.linalg.norm(A @ P0, axis=1).max())
    period = 0.5 * dt_max
    runs = [
        ("expm", Variant()),
        ("zoh", Variant(period=period)),
        ("rk4 sat", Variant(saturate=0.5 * v0)),  # binds at the start: the far agents
    ]
    print(
        f"{label:>6} {edges:>6}   (eig {t_eig:.2f} s, max Re eig {abscissa:.3g}, "
        f"off-shape ZOH period limit {dt_max:.3g} s)"
    )
    worst = float("inf")
    for name, variant in runs:
        traj, wall = _timed(simulate, A, P0, times, variant)
        speed = T / wall
        worst = min(worst, speed)
        print(
            f"{label:>6} {'':>6} {name:>10} {traj.steps:>7} {wall:>9.3f} {speed:>9.0f}x", flush=True
        )
    return worst


def run(args: argparse.Namespace) -> int:
    T = args.duration
    print(f"offline closed loop, {T:g} s of swarm time, generic 2D formation (see module doc)")
    print("wall times on a possibly shared machine; speed-up = swarm time / wall time")
    threads = os.environ.get("OPENBLAS_NUM_THREADS")
    print(f"OPENBLAS_NUM_THREADS={threads} (applies only if numpy was imported after it was set)")
    header = f"{'n':>6} {'edges':>6} {'method':>10} {'steps':>7} {'wall [s]':>9} {'speed-up':>10}"
    print(header)
    worst = float("inf")
    for n in args.sizes:
        (ref, edges, A), t_build = _timed(generic_loop, n, args.seed)
        print(f"{n:>6} {'':>6}   generic formation built in {t_build:.2f} s")
        speed = _time_loop(str(n), len(edges), A, ref, T, args.seed)
        if n >= 1000:
            worst = min(worst, speed)
    for item in args.config:
        from swarmctl.commands.simulate import load_scenario

        path, _, mode = item.rpartition(":")
        if not path:
            raise SimulationError(
                f"--config {item}: write FILE:MODE, e.g. configs/paper8.yaml:aff1"
            )
        sc, t_design = _timed(load_scenario, path, mode)
        print(
            f"{sc.name}:{mode} n = {sc.reference.shape[0]}, designed in {t_design:.1f} s, "
            f"h = {sc.h:g}"
        )
        _time_loop(str(sc.reference.shape[0]), len(sc.edges), sc.A, sc.reference, T, args.seed)
    if worst < float("inf"):
        verdict = "meets" if worst >= 10 else "MISSES"
        print(f"n >= 1000: slowest method {worst:.0f}x real time ({verdict} the 10x target)")
    return 0
