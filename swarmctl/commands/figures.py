"""`swarmctl figures [--out DIR]`: reproduce the paper's Figs. aff1-aff4 and a 3D figure.

The paper states neither h, the overall kappa nor the initial conditions of its simulations; the
choices below are ours (docs/simulation.md explains each), picked so that each figure shows what
its caption says over the caption's time span. All are exact (expm) solutions of the linear loop.
"""

from __future__ import annotations

import argparse
import functools
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarmctl.commands.simulate import (
    SimulateError,
    design_of,
    load_scenario,
    scenario,
    summarize,
)
from swarmctl.errors import SwarmctlError
from swarmctl.formation.shape import formation_size
from swarmctl.formation.simulate import sample_times, simulate_exact
from swarmctl.plotting import plot_trajectories

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@dataclass(frozen=True)
class FigureSpec:
    """One figure: a mode of a formation file, flown from a seeded initial condition.

    P(0) = (p* - centroid) M^T + centroid + offset + noise N(0, 1): an affine image of the
    reference plus seeded Gaussian noise, so the transient towards S is visible while the shape
    reached stays recognisable (the gain route's oblique projection onto S amplifies noise).
    """

    key: str
    config: str  # file name under configs/
    mode: str
    duration: float  # [s], the caption's final time
    scale: float | None  # overall kappa multiplying Lmu; None: about one turn over `duration`
    start: tuple[tuple[float, ...], ...] = ((1.0, 0.0), (0.0, 1.0))  # M
    offset: tuple[float, ...] = (0.0, 0.0)
    noise: float = 0.2
    seed: int = 0
    h: float | None = None  # None: the design's recommended h
    snapshots: tuple[float, ...] = ()
    highlight: tuple[int, ...] = ()  # 1-based agents drawn red
    caption: str = ""

    def initial(self, reference: np.ndarray) -> np.ndarray:
        ref = np.asarray(reference, dtype=float)
        centre = ref.mean(axis=0)
        M = np.asarray(self.start, dtype=float)
        noise = np.random.default_rng(self.seed).normal(size=ref.shape) * self.noise
        return (ref - centre) @ M.T + centre + np.asarray(self.offset) + noise


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec(
        "aff1",
        "paper8.yaml",
        "aff1",
        250.0,
        scale=0.008,
        start=((4.0, 0.0), (0.0, 4.0)),
        noise=0.6,
        seed=15,
        caption="Fig. aff1, shaped consensus (kappa_s = kappa_r = -1): crosses t = 0, dots "
        "t = 250 s; an inward elliptical spiral onto an affine image of p*",
    ),
    FigureSpec(
        "aff2",
        "paper8.yaml",
        "aff2",
        250.0,
        scale=0.01,
        start=((0.6, 0.0), (0.0, 0.6)),
        noise=0.15,
        seed=16,
        snapshots=(175.0,),
        caption="Fig. aff2, area coverage (kappa_s = kappa_r = kappa_t1 = 1): snapshots at 175 s "
        "and 250 s; speed and size grow like exp(kappa_s t)",
    ),
    FigureSpec(
        "aff3",
        "paper8.yaml",
        "aff3",
        350.0,
        scale=0.03,
        start=((1.6, 0.4), (-0.2, 1.0)),
        noise=0.2,
        seed=57,
        highlight=(2,),
        caption="Fig. aff3, escort (kappa_r = kappa_t1 = 1): agent 2 (red) stops, the others "
        "settle on closed ellipses around it; dots t = 350 s",
    ),
    FigureSpec(
        "aff4",
        "paper8.yaml",
        "aff4",
        250.0,
        scale=0.02,
        noise=0.1,
        seed=19,
        highlight=(4, 8),
        caption="Fig. aff4, shear (kappa_s1 = 1): agents 4 and 8 (y* = 0, red) stop, rows y* = 1 "
        "and y* = -1 slide in opposite directions; dots t = 250 s",
    ),
)


# Used only when configs/ holds no 3D formation file with modes: six agents on an octahedron
# (complete graph, universally rigid), flying a helix (rotation about z while climbing).
BUILTIN_3D = "(built-in octahedron)"
OCTAHEDRON = {
    "name": "octahedron",
    "description": "built-in 3D example of swarmctl figures",
    "dimension": 3,
    "reference": [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1.2]],
    "edges": [[i, j] for i in range(1, 7) for j in range(i + 1, 7)],
    "modes": {"helix": {"kappa": {"rz": 1, "t3": 0.3}, "description": "spin about z, climb"}},
}
MODES_3D = ("helix", "tumble", "escort", "coverage", "consensus")
TURN = 1.7 * np.pi  # the 3D figure runs its mode for ~0.85 turn: orbits show, dots leave crosses


@functools.lru_cache(maxsize=1)
def _builtin_3d():
    from swarmctl.config.formation import parse_formation
    from swarmctl.formation.design import design_formation

    cfg = parse_formation(OCTAHEDRON, BUILTIN_3D)
    return cfg, design_formation(cfg)


def figure_3d() -> FigureSpec:
    """The 3D figure: on the first 3D formation file of configs/ with modes, else built-in."""
    from swarmctl.config.formation import load_formation

    for path in sorted(CONFIGS.glob("*.yaml")):
        try:
            cfg = load_formation(path)
        except SwarmctlError:  # not a formation file (swarm runs, missions)
            continue
        if cfg.dimension != 3 or not cfg.modes:
            continue
        modes = list(cfg.modes)
        mode = next((m for m in MODES_3D if m in modes), modes[0])
        config, name = path.name, cfg.name
        scale = None  # from the mode's own rate, see render()
        break
    else:
        config, name, mode, scale = BUILTIN_3D, OCTAHEDRON["name"], "helix", 0.03
    eye = tuple(map(tuple, np.eye(3)))
    return FigureSpec(
        "aff3d",
        config,
        mode,
        200.0,
        scale=scale,
        start=eye,
        offset=(0.0, 0.0, 0.0),
        noise=0.15,
        seed=5,
        caption=f"3D: {name}, mode {mode}: crosses t = 0, dots t = 200 s",
    )


def _one_turn(spec: FigureSpec) -> float:
    """kappa scale that runs the mode for ~one turn over the figure: TURN / (duration x rate),
    rate = max(|eig T|, |t| / size of p*)."""
    cfg, design = design_of(CONFIGS / spec.config)
    f = design.document.mode_field(spec.mode)
    size = float(formation_size(cfg.reference)) or 1.0
    rate = max(float(np.abs(np.linalg.eigvals(f.T)).max()), float(np.linalg.norm(f.t)) / size)
    if rate <= 0:
        return 1.0  # hold: nothing moves at any scale
    return TURN / (spec.duration * rate)


def render(spec: FigureSpec, out_dir: Path, time_factor: float = 1.0, samples: int = 1000):
    """Simulate `spec` exactly and write its PNG; returns (path, numbers)."""
    # a shorter run (smoke tests) keeps the picture: time shrinks, kappa grows by the same factor
    duration = spec.duration * time_factor
    base = spec.scale if spec.scale is not None else _one_turn(spec)
    scale = base / time_factor
    if spec.config == BUILTIN_3D:
        sc = scenario(*_builtin_3d(), spec.mode, h=spec.h, scale=scale)
    else:
        sc = load_scenario(CONFIGS / spec.config, spec.mode, h=spec.h, scale=scale)
    P0 = spec.initial(sc.reference)
    times = sample_times(duration, samples=samples)
    tr = simulate_exact(sc.A, P0, times)
    snaps = [t * time_factor for t in spec.snapshots]
    png = plot_trajectories(
        out_dir / f"{spec.key}.png",
        sc.edges,
        tr.positions,
        tr.times,
        snapshots=snaps,
        highlight=[i - 1 for i in spec.highlight],
        title=f"{spec.key}: {sc.name} / {spec.mode} (h = {sc.h:g}, kappa = {sc.scale:g})",
        caption=spec.caption,
    )
    numbers = summarize(sc, tr)
    numbers["h"], numbers["scale"], numbers["duration"] = sc.h, sc.scale, duration
    speeds = tr.speeds()[-1]
    numbers["slowest"] = int(np.argmin(speeds)) + 1
    numbers["slowest_speed"] = float(speeds.min())
    return png, numbers


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="runs/figures", help="output directory (runs/figures)")
    parser.add_argument(
        "--only", nargs="+", metavar="KEY", help="subset: aff1 aff2 aff3 aff4 aff3d"
    )
    parser.add_argument(
        "--time-factor",
        type=float,
        default=1.0,
        help="run each figure over this fraction of its time with kappa scaled up to match "
        "(quick previews/tests; 1.0 = the captions' times)",
    )
    parser.add_argument("--samples", type=int, default=1000, help="samples per trajectory")


def run(args: argparse.Namespace) -> int:
    if not (0 < args.time_factor <= 1.0):
        raise SimulateError(f"--time-factor must be in (0, 1], got {args.time_factor}")
    specs = list(FIGURES)
    specs.append(figure_3d())
    if args.only:
        known = {s.key for s in specs}
        unknown = [k for k in args.only if k not in known]
        if unknown:
            raise SimulateError(
                f"--only {unknown[0]}: no such figure; choose from {', '.join(sorted(known))}"
            )
        specs = [s for s in specs if s.key in args.only]
    out = Path(args.out)
    for spec in specs:
        t0 = time.perf_counter()
        png, v = render(spec, out, args.time_factor, args.samples)
        print(
            f"{spec.key}: {png}  mode {spec.mode}, t = {v['duration']:g} s, h = {v['h']:g}, "
            f"kappa = {v['scale']:g}: shape error {v['shape_error']:.1e}, size x"
            f"{v['size_growth']:.3g}, max speed {v['speed_max']:.3g} m/s, slowest agent "
            f"{v['slowest']} ({v['slowest_speed']:.2g} m/s) [{time.perf_counter() - t0:.1f} s]"
        )
    return 0
