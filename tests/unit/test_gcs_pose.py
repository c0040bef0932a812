"""The ground station's affine image (principal scales, degenerate, image.csv) and its `pose`
mode (closed loop, refusals with the reason, phase end within tolerance), without a bus."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from swarmctl.bus.codec import Command, RequestKind
from swarmctl.config.swarm import parse_mission, parse_swarm
from swarmctl.formation.pose import rotation
from swarmctl.gcs import GcsOptions, GroundStation
from swarmctl.runrecord import RunLayout, read_csv, read_events
from tests.unit.formation.gen import OCTAGON, octagon8
from tests.unit.test_gcs_station import _feed, ask

REF = np.array(OCTAGON, float)
CENTRED = REF - REF.mean(axis=0)


def station(tmp_path, phases=None) -> GroundStation:
    (tmp_path / "f.yaml").write_text("name: f\n")
    cfg = parse_swarm({"name": "t", "formation": "f.yaml", "scale": 4.0, "control": {"h": 2.0},
                       "vehicles": {"speed_limit": 3.0}}, str(tmp_path / "s.yaml"))
    phases = phases or [{"action": "takeoff"}, {"mode": "form", "until": {"elapsed": 100}},
                        {"action": "land"}]
    g = GroundStation(cfg, octagon8(), parse_mission({"phases": phases}, "m.yaml"),
                      GcsOptions(run_dir=tmp_path / "run"))
    g.apply(g.runner.start(time.time()))
    return g


def feed_image(g: GroundStation, A, b) -> None:
    P = CENTRED @ np.asarray(A, float).T + np.asarray(b, float)
    for i in range(1, 9):
        _feed(g, i, pos=(P[i - 1, 0], P[i - 1, 1], 3.0))


@pytest.fixture
def gcs(tmp_path):
    g = station(tmp_path)
    yield g
    g.recorder.close()


def test_the_fitted_image_is_observed_recorded_and_summarised(gcs):
    A = np.array([[4.0, 1.0], [0.0, 2.0]])
    feed_image(gcs, A, (10.0, -3.0))
    gcs.tick()
    s = gcs.summary()
    assert s["scales"] == pytest.approx(list(np.linalg.svd(A, compute_uv=False)), rel=1e-6)
    assert s["degenerate"] is False and gcs.last_obs.scales == pytest.approx(s["scales"])
    gcs.recorder.close()
    rows = read_csv(RunLayout(gcs.options.run_dir).image)
    assert rows["A12"][-1] == pytest.approx(1.0, rel=1e-4)
    assert rows["b1"][-1] == pytest.approx(10.0) and rows["degenerate"][-1] == 0


def test_a_flat_image_is_reported_degenerate_once(gcs):
    feed_image(gcs, [[4.0, 0.0], [0.0, 0.01]], (0.0, 0.0))  # all but on one line
    gcs.tick()
    gcs.tick()
    assert gcs.summary()["degenerate"] is True  # threshold: scale / 4 = 1 m per p* unit
    [ev] = read_events(gcs.options.run_dir, "degenerate")
    assert ev["scales"][-1] == pytest.approx(0.01, rel=1e-3) and ev["threshold"] == 1.0
    feed_image(gcs, [[4.0, 0.0], [0.0, 3.0]], (0.0, 0.0))
    gcs.tick()
    assert read_events(gcs.options.run_dir, "full-dimensional")


def test_pose_publishes_stable_fields_towards_the_target_and_reports_its_deviation(gcs):
    feed_image(gcs, 4.0 * np.eye(2), (0.0, 0.0))
    gcs.tick()
    r = ask(gcs, RequestKind.MODE, "pose", x=6.0, y=2.0, heading=30.0, scale=5.0)
    assert r.ok, r.message
    assert r.mode.name == "pose" and r.mode.command == Command.FLY
    first = gcs.mode.seq
    T, t = np.array(r.mode.T), np.array(r.mode.t)
    assert T[1, 0] > 0 > T[0, 1] and T[0, 0] > 0  # turning counter-clockwise and growing
    assert (4.0 * t) @ [6.0, 2.0] > 0  # the centre moves towards (6, 2)
    assert gcs.book.field_problem(gcs.mode_field, gcs.period) is None
    [ev] = read_events(gcs.options.run_dir, "pose")
    assert np.allclose(ev["target_b"], [6.0, 2.0])
    assert gcs.summary()["pose"]["centre_m"] == pytest.approx(math.hypot(6.0, 2.0))
    gcs.pose_next = 0.0  # the next pose period
    gcs.tick()
    assert gcs.mode.seq == first + 1 and gcs.mode.name == "pose"  # a new field, new seq
    # at the target: within tolerance, the field is (nearly) zero
    feed_image(gcs, 5.0 * rotation(2, math.radians(30.0)), (6.0, 2.0))
    gcs.pose_next = 0.0
    gcs.tick()
    assert gcs.pose_done and gcs.summary()["pose"]["done"]
    assert np.abs(gcs.mode_field.T).max() < 1e-6 and np.abs(gcs.mode_field.t).max() < 1e-6


def test_pose_refuses_a_mirrored_image_and_a_flat_one_with_the_reason(gcs):
    feed_image(gcs, np.diag([-4.0, 4.0]), (0.0, 0.0))  # the reference mirrored
    gcs.tick()
    before = gcs.mode
    r = ask(gcs, RequestKind.MODE, "pose", heading=10.0)
    assert not r.ok and "reflection" in r.message and gcs.mode == before
    feed_image(gcs, np.diag([4.0, 0.05]), (0.0, 0.0))
    gcs.tick()
    r = ask(gcs, RequestKind.MODE, "pose", heading=10.0)
    assert not r.ok and "degenerate" in r.message
    r = ask(gcs, RequestKind.MODE, "pose", colour=3.0)
    assert not r.ok and "colour" in r.message
    refused = read_events(gcs.options.run_dir, "refused")
    assert [e["name"] for e in refused] == ["pose"] * 3


def test_a_pose_phase_ends_within_tolerance(tmp_path):
    g = station(tmp_path, [{"action": "takeoff"},
                           {"name": "move", "mode": "pose",
                            "params": {"x": 3.0, "y": 0.0, "scale": 4.0, "tol_centre": 0.1}},
                           {"action": "hold", "until": {"elapsed": 5}}, {"action": "land"}])
    try:
        assert g.mission.phases[1].timeout == 60.0  # a pose phase is always bounded
        feed_image(g, 4.0 * np.eye(2), (0.0, 0.0))
        g.tick()  # take-off over: all airborne
        assert g.runner.phase.name == "move" and g.mode.name == "pose"
        g.tick()
        assert g.runner.phase.name == "move"  # 3 m from the target centre
        feed_image(g, 4.0 * np.eye(2), (2.95, 0.0))
        g.pose_next = 0.0
        g.tick()  # this field is within tolerance ...
        g.tick()  # ... and the mission sees it
        assert g.runner.phase.name == "hold"
        [tr] = [e for e in read_events(g.options.run_dir, "phase") if e["phase"] == "hold"]
        assert "pose reached" in tr["reason"]
    finally:
        g.recorder.close()
