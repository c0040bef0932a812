"""`swarmctl simulate CONFIG --mode NAME`: offline closed loop of one formation mode.

dP/dt = A P with A = -h K L + kappa Lmu (paper-notes §1), integrated exactly by expm, or by RK4 /
the exact per-period map when saturation, a control period, a delay or a vehicle lag is asked
for. Prints a summary (shape error, steady velocity against the prediction kappa Lmu P, size
growth); optionally writes the trajectory (CSV/NPZ) and a paper-style PNG.
"""

from __future__ import annotations

import argparse
import functools
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.linalg

from swarmctl.errors import SwarmctlError
from swarmctl.formation.shape import formation_size
from swarmctl.formation.simulate import Trajectory, Variant, sample_times, simulate


class SimulateError(SwarmctlError):
    """Bad `swarmctl simulate` input: mode, initial condition file, numbers."""


@dataclass(frozen=True)
class Scenario:
    """One mode of one formation, ready to integrate: dP/dt = A P."""

    name: str
    mode: str
    reference: np.ndarray  # p* as written in the file (n, m)
    edges: tuple[tuple[int, int], ...]  # 0-based
    A: np.ndarray  # -h K L + kappa Lmu
    Lmu: np.ndarray  # kappa Lmu: the steady velocity on S is Lmu @ P
    h: float
    scale: float
    h_critical: float | None  # exact critical gain of the (scaled) mode, if the design gives it


def _mtime(path: Path) -> int:
    try:
        return path.stat().st_mtime_ns
    except OSError:
        return -1  # let the loader report the missing file in its own words


@functools.lru_cache(maxsize=8)
def _config(path: str, mtime_ns: int):
    from swarmctl.config.formation import load_formation

    return load_formation(path)


@functools.lru_cache(maxsize=8)
def _design(path: str, mtime_ns: int):
    from swarmctl.formation.design import design_formation

    return design_formation(_config(path, mtime_ns))


def design_of(config: str | Path):
    """(config, design) of a formation file, cached so that figures/tests design it once."""
    path = Path(config)
    return _config(str(path), _mtime(path)), _design(str(path), _mtime(path))


def load_scenario(
    config: str | Path, mode: str, h: float | None = None, scale: float = 1.0
) -> Scenario:
    """Design `config` and build the closed loop of `mode` at gain h and overall scale kappa."""
    path = Path(config)
    cfg = _config(str(path), _mtime(path))  # cheap: check the request before designing
    _check_request(cfg, str(config), mode, h, scale)
    cfg, design = design_of(path)
    return scenario(cfg, design, mode, h, scale)


def _check_request(cfg, where: str, mode: str, h: float | None, scale: float) -> None:
    modes = list(cfg.modes)
    if mode not in modes:
        raise SimulateError(
            f"formation {cfg.name!r} ({where}) has no mode {mode!r}; "
            f"choose one of: {', '.join(modes) or '(none defined)'}"
        )
    if h is not None and not (math.isfinite(h) and h > 0):
        raise SimulateError(f"--h must be a positive gain, got {h}")
    if not math.isfinite(scale) or scale == 0:
        raise SimulateError(f"--scale must be a non-zero finite number, got {scale}")


def scenario(cfg, design, mode: str, h: float | None = None, scale: float = 1.0) -> Scenario:
    """The closed loop A = -h K L + kappa Lmu(field of `mode`) of a designed formation."""
    _check_request(cfg, cfg.source, mode, h, scale)
    field = design.document.mode_field(mode).scaled(scale)  # Lmu is linear in the field
    gain = float(design.h if h is None else h)
    try:
        h_crit = float(design.stability(field).h_critical)
    except Exception:  # noqa: BLE001 - a diagnostic only; the simulation does not depend on it
        h_crit = None
    return Scenario(
        name=cfg.name,
        mode=mode,
        reference=np.asarray(cfg.reference, dtype=float),
        edges=tuple((int(i), int(j)) for i, j in cfg.edges),
        A=np.asarray(design.closed_loop(field, h=gain), dtype=float),
        Lmu=np.asarray(design.lmu(field), dtype=float),
        h=gain,
        scale=float(scale),
        h_critical=h_crit,
    )


def off_shape(A: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    """(max Re, largest stable ZOH period) of the off-shape eigenvalues of A.

    S = span[p*, 1] is A-invariant, so in the basis [S, U_perp] A is block upper triangular and
    the off-shape eigenvalues are those of U_perp^T A U_perp. Forward-Euler/ZOH keeps a mode
    lambda iff |1 + dt lambda| < 1, i.e. dt < -2 Re(lambda) / |lambda|^2.
    """
    n = reference.shape[0]
    U = scipy.linalg.null_space(np.hstack([reference, np.ones((n, 1))]).T)
    if U.shape[1] == 0:
        return -math.inf, math.inf
    lam = np.linalg.eigvals(U.T @ A @ U)
    abscissa = float(lam.real.max())
    if abscissa >= 0:
        return abscissa, 0.0
    return abscissa, float(np.min(-2 * lam.real / np.abs(lam) ** 2))


def initial_positions(
    kind: str, reference: np.ndarray, seed: int = 0, spread: float = 1.0
) -> np.ndarray:
    """P(0): 'reference' (p* itself), 'scattered' (seeded normal around the centroid with std
    spread x the size of p*), 'affine' (random affine image of p* plus spread x 10 % noise), or a
    CSV/NPY file with one row per agent."""
    ref = np.asarray(reference, dtype=float)
    n, m = ref.shape
    if not (math.isfinite(spread) and spread >= 0):
        raise SimulateError(f"--spread must be >= 0, got {spread}")
    rng = np.random.default_rng(seed)
    size = float(formation_size(ref)) or 1.0
    centre = ref.mean(axis=0)
    if kind == "reference":
        return ref.copy()
    if kind == "scattered":
        return centre + rng.normal(size=(n, m)) * spread * size
    if kind == "affine":
        Q, _ = np.linalg.qr(rng.normal(size=(m, m)))
        Q *= np.sign(np.linalg.det(Q))  # a rotation, no reflection
        M = (
            Q
            @ np.diag(rng.uniform(0.6, 1.8, size=m))
            @ (np.eye(m) + np.triu(rng.normal(scale=0.3, size=(m, m)), 1))
        )
        b = rng.normal(size=m) * size
        return (ref - centre) @ M.T + centre + b + rng.normal(size=(n, m)) * 0.1 * spread * size
    return _read_positions(Path(kind), n, m)


def _read_positions(path: Path, n: int, m: int) -> np.ndarray:
    if not path.exists():
        raise SimulateError(
            f"--init {path}: no such file; use reference, scattered, affine or a CSV/NPY file "
            f"with {n} rows of {m} coordinates"
        )
    try:
        if path.suffix.lower() == ".npy":
            P = np.load(path, allow_pickle=False)
        else:
            P = np.loadtxt(path, delimiter=",", comments="#", ndmin=2)
    except (ValueError, OSError) as exc:
        raise SimulateError(
            f"--init {path}: cannot read it as {'NPY' if path.suffix == '.npy' else 'CSV'} "
            f"numbers ({exc}); write {n} rows of {m} comma-separated coordinates"
        ) from exc
    P = np.asarray(P, dtype=float)
    if P.shape != (n, m):
        raise SimulateError(
            f"--init {path}: has shape {P.shape} but the formation needs ({n}, {m}): "
            f"one row per agent 1..{n}, {m} coordinates each"
        )
    if not np.all(np.isfinite(P)):
        raise SimulateError(f"--init {path}: contains NaN or infinite coordinates")
    return P


def summarize(sc: Scenario, tr: Trajectory) -> dict[str, float]:
    """Final shape error, steady velocity vs the prediction kappa Lmu P, size growth."""
    from swarmctl.formation.shape import shape_error

    P, V = tr.final, tr.velocities[-1]
    predicted = sc.Lmu @ P
    norm = float(np.linalg.norm(predicted))
    return {
        "shape_error": float(shape_error(sc.reference, P)),
        "velocity_error": float(np.linalg.norm(V - predicted) / norm) if norm > 0 else math.nan,
        "speed_max": float(np.linalg.norm(V, axis=1).max()),
        "size_growth": float(formation_size(P) / max(formation_size(tr.positions[0]), 1e-300)),
    }


def write_trajectory(path: str | Path, sc: Scenario, tr: Trajectory) -> Path:
    """CSV (t, agent 1..n, position, velocity per row) or NPZ (arrays + edges + reference)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".npz"):
        raise SimulateError(f"--out {path}: unknown format {suffix or '(none)'}; use .csv or .npz")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if suffix == ".npz":
            np.savez_compressed(
                path,
                times=tr.times,
                positions=tr.positions,
                velocities=tr.velocities,
                edges=np.array(sc.edges, dtype=int).reshape(-1, 2) + 1,
                reference=sc.reference,
                mode=sc.mode,
                formation=sc.name,
                h=sc.h,
                scale=sc.scale,
                method=tr.method,
            )
        else:
            T, n, m = tr.positions.shape
            axes = "xyz"[:m]
            header = ",".join(["t", "agent", *axes, *(f"v{a}" for a in axes)])
            table = np.column_stack(
                [
                    np.repeat(tr.times, n),
                    np.tile(np.arange(1, n + 1), T),
                    tr.positions.reshape(-1, m),
                    tr.velocities.reshape(-1, m),
                ]
            )
            fmt = ["%.6f", "%d"] + ["%.9g"] * (2 * m)
            np.savetxt(path, table, delimiter=",", header=header, comments="", fmt=fmt)
    except OSError as exc:
        raise SimulateError(f"--out {path}: cannot write it: {exc.strerror or exc}") from exc
    return path


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="formation file (configs/*.yaml)")
    parser.add_argument("--mode", required=True, help="mode of the formation file to fly")
    parser.add_argument("--duration", type=float, default=100.0, help="swarm seconds (100)")
    grid = parser.add_mutually_exclusive_group()
    grid.add_argument("--dt", type=float, help="sample interval [s] (default duration/500)")
    grid.add_argument("--samples", type=int, help="number of samples instead of --dt")
    parser.add_argument(
        "--init",
        default="scattered",
        help="initial condition: scattered | reference | affine | FILE.csv/.npy (n x m)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of scattered/affine (0)")
    parser.add_argument("--spread", type=float, default=1.0, help="size of the scatter (1.0)")
    parser.add_argument("--h", type=float, help="stress gain h (default: the design's)")
    parser.add_argument("--scale", type=float, default=1.0, help="overall kappa on Lmu (1.0)")
    parser.add_argument("--saturate", type=float, metavar="V", help="per-agent speed limit")
    parser.add_argument("--period", type=float, metavar="DT", help="ZOH control period [s]")
    parser.add_argument("--delay", type=float, default=0.0, metavar="TAU", help="delay [s]")
    parser.add_argument("--lag", type=float, metavar="TV", help="vehicle velocity lag [s]")
    parser.add_argument("--step", type=float, help="RK4 step [s] (default automatic)")
    parser.add_argument("--out", help="write the trajectory to traj.csv or traj.npz")
    parser.add_argument("--plot", help="write a paper-style PNG of the trajectories")
    parser.add_argument("--snapshots", type=float, nargs="*", default=[], help="plot times [s]")
    parser.add_argument(
        "--shape-plot", metavar="PNG", help="write shape error and max speed vs time (log axis)"
    )
    parser.add_argument("--avoid", type=float, metavar="D_SAFE",
                        help="collision-avoidance filter keeping pairs >= D_SAFE m apart "
                             "(needs --saturate: the speed limit bounds how far it looks)")
    parser.add_argument("--gamma", type=float, default=4.0,
                        help="barrier gain of --avoid [1/s] (4; gamma x --period <= 1)")
    parser.add_argument("--warn-distance", type=float, metavar="M",
                        help="near-miss distance of the separation summary (D_SAFE or 1 m)")


def run(args: argparse.Namespace) -> int:
    if args.duration is None or not (math.isfinite(args.duration) and args.duration > 0):
        raise SimulateError(f"--duration must be a positive number of seconds, got {args.duration}")
    sc = load_scenario(args.config, args.mode, h=args.h, scale=args.scale)
    P0 = initial_positions(args.init, sc.reference, args.seed, args.spread)
    times = sample_times(args.duration, dt=args.dt, samples=args.samples)
    hook = _avoidance(args)
    variant = Variant(args.saturate, args.period, args.delay or 0.0, args.lag, args.step,
                      filter=hook)
    abscissa, max_period = off_shape(sc.A, sc.reference) if sc.A.shape[0] <= 600 else (None, None)
    t0 = time.perf_counter()
    tr = simulate(sc.A, P0, times, variant)
    wall = time.perf_counter() - t0
    s = summarize(sc, tr)
    n, m = sc.reference.shape
    print(f"{sc.name}: mode {sc.mode}, n = {n}, {m}D, h = {sc.h:g}, kappa scale = {sc.scale:g}")
    if sc.h_critical is not None:
        print(f"  exact critical gain h* = {sc.h_critical:.4g} (converges to S iff h > h*)")
    if abscissa is not None:
        print(
            f"  off-shape max Re eig = {abscissa:.4g}, largest stable control period = "
            f"{max_period:.4g} s"
        )
        if args.period and args.period > max_period:
            print(
                f"  warning: --period {args.period:g} s exceeds {max_period:.4g} s: "
                f"the held command diverges off S"
            )
    print(f"  {tr.method}: {args.duration:g} s of swarm time, {tr.steps} steps, {wall:.3f} s wall")
    print(f"  final shape error {s['shape_error']:.3e} (0 on S)")
    print(
        f"  steady velocity vs kappa Lmu P: relative error {s['velocity_error']:.3e}, "
        f"max speed {s['speed_max']:.4g} m/s"
    )
    print(f"  size growth x{s['size_growth']:.4g} (RMS radius final / initial)")
    _print_separation(args, tr, hook)
    if args.out:
        print(f"  trajectory -> {write_trajectory(args.out, sc, tr)}")
    _write_plots(args, sc, tr)
    return 0


def _write_plots(args: argparse.Namespace, sc, tr) -> None:
    """--plot (trajectories with snapshots) and --shape-plot (shape error and speed)."""
    if args.plot:
        from swarmctl.plotting import plot_trajectories

        png = plot_trajectories(
            args.plot,
            sc.edges,
            tr.positions,
            tr.times,
            snapshots=args.snapshots,
            title=f"{sc.name} / {sc.mode}: crosses t = 0, dots t = "
            + ", ".join(f"{t:g}" for t in [*args.snapshots, tr.times[-1]])
            + " s",
        )
        print(f"  plot -> {png}")
    if args.shape_plot:
        from swarmctl.formation.shape import shape_error
        from swarmctl.plotting import plot_series

        err = np.array([shape_error(sc.reference, P) for P in tr.positions])
        png = plot_series(
            args.shape_plot,
            tr.times,
            {"shape error (distance to S)": err, "max speed [m/s]": tr.speeds().max(axis=1)},
            "shape error / speed",
            log=True,
            title=f"{sc.name} / {sc.mode} ({tr.method})",
        )
        print(f"  shape plot -> {png}")


def _avoidance(args: argparse.Namespace):
    """The swarm-wide safety filter of --avoid (swarmctl.avoidance), or None."""
    if args.avoid is None:
        return None
    from swarmctl.avoidance import AvoidanceError, Barrier, SwarmFilter

    if args.saturate is None:
        raise SimulateError("--avoid needs --saturate V: the filter keeps commands within the "
                            "speed limit, which also bounds how far it has to look")
    try:
        barrier = Barrier(d_safe=args.avoid, gamma=args.gamma, max_speed=args.saturate)
        if args.period:
            barrier.check_period(args.period)
    except AvoidanceError as exc:
        raise SimulateError(f"--avoid/--gamma: {exc}") from None
    return SwarmFilter(barrier)


def _print_separation(args: argparse.Namespace, tr: Trajectory, hook) -> None:
    """Minimum separation and near misses on the trajectory's samples (sim.separation)."""
    from sim.separation import SeparationMonitor

    warn = args.warn_distance or args.avoid or 1.0
    if not (math.isfinite(warn) and warn > 0):
        raise SimulateError(f"--warn-distance must be > 0 m, got {warn}")
    mon = SeparationMonitor(warn, 0.5 * warn)
    for t, P in zip(tr.times, tr.positions, strict=True):
        mon.update(float(t), P)
    mon.finish()
    pair = "" if mon.min_pair is None else (
        f" (agents {mon.min_pair[0]}-{mon.min_pair[1]} at t = {mon.min_time:.3g} s)")
    print(f"  separation: min {mon.min_distance:.4g} m{pair}; {mon.near_misses} near misses "
          f"(< {warn:g} m), {mon.collisions} collisions (< {0.5 * warn:g} m) on the samples")
    if hook is not None and hook.calls:
        n = tr.positions.shape[1]
        share = hook.interventions.sum() / (hook.calls * n)
        print(f"  avoidance (d_safe {args.avoid:g} m, gamma {args.gamma:g}): intervened in "
              f"{100 * share:.2f} % of agent-commands, infeasible {int(hook.infeasible.sum())}, "
              f"stalled {int(hook.stalled.sum())} ({hook.calls} filter calls)")
