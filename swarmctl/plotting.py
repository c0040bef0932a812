"""Figures in the paper's style, written straight to PNG (no screen, no pyplot global state).

Formation plots (2D and 3D): coloured trajectories, initial positions as crosses, final positions
as dots, the graph's edges dashed on the final formation (and on optional snapshots), agents
labelled 1..n, equal axes. Time series: one line per label, optional log axis and mode bands.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from swarmctl.errors import SwarmctlError


class PlotError(SwarmctlError):
    """A plot could not be made from the data given (shapes, times, output path)."""


Edge = tuple[int, int]  # 0-based agent indices
Band = tuple[float, float, str]  # [t0, t1) labelled, e.g. a mode of the swarm


def _colours(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "turbo"]
    return [cmap(i % 10) if n <= 10 else cmap(i / max(n - 1, 1)) for i in range(n)]


def _nearest(times: np.ndarray, t: float) -> int:
    if t < times[0] - 1e-9 or t > times[-1] + 1e-9:
        raise PlotError(
            f"snapshot time {t} s is outside the trajectory's time range "
            f"[{times[0]}, {times[-1]}] s; pick a time inside it"
        )
    return int(np.argmin(np.abs(times - t)))


def _save(fig: Figure, path: str | Path, dpi: int) -> Path:
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        FigureCanvasAgg(fig)
        fig.savefig(path, dpi=dpi)
    except OSError as exc:
        raise PlotError(f"cannot write plot {path}: {exc.strerror or exc}; check the path") from exc
    return path


def _check(traj: np.ndarray, times: np.ndarray, edges: Sequence[Edge]) -> tuple:
    traj = np.asarray(traj, dtype=float)
    times = np.asarray(times, dtype=float)
    if traj.ndim != 3 or traj.shape[0] != times.shape[0] or traj.shape[0] < 1:
        raise PlotError(
            f"trajectory must be (T, n, m) with one time per sample; got {traj.shape} "
            f"for {times.shape[0]} times"
        )
    n = traj.shape[1]
    for i, j in edges:
        if not (0 <= i < n and 0 <= j < n):
            raise PlotError(f"edge ({i + 1}, {j + 1}) names an agent outside 1..{n}")
    return traj, times


def plot_trajectories(
    path: str | Path,
    edges: Sequence[Edge],
    traj: np.ndarray,
    times: np.ndarray,
    snapshots: Sequence[float] = (),
    *,
    title: str | None = None,
    highlight: Sequence[int] = (),
    labels: bool = True,
    caption: str | None = None,
    dpi: int = 130,
) -> Path:
    """The paper's formation figure: trajectories (T, n, m) with m = 2 or 3 (3D uses mplot3d).

    Crosses mark t = times[0], dots the last sample, dashed lines the graph's edges of the final
    formation; each snapshot time adds that formation (dots and dashed edges). `highlight` agents
    (0-based) are drawn red, as the paper's Fig. aff4 does for the agents that stop.
    """
    traj, times = _check(traj, times, edges)
    _, n, m = traj.shape
    if m not in (2, 3):
        raise PlotError(f"can only plot 2D or 3D formations, got dimension {m}")
    colours = _colours(n)
    for i in highlight:
        colours[i] = "red"
    fig = Figure(figsize=(6.4, 5.6) if m == 2 else (7.0, 6.4))
    ax = fig.add_subplot(projection="3d" if m == 3 else None)
    many = n > 60  # thin markers and no labels for big swarms
    flat = {"depthshade": False} if m == 3 else {}

    def formation(P: np.ndarray, marker: str, size: float, style: str, alpha: float) -> None:
        for i, j in edges:
            ax.plot(*P[[i, j]].T, style, color="0.35", lw=0.6 if many else 0.9, alpha=alpha)
        ax.scatter(*P.T, c=colours, marker=marker, s=size, zorder=3, **flat)

    for i in range(n):
        ax.plot(*traj[:, i].T, "-", color=colours[i], lw=0.5 if many else 1.0, alpha=0.85)
    ax.scatter(*traj[0].T, c=colours, marker="x", s=8 if many else 40, zorder=3, linewidths=1.2)
    for t in snapshots:
        formation(traj[_nearest(times, t)], "o", 6 if many else 22, "--", 0.6)
    formation(traj[-1], "o", 8 if many else 36, "--", 1.0)
    if labels and not many:
        span = float(np.ptp(traj[-1], axis=0).max()) or 1.0
        for i, p in enumerate(traj[-1]):
            ax.text(*(p + 0.03 * span), str(i + 1), fontsize=8, color=colours[i])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if m == 3:
        ax.set_zlabel("z [m]")
        # equal scale on the three axes, but no axis thinner than half the widest (readable)
        lo, hi = traj.min(axis=(0, 1)), traj.max(axis=(0, 1))
        half = np.maximum(hi - lo, 0.5 * (hi - lo).max() + 1e-9) / 2
        mid = (hi + lo) / 2
        ax.set_xlim(mid[0] - half[0], mid[0] + half[0])
        ax.set_ylim(mid[1] - half[1], mid[1] + half[1])
        ax.set_zlim(mid[2] - half[2], mid[2] + half[2])
        ax.set_box_aspect(half)
        for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
            axis.set_major_locator(MaxNLocator(5))
    else:
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, lw=0.3, alpha=0.5)
    stamps = ", ".join(f"{t:g}" for t in [*snapshots, times[-1]])
    ax.set_title(title or f"crosses t = {times[0]:g} s, dots t = {stamps} s", fontsize=10)
    if caption:
        fig.text(0.5, 0.01, caption, ha="center", va="bottom", fontsize=7, wrap=True)
    fig.tight_layout(rect=(0, 0.04 if caption else 0, 1, 1))
    return _save(fig, path, dpi)


def plot_series(
    path: str | Path,
    times: np.ndarray,
    series: Mapping[str, np.ndarray],
    ylabel: str,
    *,
    log: bool = False,
    bands: Sequence[Band] = (),
    title: str | None = None,
    xlabel: str = "t [s]",
    dpi: int = 130,
) -> Path:
    """Time series, one line per label (e.g. shape error, speed), with optional mode bands.

    Each value array has one entry per time (or (T, k): k lines sharing the label's colour).
    `bands` shades [t0, t1) with its label on top, e.g. the swarm's mode timeline.
    """
    times = np.asarray(times, dtype=float)
    if not series:
        raise PlotError(f"no series to plot in {path}; give at least one {{label: values}}")
    fig = Figure(figsize=(7.0, 3.6))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for k, (t0, t1, label) in enumerate(bands):
        ax.axvspan(t0, t1, color=f"C{k % 10}", alpha=0.10, lw=0)
        ax.text(
            (t0 + t1) / 2,
            1.0,
            label,
            transform=ax.get_xaxis_transform(),
            ha="center",
            va="bottom",
            fontsize=7,
        )
    for k, (label, values) in enumerate(series.items()):
        values = np.asarray(values, dtype=float)
        if values.shape[0] != times.shape[0]:
            raise PlotError(
                f"series {label!r} has {values.shape[0]} values for {times.shape[0]} times"
            )
        if log:
            values = np.where(values > 0, values, np.nan)  # log axes cannot show <= 0
        lines = ax.plot(times, values, color=f"C{k % 10}", lw=1.0)
        lines[0].set_label(label)
    if log:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(fontsize=8, loc="best")
    if title:
        ax.set_title(title, fontsize=10, pad=14 if bands else 6)
    fig.tight_layout()
    return _save(fig, path, dpi)
