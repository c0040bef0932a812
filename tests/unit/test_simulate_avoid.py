"""`swarmctl simulate --avoid`: the agents' safety filter in the offline loop, as a user runs it."""

from __future__ import annotations

import re
from pathlib import Path

from swarmctl.cli import main

CAGE = str(Path(__file__).resolve().parents[2] / "configs" / "cage3d.yaml")
BASE = [CAGE, "--mode", "pitch", "--duration", "30", "--saturate", "3", "--period", "0.05",
        "--init", "scattered", "--seed", "1", "--dt", "0.05"]


def _min_separation(out: str) -> float:
    return float(re.search(r"separation: min ([0-9.e+-]+) m", out).group(1))


def test_avoid_keeps_the_pairs_apart_that_the_plain_loop_crashes(capsys) -> None:
    assert main(["simulate", *BASE]) == 0
    plain = capsys.readouterr().out
    assert _min_separation(plain) < 0.5 and "0 collisions" not in plain
    assert main(["simulate", *BASE, "--avoid", "1.0"]) == 0
    out = capsys.readouterr().out
    assert _min_separation(out) >= 1.0 - 1e-6
    assert "0 near misses" in out and "0 collisions" in out
    assert re.search(r"avoidance \(d_safe 1 m, gamma 4\): intervened in [0-9.]+ %", out)


def test_avoid_needs_a_speed_limit_and_a_sampled_gain(capsys) -> None:
    no_speed = [a for a in BASE if a not in ("--saturate", "3")]
    assert main(["simulate", *no_speed, "--avoid", "1.0"]) != 0
    assert "--avoid needs --saturate" in capsys.readouterr().err
    assert main(["simulate", *BASE, "--avoid", "1.0", "--gamma", "40"]) != 0
    err = capsys.readouterr().err
    assert "gamma dt" in err and "Traceback" not in err
