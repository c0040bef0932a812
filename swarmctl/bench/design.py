"""`swarmctl bench design`: formation design time and spectral quality.

1. Seeded generic frameworks, n = 8, 50, 200 in 2D and 3D (complete graph at n = 8, Delaunay +
   k nearest neighbours otherwise, both universally rigid): full design time (stress, mu for the
   complete basis, exact h* and period for two modes), route, margin, ratio, mu residual.
2. The shared benchmark frameworks (configs/bench/, copied from the peer's set) side by side with
   a plain cvxpy + Clarabel SDP of the same problem (max lambda_min(U2^T L U2), |w| <= 1).

What is compared: time, and the scale-free ratio lambda_min / lambda_max of the non-zero
spectrum of K L (it sets the convergence rate reachable at the largest stable control step).
The plain SDP maximises lambda_min of a unit stress instead, so its lambda_min is reported too.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

CASES = ["rand_n8", "rand_n20", "rand_n40", "rand_n100", "layers_n20", "layers_n100"]
BENCH_DIR = Path(__file__).resolve().parents[2] / "configs" / "bench"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sizes", default="8,50,200", help="n of the generated frameworks")
    parser.add_argument("--dims", default="2,3", help="dimensions of the generated frameworks")
    parser.add_argument("--cases", default=",".join(CASES), help="shared cases to run")
    parser.add_argument("--sdp-max-n", type=int, default=100,
                        help="run the plain cvxpy SDP only up to this n (it is slow)")
    parser.add_argument("--no-generated", action="store_true", help="skip part 1")
    parser.add_argument("--repeat", type=int, default=1, help="repeats (median time)")


def generated_framework(n: int, m: int, seed: int = 0):
    """Generic points (Gaussian) and a universally rigid graph: complete if n <= 10, else
    Delaunay + k nearest neighbours (k = 10 in 2D as in the shared set, 8 in 3D)."""
    import scipy.spatial

    rng = np.random.default_rng(seed + 1000 * m + n)
    P = rng.standard_normal((n, m)) * np.sqrt(n)
    if n <= 10:
        return P, [(i, j) for i in range(n) for j in range(i + 1, n)]
    edges: set[tuple[int, int]] = set()
    for s in scipy.spatial.Delaunay(P).simplices:
        for a in range(len(s)):
            for b in range(a + 1, len(s)):
                edges.add((int(min(s[a], s[b])), int(max(s[a], s[b]))))
    k = 10 if m == 2 else 8
    _, idx = scipy.spatial.cKDTree(P).query(P, k + 1)
    for i in range(n):
        for j in idx[i, 1:]:
            edges.add((min(i, int(j)), max(i, int(j))))
    return P, sorted(edges)


def _config(P, edges, name):
    from swarmctl.config.formation import parse_formation

    m = P.shape[1]
    return parse_formation({
        "name": name, "dimension": m, "reference": P.tolist(),
        "edges": [[i + 1, j + 1] for i, j in edges],
        "modes": {"consensus": {"preset": "consensus", "rate": 0.1},
                  "travel": {"preset": "travel", "direction": [1.0] + [0.0] * (m - 1)}},
    }, f"<{name}>")


def _design(cfg, repeat: int):
    from swarmctl.formation import FormationError
    from swarmctl.formation.design import design_formation

    times, cpus, d, err = [], [], None, None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            d = design_formation(cfg)
        except FormationError as exc:
            err = str(exc)
        times.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return float(np.median(times)), float(np.median(cpus)), d, err


def plain_sdp(fw):
    """The plain formulation: cvxpy variables w (|E|) and t, L = B diag(w) B^T,
    L P̄ = 0, U2^T L U2 >= t I, |w| <= 1, maximise t; solved by Clarabel."""
    import cvxpy as cp

    B, U, pbar = fw.incidence, fw.u_perp, fw.pbar
    w, t = cp.Variable(B.shape[1]), cp.Variable()
    L = B @ cp.diag(w) @ B.T
    M = U.T @ L @ U
    cons = [L @ pbar == 0, (M + M.T) / 2 - t * np.eye(U.shape[1]) >> 0, cp.norm(w) <= 1]
    prob = cp.Problem(cp.Maximize(t), cons)
    t0 = time.perf_counter()
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:
        return time.perf_counter() - t0, None, f"solver failure ({exc})"
    dt = time.perf_counter() - t0
    if w.value is None or prob.status not in ("optimal", "optimal_inaccurate"):
        return dt, None, f"status {prob.status}"
    return dt, np.asarray(w.value), prob.status


def _spectrum(fw, w):
    ev = np.linalg.eigvalsh(fw.reduced(w / np.linalg.norm(w)))
    return ev[0], ev[-1]


def run(args: argparse.Namespace) -> int:
    import os

    from swarmctl.formation.blas import single_threaded_blas

    single_threaded_blas()
    print(f"swarmctl bench design  (cpus: {os.cpu_count()}, load average: "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())}; wall and CPU seconds of this "
          f"process, one BLAS thread: CPU time is the number to compare on a busy machine)")
    print("ratio = lambda_min / lambda_max of the non-zero spectrum of K L (scale-free; higher "
          "is better); margin = lambda_min for a unit-norm stress (RMS k = 1 on the gain route)")
    if not args.no_generated:
        print("\n1. generated generic frameworks: full design (stress + mu + h* for 2 modes)")
        print(f"{'case':<12}{'n':>5}{'m':>3}{'|E|':>6}  {'route':<6}{'wall s':>9}{'cpu s':>8}"
              f"{'margin':>11}{'ratio':>10}{'mu resid':>10}")
        for m in [int(x) for x in args.dims.split(",") if x]:
            for n in [int(x) for x in args.sizes.split(",") if x]:
                P, edges = generated_framework(n, m)
                cfg = _config(P, edges, f"gen{m}d_n{n}")
                dt, cpu, d, err = _design(cfg, args.repeat)
                if d is None:
                    print(f"{cfg.name:<12}{n:>5}{m:>3}{len(edges):>6}  rejected {dt:8.3f}"
                          f"{cpu:8.3f}  {err}")
                    continue
                print(f"{cfg.name:<12}{n:>5}{m:>3}{len(edges):>6}  {d.route:<6}{dt:9.3f}{cpu:8.3f}"
                      f"{d.stress.margin:11.3e}{d.stress.ratio:10.3e}"
                      f"{d.mu.residual.max():10.1e}", flush=True)
    print("\n2. shared frameworks (configs/bench): ours vs a plain cvxpy + Clarabel SDP")
    print(f"{'case':<12}{'n':>5}{'|E|':>6}  {'ours: route':<12}{'wall s':>9}{'cpu s':>8}"
          f"{'ratio':>10}{'margin':>11}  | {'SDP time s':>10}{'ratio':>10}{'lmin':>11}  ratio gain")
    from swarmctl.config.formation import load_formation

    for name in [c for c in args.cases.split(",") if c]:
        cfg = load_formation(BENCH_DIR / f"{name}.yaml")
        dt, cpu, d, err = _design(cfg, args.repeat)
        head = f"{name:<12}{cfg.n:>5}{len(cfg.edges):>6}  "
        ours = (f"{d.route:<12}{dt:9.3f}{cpu:8.3f}{d.stress.ratio:10.3e}{d.stress.margin:11.3e}"
                if d is not None else f"{'rejected':<12}{dt:9.3f}{cpu:8.3f}{'-':>10}{'-':>11}")
        if cfg.n > args.sdp_max_n:
            print(head + ours + "  | (SDP skipped: --sdp-max-n)", flush=True)
            continue
        from swarmctl.formation.framework import Framework

        fw = Framework(cfg.reference, cfg.edges)
        st, w, status = plain_sdp(fw)
        if w is None:
            print(head + ours + f"  | {st:10.3f}  {status}", flush=True)
        else:
            lo, hi = _spectrum(fw, w)
            gain = (f"{d.stress.ratio / (lo / hi):.2f}x" if d is not None and lo > 0 else "-")
            note = "" if lo > 1e-7 * hi else "  (SDP optimum ~0: extra zero eigenvalues)"
            print(head + ours + f"  | {st:10.3f} {lo / hi:10.3e} {lo:10.3e}  {gain}{note}",
                  flush=True)
        if err:
            print(f"    ours: {err}")
    return 0
