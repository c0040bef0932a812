"""Launcher supervision with dummy children: crashes are reported, stop_all leaves no orphan."""

from __future__ import annotations

import os
import sys
import time

import psutil
import pytest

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


def test_waves_keep_at_most_size_starting_and_refill_as_each_one_is_ready():
    from swarmctl.supervise import Waves

    w = Waves(range(1, 12), size=4, patience=5.0)
    assert w.due(0.0, set()) == [1, 2, 3, 4]
    assert w.due(0.5, set()) == []  # the window is full: nothing more starts
    assert w.due(1.0, {1, 2, 3}) == [5, 6, 7]  # 4 not up yet: it holds one place only
    assert sorted(w.starting) == [4, 5, 6, 7] and w.started_at == 1.0
    assert w.due(1.1, {1, 2, 3}) == []
    # an item not ready within `patience` of its own start is waited out (and reported)
    assert w.due(5.5, {1, 2, 3, 5, 6}) == [8, 9, 10]
    assert w.waited_out == [4] and not w.done and w.handed_out == 10
    assert w.due(5.9, {1, 2, 3, 5, 6}) == []  # 7 (started at 1.0) still has its patience
    assert w.due(5.9, {1, 2, 3, 5, 6, 8}) == [11]
    assert w.done and w.handed_out == 11 and w.due(99.0, set(range(1, 12))) == []
    assert w.waited_out == [4]  # items handed out all, 7 ... 11 are not waited for any more
    started: list[int] = []
    w2 = Waves([3, 1, 2], size=1)
    for t in range(5):  # every item is handed out exactly once, in order, one at a time
        due = w2.due(float(t), set(started))
        assert len(due) <= 1
        started += due
    assert started == [3, 1, 2]
    with pytest.raises(ValueError, match="wave size must be >= 1"):
        Waves([1], size=0)


def test_renice_lowers_every_thread_and_the_autogroup_of_a_child(tmp_path):
    import subprocess

    from swarmctl.threads import renice

    code = "import threading, time; threading.Thread(target=time.sleep, args=(20,)).start(); " \
           "time.sleep(20)"
    p = subprocess.Popen([PY, "-c", code], start_new_session=True)
    try:
        time.sleep(0.5)
        renice(p.pid, 7, group=True)
        tids = [int(t) for t in os.listdir(f"/proc/{p.pid}/task")]
        assert len(tids) == 2
        assert all(os.getpriority(os.PRIO_PROCESS, t) == 7 for t in tids)
        group = f"/proc/{p.pid}/autogroup"
        if os.path.exists(group):  # kernels with autogroup scheduling
            assert open(group).read().split()[-1] == "7"
        renice(p.pid, 3, group=True)  # never raises a priority back
        assert os.getpriority(os.PRIO_PROCESS, p.pid) == 7
    finally:
        p.kill()
        p.wait()


def test_supervisor_start_with_nice(tmp_path):
    sup = Supervisor(tmp_path)
    c = sup.start("low", [PY, "-c", "import time; time.sleep(20)"], nice=5)
    try:
        assert os.getpriority(os.PRIO_PROCESS, c.popen.pid) == 5
    finally:
        sup.stop_all(timeout=2)


def test_realtime_puts_every_thread_of_a_child_under_round_robin():
    import subprocess

    from swarmctl.threads import realtime, realtime_refusal

    code = "import threading, time; threading.Thread(target=time.sleep, args=(20,)).start(); " \
           "time.sleep(20)"
    p = subprocess.Popen([PY, "-c", code], start_new_session=True)
    try:
        time.sleep(0.5)
        refusal = realtime_refusal()
        said = realtime(p.pid, 1)
        tids = [int(t) for t in os.listdir(f"/proc/{p.pid}/task")]
        if refusal is not None:  # an unprivileged host: said so, nothing changed, no exception
            assert said.startswith("real-time not set (")
            assert all(os.sched_getscheduler(t) == os.SCHED_OTHER for t in tids)
            return
        assert said == f"SCHED_RR priority 1 ({len(tids)} thread(s))" and len(tids) == 2
        assert all(os.sched_getscheduler(t) == os.SCHED_RR for t in tids)
        assert all(os.sched_getparam(t).sched_priority == 1 for t in tids)
        assert realtime(p.pid, 0) == "ordinary scheduling (2 thread(s))"  # the way back
        assert all(os.sched_getscheduler(t) == os.SCHED_OTHER for t in tids)
    finally:
        p.kill()
        p.wait()
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the probe put this thread back
    assert realtime(p.pid, 1).startswith("SCHED_RR priority 1 (0 thread")  # gone: no raise


def test_launcher_output_survives_a_hung_up_terminal(tmp_path):
    """A closed terminal fails every write (EIO): the launcher's lines (and anything printed at
    its exit) go on to <run>/logs/launcher.log instead of stopping it before it lands."""
    import subprocess

    script = (
        "import sys, time, types\n"
        "from pathlib import Path\n"
        "from swarmctl.launch import Launch\n"
        f"logs = Path({str(tmp_path)!r})\n"
        "plan = types.SimpleNamespace(layout=types.SimpleNamespace(logs=logs))\n"
        "time.sleep(1.0)\n"
        "Launch(plan).say('landing the swarm')\n"
        "print('after')\n")
    master, slave = os.openpty()
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=slave, stderr=slave)
    os.close(slave)
    os.close(master)  # the terminal hangs up before the first line
    assert proc.wait(timeout=30) == 0
    text = (tmp_path / "launcher.log").read_text()
    assert "terminal hung up" in text and "landing the swarm" in text and "after" in text
