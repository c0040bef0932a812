"""Launcher supervision with dummy children: crashes are reported, stop_all leaves no orphan."""

from __future__ import annotations

import os
import sys
import time

import psutil

from swarmctl.supervise import Supervisor

PY = sys.executable


def _gone(pid: int) -> bool:
    try:
        p = psutil.Process(pid)
        return p.status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def test_crash_is_reported_once_with_its_code(tmp_path):
    sup = Supervisor(tmp_path)
    sup.start("ok", [PY, "-c", "import time; time.sleep(30)"])
    sup.start("bad", [PY, "-c", "import sys; print('boom'); sys.exit(3)"])
    deadline = time.monotonic() + 20
    exits = []
    while not exits and time.monotonic() < deadline:
        exits = sup.poll()
        time.sleep(0.05)
    assert [(e.name, e.code, e.expected) for e in exits] == [("bad", 3, False)]
    assert "exit code 3" in exits[0].describe()
    assert sup.poll() == []  # reported once
    assert sup.running() == ["ok"]
    assert "boom" in (tmp_path / "bad.log").read_text()
    final = sup.stop_all(timeout=5)
    assert [(e.name, e.expected) for e in final] == [("ok", True)]


def test_stop_all_kills_groups_including_grandchildren_and_stubborn_ones(tmp_path):
    sup = Supervisor(tmp_path)
    # A child that spawns a grandchild and ignores SIGTERM: only SIGKILL of the group stops both.
    code = (
        "import signal, subprocess, sys, time\n"
        "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
        f"g = subprocess.Popen([{PY!r}, '-c', 'import time; time.sleep(60)'])\n"
        "print(g.pid, flush=True)\n"
        "time.sleep(60)\n"
    )
    child = sup.start("stubborn", [PY, "-c", code])
    polite = sup.start("polite", [PY, "-c", "import time; time.sleep(60)"])
    log = tmp_path / "stubborn.log"
    deadline = time.monotonic() + 20
    while not log.read_text().strip() and time.monotonic() < deadline:
        time.sleep(0.05)
    grandchild = int(log.read_text().split()[0])
    assert os.getpgid(grandchild) == child.popen.pid  # same group as its parent
    exits = sup.stop_all(timeout=1.0, order=[["polite"]])
    assert {e.name for e in exits} == {"stubborn", "polite"}
    assert all(e.expected for e in exits)
    assert polite.popen.returncode == -15
    assert child.popen.returncode == -9
    deadline = time.monotonic() + 10
    while not _gone(grandchild) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _gone(grandchild)
    assert sup.running() == []


def test_child_env_and_duplicate_names(tmp_path):
    sup = Supervisor(tmp_path)
    sup.start("env", [PY, "-c", "import os; print(os.environ['SWARM_TEST_X'])"],
              env={"SWARM_TEST_X": "42"})
    assert sup.wait(["env"], 20) == []
    assert (tmp_path / "env.log").read_text().strip() == "42"
    try:
        sup.start("env", [PY, "-c", "pass"])
    except ValueError as exc:
        assert "already exists" in str(exc)
    else:
        raise AssertionError("duplicate child name accepted")
    sup.stop_all()
