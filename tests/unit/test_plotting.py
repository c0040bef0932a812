"""Paper-style plots: real PNGs with the expected content, and clear errors on bad input."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.image import imread

from swarmctl.plotting import PlotError, plot_series, plot_trajectories

EDGES = [(0, 1), (1, 2), (2, 3), (3, 0), (0, 2)]


def _spiral(m: int = 2, n: int = 4, T: int = 50) -> tuple[np.ndarray, np.ndarray]:
    times = np.linspace(0, 10, T)
    angle = np.linspace(0, 2 * np.pi, n, endpoint=False)
    base = np.stack([np.cos(angle), np.sin(angle)] + [angle / 5] * (m - 2), axis=1)
    decay = np.exp(-0.1 * times)[:, None, None]
    return times, base[None] * decay * 3 + times[:, None, None] * 0.1


def _png(path) -> np.ndarray:
    assert path.exists() and path.stat().st_size > 5_000
    with open(path, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    return imread(path)


def test_2d_formation_plot_draws_markers_and_colours(tmp_path):
    times, traj = _spiral()
    out = plot_trajectories(
        tmp_path / "sub" / "f.png", EDGES, traj, times, snapshots=[5.0], highlight=[3]
    )
    img = _png(out)
    rgb = img[..., :3]
    # coloured content (trajectories/markers), not just black axes on white
    saturated = (rgb.max(axis=2) - rgb.min(axis=2)) > 0.3
    assert saturated.mean() > 0.002
    # the highlighted agent is pure red (tab10's own red is (0.84, 0.15, 0.16): not counted)
    red = (rgb[..., 0] > 0.95) & (rgb[..., 1] < 0.1) & (rgb[..., 2] < 0.1)
    assert red.sum() > 50


def test_highlight_changes_the_picture(tmp_path):
    times, traj = _spiral()
    a = _png(plot_trajectories(tmp_path / "a.png", EDGES, traj, times))
    b = _png(plot_trajectories(tmp_path / "b.png", EDGES, traj, times, highlight=[0, 1]))
    assert a.shape == b.shape and not np.array_equal(a, b)


def test_3d_formation_plot(tmp_path):
    times, traj = _spiral(m=3, n=5)
    _png(plot_trajectories(tmp_path / "f3.png", [(0, 1), (1, 4)], traj, times, snapshots=[2]))


def test_large_swarm_plot_without_labels(tmp_path):
    rng = np.random.default_rng(0)
    traj = rng.normal(size=(3, 200, 2)).cumsum(axis=0)
    _png(
        plot_trajectories(
            tmp_path / "big.png", [(i, i + 1) for i in range(199)], traj, np.array([0.0, 1.0, 2.0])
        )
    )


def test_series_with_log_axis_and_bands(tmp_path):
    t = np.linspace(0, 10, 100)
    out = plot_series(
        tmp_path / "s.png",
        t,
        {"shape error": np.exp(-t), "speeds": np.c_[t, 2 * t]},
        "value",
        log=True,
        bands=[(0, 4, "hold"), (4, 10, "consensus")],
        title="series",
    )
    _png(out)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda p: plot_trajectories(p, EDGES, np.zeros((5, 4, 2)), np.arange(4)), "one time"),
        (lambda p: plot_trajectories(p, [(0, 9)], np.zeros((2, 4, 2)), np.arange(2)), "1..4"),
        (lambda p: plot_trajectories(p, EDGES, np.zeros((2, 4, 2)), np.arange(2), [7]), "outside"),
        (lambda p: plot_trajectories(p, [], np.zeros((2, 4, 4)), np.arange(2)), "2D or 3D"),
        (lambda p: plot_series(p, np.arange(3), {}, "y"), "no series"),
        (lambda p: plot_series(p, np.arange(3), {"a": np.arange(4)}, "y"), "'a' has 4"),
    ],
)
def test_bad_input_is_a_plot_error(tmp_path, call, match):
    with pytest.raises(PlotError, match=match):
        call(tmp_path / "x.png")


def test_unwritable_path_is_a_plot_error(tmp_path):
    (tmp_path / "file").write_text("x")
    times, traj = _spiral()
    with pytest.raises(PlotError, match="cannot write"):
        plot_trajectories(tmp_path / "file" / "f.png", EDGES, traj, times)
