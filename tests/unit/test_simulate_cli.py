"""`swarmctl simulate` and `swarmctl figures` driven as a user would (in-process for speed, one
real subprocess to check that user errors print one line and no traceback)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from swarmctl.cli import main

ROOT = Path(__file__).resolve().parents[2]
PAPER8 = str(ROOT / "configs" / "paper8.yaml")


def _png(path: Path) -> None:
    assert path.exists(), path
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert imread(path).shape[0] > 300


def test_simulate_writes_csv_npz_png_and_a_summary(tmp_path, capsys):
    csv, npz, png = tmp_path / "t.csv", tmp_path / "t.npz", tmp_path / "f.png"
    base = [PAPER8, "--mode", "consensus", "--duration", "40", "--samples", "81", "--scale", "0.05"]
    assert (
        main(["simulate", *base, "--out", str(csv), "--plot", str(png), "--snapshots", "10"]) == 0
    )
    out = capsys.readouterr().out
    for needle in ("shape error", "steady velocity", "size growth", "expm", str(csv), str(png)):
        assert needle in out
    rows = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert csv.read_text().splitlines()[0] == "t,agent,x,y,vx,vy"
    assert rows.shape == (81 * 8, 6)
    assert set(rows[:, 1].astype(int)) == set(range(1, 9))
    _png(png)
    shape_png = tmp_path / "e.png"
    assert main(["simulate", *base, "--out", str(npz), "--shape-plot", str(shape_png)]) == 0
    _png(shape_png)
    with np.load(npz) as z:
        assert z["positions"].shape == (81, 8, 2) and z["times"][-1] == pytest.approx(40)
        assert z["edges"].min() == 1 and z["edges"].shape[1] == 2
        assert str(z["mode"]) == "consensus"
        # CSV and NPZ carry the same trajectory
        assert np.allclose(z["positions"].reshape(-1, 2), rows[:, 2:4], rtol=1e-6, atol=1e-6)


def test_reference_start_stays_on_s_and_moves_as_predicted(tmp_path, capsys):
    npz = tmp_path / "r.npz"
    argv = [
        "simulate",
        PAPER8,
        "--mode",
        "aff4",
        "--init",
        "reference",
        "--duration",
        "20",
        "--scale",
        "0.1",
        "--out",
        str(npz),
    ]
    assert main(argv) == 0
    out = capsys.readouterr().out
    shape_error = float(out.split("final shape error")[1].split()[0])
    velocity_error = float(out.split("relative error")[1].split()[0].rstrip(","))
    assert shape_error < 1e-9 and velocity_error < 1e-9
    with np.load(npz) as z:
        v = z["velocities"][-1]
    # shear: the agents on y* = 0 (4 and 8) stop; rows y* = +1 and -1 move oppositely
    speed = np.linalg.norm(v, axis=1)
    assert speed[[3, 7]].max() < 1e-9 * speed.max()
    assert np.allclose(v[0], -v[4]) and np.allclose(v[0], v[1])


def test_nonlinear_variants_from_the_cli(tmp_path, capsys):
    npz = tmp_path / "s.npz"
    argv = [
        "simulate",
        PAPER8,
        "--mode",
        "coverage",
        "--duration",
        "30",
        "--scale",
        "0.2",
        "--saturate",
        "0.5",
        "--init",
        "reference",
        "--out",
        str(npz),
    ]
    assert main(argv) == 0
    assert "rk4" in capsys.readouterr().out
    with np.load(npz) as z:
        assert np.linalg.norm(z["velocities"], axis=2).max() <= 0.5 * (1 + 1e-6)
    assert (
        main(
            [
                "simulate",
                PAPER8,
                "--mode",
                "consensus",
                "--duration",
                "5",
                "--period",
                "0.05",
                "--delay",
                "0.1",
                "--lag",
                "0.2",
            ]
        )
        == 0
    )
    assert "rk4" in capsys.readouterr().out
    # a control period above the largest stable one is flagged
    assert main(
        [
            "simulate",
            PAPER8,
            "--mode",
            "consensus",
            "--duration",
            "5",
            "--samples",
            "11",
            "--period",
            "50",
        ]
    ) in (0, 2)
    assert "exceeds" in capsys.readouterr().out


def test_init_from_csv_and_npy_files(tmp_path, capsys):
    P = np.arange(16, dtype=float).reshape(8, 2) * 0.5
    (tmp_path / "p.csv").write_text("# x, y\n" + "\n".join(f"{x},{y}" for x, y in P))
    np.save(tmp_path / "p.npy", P)
    for name in ("p.csv", "p.npy"):
        npz = tmp_path / f"{name}.npz"
        assert (
            main(
                [
                    "simulate",
                    PAPER8,
                    "--mode",
                    "escort",
                    "--duration",
                    "1",
                    "--init",
                    str(tmp_path / name),
                    "--out",
                    str(npz),
                ]
            )
            == 0
        )
        with np.load(npz) as z:
            assert np.allclose(z["positions"][0], P)
    capsys.readouterr()


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--mode", "nosuchmode"], "no mode 'nosuchmode'"),
        (["--mode", "consensus", "--init", "missing.csv"], "no such file"),
        (["--mode", "consensus", "--init", "BAD3"], "shape (3, 2)"),
        (["--mode", "consensus", "--init", "GARBAGE"], "cannot read"),
        (["--mode", "consensus", "--out", "x.txt"], "use .csv or .npz"),
        (["--mode", "consensus", "--duration", "-3"], "duration"),
        (["--mode", "consensus", "--period", "-1"], "period"),
        (["--mode", "consensus", "--h", "0"], "--h"),
        (["--mode", "consensus", "--dt", "0"], "dt"),
        (["--mode", "consensus", "--spread", "-1"], "--spread"),
    ],
)
def test_bad_input_is_one_specific_message(tmp_path, capsys, monkeypatch, extra, needle):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "BAD3").write_text("1,2\n3,4\n5,6\n")
    (tmp_path / "GARBAGE").write_text("a,b\nc,d\n")
    assert main(["simulate", PAPER8, *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("swarmctl simulate: error:") and needle in err


def test_user_error_in_a_real_process_has_no_traceback(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "swarmctl", "simulate", PAPER8, "--mode", "nosuchmode"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "no mode 'nosuchmode'" in proc.stderr


def test_figures_command_writes_every_png(tmp_path, capsys):
    assert (
        main(["figures", "--out", str(tmp_path), "--time-factor", "0.05", "--samples", "60"]) == 0
    )
    out = capsys.readouterr().out
    for key in ("aff1", "aff2", "aff3", "aff4", "aff3d"):
        assert f"{key}: {tmp_path / key}.png" in out
        _png(tmp_path / f"{key}.png")
    lines = {line.split(":")[0]: line for line in out.splitlines()}
    # the captions' claims: escort - agent 2 stops; shear - agents 4 and 8 stop; coverage grows
    assert "slowest agent 2 " in lines["aff3"]
    assert "slowest agent 4 " in lines["aff4"] or "slowest agent 8 " in lines["aff4"]
    assert float(lines["aff2"].split("size x")[1].split(",")[0]) > 5
    assert float(lines["aff1"].split("size x")[1].split(",")[0]) < 0.5
    _png(tmp_path / "aff3d.png")
    assert "shape error" in lines["aff3d"]
    assert main(["figures", "--out", str(tmp_path), "--only", "aff9"]) == 2
    assert "no such figure" in capsys.readouterr().err


def test_bench_simulate_prints_its_numbers(capsys):
    assert main(["bench", "simulate", "--sizes", "8", "20", "--duration", "5"]) == 0
    out = capsys.readouterr().out
    for method in ("expm", "zoh", "rk4 sat"):
        assert method in out
    rows = [line.split() for line in out.splitlines() if line.strip().endswith("x")]
    assert len(rows) == 6 and all(float(r[-1].rstrip("x")) > 0 for r in rows)


def test_generic_bench_loop_is_a_true_affine_formation():
    from swarmctl.bench.simulate import generic_loop
    from swarmctl.commands.simulate import off_shape

    ref, edges, A = generic_loop(60, seed=3, kappa=0.0)
    L = -A.toarray()
    Pbar = np.hstack([ref, np.ones((60, 1))])
    assert np.abs(L @ Pbar).max() < 1e-10  # equilibrium: L [p* 1] = 0
    assert np.allclose(L, L.T) and np.linalg.eigvalsh(L).min() > -1e-10  # PSD stress
    assert off_shape(L * -1.0, ref)[0] < 0  # kernel exactly S: off-shape strictly stable
    assert all(L[i, j] != 0 for i, j in edges[:50])
