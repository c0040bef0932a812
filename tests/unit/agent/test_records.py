"""agent-<id>.csv: rows kept as numbers, written in batches, none lost at close."""

from __future__ import annotations

import csv
import math

from swarmctl.agent.records import CSV_FIXED, TickLog


def _row(k: int, ages) -> tuple:
    return (k * 0.05, k, (1.0, 2.0, 3.0), (0.1, -0.2, 0.0), 4, k % 2 == 1, False, True,
            0.0012, 0.0003, 0.0004, 0.0016, ages, k == 2, False, 1.5 if k == 2 else math.inf,
            k, 3 * k)


def _read(path):
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_rows_reach_the_file_at_flush_and_close_with_every_column(tmp_path) -> None:
    path = tmp_path / "agent-3.csv"
    log = TickLog(path, (5, 9))
    log.add(_row(1, [0.01, None]))  # neighbour 9 never heard: empty age
    assert _read(path) == []  # header only, until the batch is written
    log.flush()
    log.add(_row(2, [0.02, 0.03]))
    log.close()  # the pending row is not lost
    log.close()  # idempotent (closers may run twice on a crash path)
    rows = _read(path)
    assert list(rows[0]) == [*CSV_FIXED, "age_5", "age_9"]
    assert [r["tick"] for r in rows] == ["1", "2"]
    assert rows[0]["age_9"] == "" and float(rows[1]["age_9"]) == 0.03
    assert (rows[0]["hold"], rows[1]["hold"]) == ("1", "0")
    assert (rows[0]["speed_clip"], rows[0]["fence_clip"]) == ("0", "1")
    assert float(rows[1]["x"]) == 1.0 and float(rows[1]["vy_cmd"]) == -0.2
    assert float(rows[1]["sent"]) == 0.0016 and rows[1]["t"] == "0.100"
    assert (rows[0]["avoid"], rows[1]["avoid"], rows[1]["avoid_infeasible"]) == ("0", "1", "0")
    assert rows[0]["nearest"] == "" and float(rows[1]["nearest"]) == 1.5  # "": none sensed
    assert (rows[1]["near_pub"], rows[1]["near_rx"]) == ("2", "6")
