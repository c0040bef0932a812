"""Plots and the printed summary of one run directory (`swarmctl plot RUN_DIR`, end of a run/demo).

Ground truth comes from the emulator's truth.csv (ENU, every vehicle at the truth rate); the mode
timeline and phase reasons from the GCS's events; clips and stale links from the agents' last
statuses. Figures reuse swarmctl/plotting.py (the paper's style):
  plots/trajectories.png   paper-style trajectories of the whole flight (crosses = start of
                           the formation phase, dots = the formation before landing)
  plots/phase-<k>-<name>.png  one such figure per flown phase (crosses = phase start, dots =
                           its middle and its end), like the paper's one figure per motion
  plots/shape_error.png    shape error e(p) (distance to the affine set S, relative) vs time
  plots/speed.png          every agent's horizontal speed vs time with the speed limit
  plots/size.png           formation size (RMS distance to the centroid) vs time
  plots/timeline.png       the mode timeline: |T|, |t| of the published field and the command
  plots/separation.png     the smallest distance between two airborne vehicles vs time, with
                           d_safe and the vehicles' contact distance (2 x vehicle radius)
  plots/scales.png         the principal scales of the affine image fitted to the truth vs time,
                           with the degenerate threshold
Every series plot carries the mode timeline as shaded bands.

Separation is computed here from truth.csv (airborne vehicles: more than AIRBORNE_UP above
home), the same quantity the emulator's separation monitor measures (sim/separation.py).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swarmctl.avoidance import HELD_NOTE
from swarmctl.runrecord import (
    RunDirError,
    RunLayout,
    read_csv,
    read_events,
    separation_summary,
    tracks_from_columns,
)


@dataclass(frozen=True)
class RunData:
    root: Path
    design: dict[str, Any]
    run: dict[str, Any]
    times: np.ndarray  # UNIX seconds (T,)
    positions: np.ndarray  # (T, n, 3) ENU
    velocities: np.ndarray
    events: list[dict[str, Any]]
    ids: tuple[int, ...] = ()  # vehicle (agent) id of each column of positions

    @property
    def t0(self) -> float:
        return float(self.times[0])


def load_run(root: Path) -> RunData:
    lay = RunLayout(Path(root))
    if not lay.design.is_file():
        raise RunDirError(f"{lay.design}: not found; is {root} a run directory of `swarmctl run`?")
    design = json.loads(lay.design.read_text())
    run = json.loads(lay.run_json.read_text()) if lay.run_json.is_file() else {}
    cols = read_csv(lay.truth)
    tr = tracks_from_columns(cols, "time_unix", "sysid", ("east", "north", "up"),
                             ("v_east", "v_north", "v_up"))
    events = read_events(root) if lay.events.is_file() else []
    return RunData(Path(root), design, run, tr.times, tr.positions, tr.velocities, events,
                   tr.ids)


def phase_bands(data: RunData) -> list[tuple[float, float, str]]:
    """(t0, t1, label) per mission phase, seconds from the start of truth.csv."""
    phases = [e for e in data.events if e["kind"] == "phase"]
    out = []
    end = float(data.times[-1])
    for k, e in enumerate(phases):
        t1 = phases[k + 1]["t"] if k + 1 < len(phases) else end
        label = e.get("phase") or "end"
        if t1 > e["t"]:
            out.append((e["t"] - data.t0, t1 - data.t0, label))
    return out


def shape_series(data: RunData) -> np.ndarray:
    from swarmctl.formation.shape import shape_error

    m = int(data.design["dimension"])
    ref = np.asarray(data.design["reference"], dtype=float)
    return np.array([shape_error(ref, P[:, :m]) for P in data.positions])


def size_series(data: RunData) -> np.ndarray:
    m = int(data.design["dimension"])
    P = data.positions[:, :, :m]
    return np.sqrt(((P - P.mean(axis=1, keepdims=True)) ** 2).sum(axis=2).mean(axis=1))


def flying_window(data: RunData) -> tuple[int, int]:
    """Sample indices from the first formation phase (after take-off) to the start of landing."""
    t = data.times
    start, end = 0, len(t) - 1
    for e in data.events:
        if e["kind"] == "phase" and e.get("previous") == "takeoff":
            start = int(np.searchsorted(t, e["t"]))
        if e["kind"] == "mode" and e.get("command") == "land":
            end = min(end, int(np.searchsorted(t, e["t"])))
    if end <= start:
        start, end = 0, len(t) - 1
    return start, end


def mode_timeline(data: RunData, rel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frobenius norm of T, norm of t and the command of the active mode at each sample."""
    T_norm, t_norm, command = np.zeros(len(rel)), np.zeros(len(rel)), np.zeros(len(rel))
    codes = {"fly": 0.0, "hold": 1.0, "land": 2.0}
    for e in sorted((e for e in data.events if e["kind"] == "mode"), key=lambda e: e["seq"]):
        k = int(np.searchsorted(rel, e["activate_at"] - data.t0))
        T_norm[k:] = float(np.linalg.norm(e["field_T"]))
        t_norm[k:] = float(np.linalg.norm(e["field_t"]))
        command[k:] = codes.get(e["command"], np.nan)
    return T_norm, t_norm, command


AIRBORNE_UP = 0.3  # m above home: a vehicle counts as flying in the separation


def separation_series(data: RunData, chunk: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Per truth sample: the smallest distance between two airborne vehicles (inf if fewer
    than two fly) and that pair's ids (T, 2; 0 when none). 3D distances."""
    P = data.positions
    T, n = P.shape[:2]
    dist = np.full(T, np.inf)
    pair = np.zeros((T, 2), dtype=int)
    if n < 2:
        return dist, pair
    ids = np.array(data.ids if data.ids else range(1, n + 1))
    iu, ju = np.triu_indices(n, 1)
    for a in range(0, T, chunk):
        Q = P[a : a + chunk]
        d = np.linalg.norm(Q[:, iu] - Q[:, ju], axis=2)  # (t, pairs)
        up = Q[:, :, 2] > AIRBORNE_UP
        d[~(up[:, iu] & up[:, ju])] = np.inf
        k = d.argmin(axis=1)
        dist[a : a + chunk] = d[np.arange(len(k)), k]
        pair[a : a + chunk] = np.column_stack([ids[iu[k]], ids[ju[k]]])
    pair[~np.isfinite(dist)] = 0
    return dist, pair


def scale_series(data: RunData) -> np.ndarray:
    """Per truth sample: the principal scales (T, m) of the affine image fitted to it."""
    from swarmctl.formation.shape import affine_image

    m = int(data.design["dimension"])
    ref = np.asarray(data.design["reference"], dtype=float)
    return np.array([affine_image(ref, Q[:, :m]).scales for Q in data.positions])


def write_plots(data: RunData) -> list[Path]:
    """Every plot of a run into its plots/ directory; returns the files written."""
    from swarmctl.plotting import plot_trajectories

    out_dir = RunLayout(data.root).plots
    out_dir.mkdir(parents=True, exist_ok=True)
    m = int(data.design["dimension"])
    edges = [(int(i) - 1, int(j) - 1) for i, j in data.design["edges"]]
    rel = data.times - data.t0
    bands = phase_bands(data)
    a, b = flying_window(data)
    traj = data.positions[a : b + 1, :, :m]
    name = data.design.get("formation", "")
    paths = [plot_trajectories(out_dir / "trajectories.png", edges, traj, rel[a : b + 1],
                               title=f"{name}: whole flight, crosses t = {rel[a]:.0f} s, "
                                     f"dots t = {rel[b]:.0f} s")]
    paths += _phase_plots(data, out_dir, edges, rel, bands, (a, b))
    paths += _series_plots(data, out_dir, rel, bands)
    return paths


def _phase_plots(data: RunData, out_dir: Path, edges, rel, bands, window) -> list[Path]:
    """One figure per flown phase, as the paper shows one figure per motion."""
    from swarmctl.plotting import plot_trajectories

    m = int(data.design["dimension"])
    name = data.design.get("formation", "")
    a, b = window
    paths, k = [], 0
    for t0, t1, label in bands:
        i0, i1 = np.searchsorted(rel, t0), np.searchsorted(rel, t1) - 1
        if label in ("takeoff", "land", None) or i1 - i0 < 3 or i0 < a or i1 > b:
            continue
        k += 1
        mid = [0.5 * (t0 + t1)]
        paths.append(plot_trajectories(
            out_dir / f"phase-{k}-{label}.png", edges, data.positions[i0 : i1 + 1, :, :m],
            rel[i0 : i1 + 1], snapshots=mid,
            title=f"{name}, phase {label}: crosses t = {t0:.0f} s, dots t = {mid[0]:.0f}, "
                  f"{t1:.0f} s"))
    return paths


def _series_plots(data: RunData, out_dir: Path, rel, bands) -> list[Path]:
    """Shape error, speeds, size, the mode timeline, separation and principal scales."""
    from swarmctl.plotting import plot_series

    m = int(data.design["dimension"])
    paths = []
    err = shape_series(data)
    paths.append(plot_series(out_dir / "shape_error.png", rel, {"shape error": err},
                             "distance to S (relative)", log=True, bands=bands,
                             title="shape error vs time"))
    speed = np.linalg.norm(data.velocities[:, :, :m], axis=2)
    limit = data.run.get("speed_limit")
    series = {"agents": speed}
    if limit:
        series["limit"] = np.full(len(rel), float(limit))
    paths.append(plot_series(out_dir / "speed.png", rel, series, "speed [m/s]", bands=bands,
                             title="agent speeds vs time"))
    paths.append(plot_series(out_dir / "size.png", rel, {"size": size_series(data)},
                             "RMS radius [m]", bands=bands, title="formation size vs time"))
    T_norm, t_norm, command = mode_timeline(data, rel)
    paths.append(plot_series(out_dir / "timeline.png", rel,
                             {"|T| (rotation/scaling rate)": T_norm,
                              "|t| (translation rate)": t_norm,
                              "command (0 fly, 1 hold, 2 land)": command},
                             "1/s  |  command", bands=bands,
                             title="mode timeline: published field and command (at activation)"))
    safety = data.run.get("safety") or {}
    dist, _ = separation_series(data)
    series = {"min pairwise distance": np.where(np.isfinite(dist), dist, np.nan)}
    if safety.get("d_safe"):
        series[f"d_safe {safety['d_safe']:g} m"] = np.full(len(rel), float(safety["d_safe"]))
    if safety.get("vehicle_radius"):
        contact = 2.0 * float(safety["vehicle_radius"])
        series[f"contact {contact:g} m"] = np.full(len(rel), contact)
    avoid = "" if not safety else (" (collision avoidance on)" if safety.get("avoid") else
                                   " (collision avoidance OFF)")
    paths.append(plot_series(out_dir / "separation.png", rel, series, "distance [m]",
                             bands=bands, title="smallest distance between two airborne "
                                                f"vehicles{avoid}"))
    scales = scale_series(data)
    series = {"principal scales": scales}
    if safety.get("min_scale"):
        series["degenerate below"] = np.full(len(rel), float(safety["min_scale"]))
    paths.append(plot_series(out_dir / "scales.png", rel, series, "m per p* unit",
                             bands=bands, title="principal scales of the fitted affine image"))
    return paths


def held_agents(lay: RunLayout) -> list[int]:
    """Agents whose status said, at least once, that collision avoidance held them (almost)
    still for longer than their report_after while the formation asked them to move."""
    if not lay.status.is_file():
        return []
    import csv

    with lay.status.open(newline="") as f:
        return sorted({int(r["id"]) for r in csv.DictReader(f)
                       if HELD_NOTE in (r.get("note") or "")})


def monitor_counts(root: Path) -> dict[str, Any] | None:
    """The emulator's separation monitor for the run (every physics tick, separation.json):
    near misses (< warn_distance), collisions (< collision_distance), vehicles crashed. None
    when the emulator wrote none (an older emulator, or a run without one)."""
    sep = separation_summary(root)
    if sep is None:
        return None
    keys = ("warn_distance", "collision_distance", "near_misses", "collisions", "min_distance")
    return {**{k: sep.get(k) for k in keys}, "crashed": list(sep.get("crashed") or [])}


def summarise(data: RunData) -> dict[str, Any]:
    """Phases with times and reasons, final shape error, max speeds, clips, stale events."""
    rel0 = data.t0
    phases = [{"phase": e.get("phase"), "t": round(e["t"] - rel0, 2), "reason": e.get("reason"),
               "abort": e.get("abort", False)} for e in data.events if e["kind"] == "phase"]
    err = shape_series(data)
    a, b = flying_window(data)
    m = int(data.design["dimension"])
    speed = np.linalg.norm(data.velocities[:, :, :m], axis=2)
    lay = RunLayout(data.root)
    clips: dict[int, tuple[int, int]] = {}
    if lay.status.is_file():
        st = read_csv(lay.status)
        for i, sc, fc in zip(st["id"], st["speed_clips"], st["fence_clips"], strict=True):
            clips[int(i)] = (int(sc), int(fc))
    kinds = ("stale", "lost", "refused")
    avoid: dict[int, int] = {}
    if lay.status.is_file():
        st = read_csv(lay.status)
        if "avoid_ticks" in st:
            for i, n in zip(st["id"], st["avoid_ticks"], strict=True):
                if np.isfinite(n):
                    avoid[int(i)] = int(n)
    dist, pair = separation_series(data)
    safety = data.run.get("safety") or {}
    d_safe = safety.get("d_safe")
    finite = np.isfinite(dist)
    k = int(np.argmin(np.where(finite, dist, np.inf))) if finite.any() else None
    dt = np.diff(data.times, append=data.times[-1])
    scales = scale_series(data)
    return {
        "run_dir": str(data.root),
        "duration_s": round(float(data.times[-1] - data.times[0]), 1),
        "phases": phases,
        "final_shape_error": float(err[b]) if len(err) else None,
        "min_shape_error_flying": float(err[a : b + 1].min()) if b >= a else None,
        "max_speed": {str(i + 1): round(float(speed[a : b + 1, i].max()), 2)
                      for i in range(speed.shape[1])},
        "clips": {str(i): {"speed": c[0], "fence": c[1]} for i, c in sorted(clips.items())},
        "separation": {
            "min_m": float(dist[k]) if k is not None else None,
            "t": round(float(data.times[k] - rel0), 2) if k is not None else None,
            "pair": pair[k].tolist() if k is not None else None,
            "d_safe": d_safe, "avoid": safety.get("avoid"),
            "below_d_safe_s": round(float(dt[finite & (dist < d_safe)].sum()), 2)
            if d_safe else None,
        },
        "monitor": monitor_counts(data.root),
        "avoid_ticks": {str(i): n for i, n in sorted(avoid.items())},
        "avoid_held": held_agents(lay),
        "scales": {"final": [round(float(x), 3) for x in scales[b]] if len(scales) else None,
                   "min_flying": round(float(scales[a : b + 1, -1].min()), 3)
                   if b >= a and len(scales) else None,
                   "threshold": safety.get("min_scale")},
        **{k: [e for e in data.events if e["kind"] == k] for k in kinds},
    }


def format_summary(s: dict[str, Any]) -> str:
    lines = [f"run {s['run_dir']} ({s['duration_s']} s of truth)", "phases:"]
    for p in s["phases"]:
        lines.append(f"  {p['t']:7.2f} s  {str(p['phase']):<14} {p['reason']}"
                     + ("  [ABORT]" if p["abort"] else ""))
    fe = s["final_shape_error"]
    lines.append(f"final shape error (before landing): {'-' if fe is None else f'{fe:.4f}'}"
                 f"   best while flying: {s['min_shape_error_flying']:.4f}")
    ms = s["max_speed"]
    lines.append("max speed [m/s]: " + ", ".join(f"{i}: {v}" for i, v in ms.items()))
    total_sc = sum(c["speed"] for c in s["clips"].values())
    total_fc = sum(c["fence"] for c in s["clips"].values())
    lines.append(f"clips: speed {total_sc}, fence {total_fc} ticks"
                 + (" (per-agent clipping distorts the shape)" if total_sc + total_fc else ""))
    sep = s.get("separation") or {}
    if sep.get("min_m") is not None:
        under = (f"; {sep['below_d_safe_s']} s below d_safe {sep['d_safe']:g} m"
                 if sep.get("d_safe") else "")
        lines.append(f"min separation: {sep['min_m']:.3f} m (agents {sep['pair'][0]} and "
                     f"{sep['pair'][1]} at {sep['t']:.1f} s){under}; collision avoidance "
                     f"{'on' if sep.get('avoid') else 'off' if sep.get('avoid') is False else '?'}"
                     f", {sum(s.get('avoid_ticks', {}).values())} filtered ticks")
    if s.get("avoid_held"):
        lines.append(f"collision avoidance held agent(s) {s['avoid_held']} still while the "
                     "formation asked them to move (it wants them closer than d_safe: see "
                     "their logs; change the mode or scale up the formation)")
    mon = s.get("monitor")
    if mon:
        crashed = f", crashed: {mon['crashed']}" if mon["crashed"] else ""
        lines.append(f"separation monitor (emulator, every physics tick): {mon['near_misses']} "
                     f"near misses (< {mon['warn_distance']:g} m), {mon['collisions']} "
                     f"collisions (< {mon['collision_distance']:g} m){crashed}")
    sc = s.get("scales") or {}
    if sc.get("final"):
        lines.append("principal scales (final): " + "/".join(f"{x:.2f}" for x in sc["final"])
                     + f", smallest while flying {sc['min_flying']:.2f}"
                     + (f" (degenerate below {sc['threshold']:g})" if sc.get("threshold")
                        else ""))
    lines.append(f"stale events: {len(s['stale'])}, lost agents: "
                 f"{sorted({e['agent'] for e in s['lost']}) or 'none'}, refused requests: "
                 f"{len(s['refused'])}")
    return "\n".join(lines)


def report(root: Path) -> str:
    """Write plots/, summary.json and summary.txt; return the summary text."""
    try:
        data = load_run(Path(root))
    except RunDirError as exc:
        return f"no plots: {exc}"
    if len(data.times) < 2:
        return f"no plots: {root} has fewer than two truth samples"
    paths = write_plots(data)
    s = summarise(data)
    text = format_summary(s) + "\nplots: " + ", ".join(str(p) for p in paths)
    (Path(root) / "summary.json").write_text(json.dumps(s, indent=1, default=str) + "\n")
    (Path(root) / "summary.txt").write_text(text + "\n")
    return text
