"""The run report's flight safety: minimum separation of airborne vehicles from truth.csv (the
separation plot and the summary line), and the principal scales of the fitted image."""

from __future__ import annotations

import json

import numpy as np
import pytest

from swarmctl.runplots import load_run, report, scale_series, separation_series
from tests.unit.formation.gen import OCTAGON, octagon8

T = np.arange(0.0, 10.0, 0.5) + 1.7e9


def write_run(root, avoid: bool = True) -> None:
    """Eight vehicles at 4 x the octagon, 3 m up from t = 1 s; vehicle 2 drifts towards 1 and
    passes 0.5 m from it at t = 6 s; vehicle 8 stays on the ground next to vehicle 7."""
    root.mkdir(parents=True)
    (root / "design.json").write_text(json.dumps(octagon8().to_json()))
    (root / "run.json").write_text(json.dumps({"safety": {
        "avoid": avoid, "d_safe": 1.0, "vehicle_radius": 0.3, "min_scale": 1.0}}))
    (root / "gcs").mkdir()
    (root / "gcs" / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in [
        {"t": T[0], "kind": "phase", "previous": None, "phase": "takeoff"},
        {"t": T[2], "kind": "phase", "previous": "takeoff", "phase": "form"},
        {"t": T[-2], "kind": "phase", "previous": "form", "phase": "land"}]))
    (root / "gcs" / "status.csv").write_text(
        "t_rx,id,speed_clips,fence_clips,avoid_ticks\n1,1,0,0,12\n1,2,0,0,30\n")
    rows = ["time_unix,time_s,sysid,east,north,up,v_east,v_north,v_up"]
    P0 = 4.0 * np.array(OCTAGON, float)
    for t in T:
        for i in range(8):
            x, y = P0[i]
            if i == 1:  # towards agent 1 at (-4, 4), closest 0.5 m at t = 6 s
                s = abs(t - T[0] - 6.0) / 6.0
                x, y = -4.0 + 0.5 + 3.5 * s, 4.0
            up = 0.0 if t - T[0] < 1.0 or i == 7 else 3.0
            if i == 7:
                x, y = P0[6] + (0.2, 0.0)  # on the ground 0.2 m from vehicle 7: not counted
            rows.append(f"{t:.3f},{t - T[0]:.3f},{i + 1},{x:.3f},{y:.3f},{up},0,0,0")
    (root / "truth.csv").write_text("\n".join(rows) + "\n")


def test_separation_counts_airborne_pairs_only_and_names_the_pair(tmp_path):
    write_run(tmp_path / "run")
    data = load_run(tmp_path / "run")
    dist, pair = separation_series(data)
    assert np.isinf(dist[0]) and tuple(pair[0]) == (0, 0)  # nobody up yet
    k = int(np.argmin(dist))
    assert dist[k] == pytest.approx(0.5, abs=1e-3) and tuple(pair[k]) == (1, 2)
    assert data.times[k] - T[0] == pytest.approx(6.0)
    scales = scale_series(data)
    assert scales.shape == (len(T), 2) and scales[0, 0] > scales[0, 1] > 0


def test_the_report_shows_the_minimum_separation_and_writes_the_plots(tmp_path):
    write_run(tmp_path / "run")
    text = report(tmp_path / "run")
    assert "min separation: 0.500 m (agents 1 and 2 at 6.0 s)" in text
    assert "below d_safe 1 m; collision avoidance on, 42 filtered ticks" in text
    assert "principal scales (final):" in text and "degenerate below 1" in text
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["separation"]["pair"] == [1, 2] and s["separation"]["below_d_safe_s"] > 0
    for name in ("separation.png", "scales.png"):
        assert (tmp_path / "run" / "plots" / name).stat().st_size > 1000
    write_run(tmp_path / "off", avoid=False)
    assert "collision avoidance off" in report(tmp_path / "off")


def test_the_report_adds_the_emulators_separation_monitor_counts(tmp_path):
    write_run(tmp_path / "run")
    assert "separation monitor" not in report(tmp_path / "run")  # no separation.json: no line
    (tmp_path / "run" / "separation.json").write_text(json.dumps({
        "warn_distance": 1.0, "collision_distance": 0.6, "on_collision": "record",
        "min_distance": 0.5, "min_time": 6.0, "min_pair": [1, 2], "near_misses": 1,
        "collisions": 1, "open_encounters": 0, "current_min": 4.0, "crashed": []}))
    text = report(tmp_path / "run")
    assert ("separation monitor (emulator, every physics tick): 1 near misses (< 1 m), "
            "1 collisions (< 0.6 m)") in text
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["monitor"]["near_misses"] == 1 and s["monitor"]["crashed"] == []


def test_the_report_names_the_agents_collision_avoidance_held_still(tmp_path):
    from swarmctl.avoidance import HELD_NOTE

    write_run(tmp_path / "run")
    assert "held agent" not in report(tmp_path / "run")
    (tmp_path / "run" / "gcs" / "status.csv").write_text(
        "t_rx,id,speed_clips,fence_clips,note,avoid_ticks\n"
        f'1,1,0,0,"{HELD_NOTE} for 4 s (the formation wants it closer than d_safe)",12\n'
        '1,2,0,0,"collision avoidance changed the command",30\n'
        f'2,7,0,0,"x; {HELD_NOTE} for 3 s (the formation wants it closer than d_safe)",3\n'
        f'3,1,0,0,"{HELD_NOTE} for 5 s",12\n')
    text = report(tmp_path / "run")
    assert "collision avoidance held agent(s) [1, 7] still while the formation asked" in text
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["avoid_held"] == [1, 7]
