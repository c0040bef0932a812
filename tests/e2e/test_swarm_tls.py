"""End-to-end: the bus over mutual TLS on loopback, as across hosts (`security: {tls: true}`):
`swarmctl run` creates the run's CA and a certificate per identity, every endpoint is a `tls/`
one (the router's, the agents' mesh ports), and each process proves both its password and its
certificate. A short `--mode form` run takes off, converges and lands; while it flies, the
operator's session (the run's files) reaches the GCS, and a client holding the operator's
password but a certificate from another CA is refused at once.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import time

import psutil
import pytest

from swarmctl.bus import tls
from swarmctl.bus.codec import Request, RequestKind, decode_reply, encode
from swarmctl.bus.config import BusConfig
from swarmctl.bus.errors import BusError
from swarmctl.bus.keys import SwarmKeys
from swarmctl.bus.security import SessionSecurity
from swarmctl.bus.session import connect, open_bus
from swarmctl.runrecord import RunLayout, vehicles_left_flying
from tests.e2e.test_swarm_flight import _write_inputs, identity, launch_args, wait_phase

pytestmark = pytest.mark.e2e


def _foreign_operator(run_dir, d) -> SessionSecurity:
    """The operator's password, trusting the run's CA (so this side accepts the router's
    certificate: the refusal is the router's), presenting a certificate (CN operator) from
    another CA."""
    other = d / "other-ca"
    tls.create_ca(other)
    tls.issue(other, "operator", ("127.0.0.1", "localhost"))
    own = identity(run_dir, "operator")
    files = tls.TlsFiles("operator", run_dir / "security" / "tls" / "ca.pem",
                         other / "operator.pem", other / "operator.key")
    return dataclasses.replace(own, tls=files)


@pytest.fixture(scope="module")
def tls_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("tls")
    cfg = _write_inputs(d, "security: {tls: true}\n")
    cfg.write_text(cfg.read_text().replace("mission: mission.yaml\n", ""))
    run_dir = d / "run"
    log = open(d / "launcher.log", "w")
    proc = subprocess.Popen(launch_args(cfg, run_dir) + ["--mode", "form", "--duration", "10"],
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    out: dict = {"run_dir": run_dir}
    try:
        wait_phase(run_dir, "form", 150)
        info = json.loads(RunLayout(run_dir).run_json.read_text())
        client = BusConfig(mode="client", connect=(info["hub"],), connect_timeout=5.0)
        keys = SwarmKeys(info["swarm"])
        with open_bus(client, security=identity(run_dir, "operator")) as bus:
            out["ping"] = [decode_reply(p) for p in bus.query(
                keys.gcs_request, encode(Request(1, time.time(), RequestKind.PING)),
                timeout=5.0)]
        t0 = time.monotonic()
        try:
            connect(client, what="a client of another CA",
                    security=_foreign_operator(run_dir, d)).close()
            out["foreign"] = (time.monotonic() - t0, "")
        except BusError as exc:
            out["foreign"] = (time.monotonic() - t0, str(exc))
        out["code"] = proc.wait(timeout=180)
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=60)
        log.close()
    out["info"] = json.loads(RunLayout(run_dir).run_json.read_text())
    out["log"] = (d / "launcher.log").read_text()
    yield out


def test_the_swarm_flies_and_lands_over_tls(tls_run):
    info = tls_run["info"]
    assert tls_run["code"] == 0, tls_run["log"][-3000:]
    assert info["outcome"] == "completed" and not info["crashes"], info
    assert info["hub"].startswith("tls/127.0.0.1:")
    assert info["security"]["tls"] is True and info["security"]["vehicle_signing"] is True
    assert vehicles_left_flying(tls_run["run_dir"]) == {}
    for pid in info["pids"].values():
        assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == \
            psutil.STATUS_ZOMBIE


def test_every_endpoint_is_tls_and_every_identity_has_its_certificate(tls_run):
    run_dir = tls_run["run_dir"]
    lay = RunLayout(run_dir)
    router = json.loads(lay.router_ready.read_text())
    assert all(ep.startswith("tls/") for ep in router["listen"])
    for i in range(1, 9):
        bus = json.loads(lay.agent_settings(i).read_text())["bus"]
        assert bus["listen"] and all(ep.startswith("tls/") for ep in bus["listen"] +
                                     bus["connect"]), bus
        tls.load_tls(run_dir / "security" / "tls", f"agent-{i}")  # its own, from the run's CA


def test_the_operator_reaches_the_gcs_over_tls(tls_run):
    [reply] = tls_run["ping"]
    assert reply.ok


def test_a_certificate_from_another_ca_is_refused(tls_run):
    elapsed, msg = tls_run["foreign"]
    assert msg, "a client with another CA's certificate was let in"
    assert elapsed < 10.0, elapsed
    assert "'operator'" in msg and "refused the handshake" in msg and "another CA" in msg, msg
