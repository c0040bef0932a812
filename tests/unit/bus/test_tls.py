"""Mutual TLS on loopback (tls/127.0.0.1): a swarm CA, per-identity certificates, ACL by
certificate name; refusals of another CA's and of expired certificates, with clear messages."""

from __future__ import annotations

import datetime as dt
import os
import shutil
import time

import pytest

from swarmctl.bus import tls
from swarmctl.bus.errors import SecurityError
from swarmctl.bus.policy import Policy, Topology, zenoh_acl
from swarmctl.bus.security import SessionSecurity
from swarmctl.cli import main
from tests.helpers import free_tcp_port
from tests.unit.bus.secure_sessions import Inbox, deliver, open_as, replies

pytestmark = pytest.mark.timeout(120)
ROOT = "swarm/tls"
POLICY = Policy.for_swarm("tls", [3, 5], {3: [5], 5: [3]})
MESH = Topology.neighbour_mesh(POLICY)


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    base = tmp_path_factory.mktemp("tls")
    d, other = base / "swarm", base / "other"
    tls.create_ca(d)
    for ident in ("gcs", "operator", "agent-3", "agent-5"):
        tls.issue(d, ident, ("127.0.0.1", "localhost"))
    tls.issue(d, "agent-7", ("127.0.0.1",), days=1,
              not_before=dt.datetime.now(dt.UTC) - dt.timedelta(days=3))  # expired
    tls.create_ca(other)
    tls.issue(other, "operator", ("127.0.0.1",))
    return {"dir": d, "other": other}


def _sec(certs, ident: str) -> SessionSecurity:
    return SessionSecurity.load(ident, tls_dir=certs["dir"],
                                acl=zenoh_acl(POLICY, MESH, ident, subjects="tls"))


@pytest.fixture(scope="module")
def hub(certs):
    ep = f"tls/127.0.0.1:{free_tcp_port()}"
    gcs = open_as("router", _sec(certs, "gcs"), listen=[ep])
    q = gcs.declare_queryable(f"{ROOT}/gcs/request",
                              lambda query: query.reply(f"{ROOT}/gcs/request", b"ok"))
    yield {"ep": ep, "gcs": gcs}
    q.undeclare()
    gcs.close()


def test_a_certificate_of_the_swarm_ca_connects(certs, hub) -> None:
    op = open_as("client", _sec(certs, "operator"), connect=[hub["ep"]])
    try:
        assert replies(op, f"{ROOT}/gcs/request") == [b"ok"]
    finally:
        op.close()


def test_a_certificate_of_another_ca_is_refused_with_a_clear_message(certs, hub) -> None:
    with pytest.raises(SecurityError, match=r"operator.pem is not signed by the CA .*ca.pem"):
        SessionSecurity.load("operator", tls_dir=certs["other"], ca=certs["dir"] / "ca.pem")
    foreign = SessionSecurity("operator", tls=tls.TlsFiles(
        "operator", certs["dir"] / "ca.pem", certs["other"] / "operator.pem",
        certs["other"] / "operator.key"))  # skipping the check: the router refuses it
    t0 = time.monotonic()
    with pytest.raises(SecurityError, match=r"refused the handshake.*certificate .*operator.pem "
                                            r"\(CN 'operator'\) is not trusted there"):
        open_as("client", foreign, connect=[hub["ep"]])
    assert time.monotonic() - t0 < 3.0


def test_an_expired_certificate_is_refused_with_a_clear_message(certs, hub) -> None:
    with pytest.raises(SecurityError, match=r"agent-7.pem expired on .* UTC; fix: swarmctl certs "
                                            r"issue .* agent-7"):
        SessionSecurity.load("agent-7", tls_dir=certs["dir"])
    expired = SessionSecurity("agent-7", tls=tls.TlsFiles(
        "agent-7", certs["dir"] / "ca.pem", certs["dir"] / "agent-7.pem",
        certs["dir"] / "agent-7.key"))
    t0 = time.monotonic()
    with pytest.raises(SecurityError, match="has expired"):
        open_as("client", expired, connect=[hub["ep"]])
    assert time.monotonic() - t0 < 3.0


def test_the_acl_by_certificate_name_stops_an_agent_commanding(certs, hub) -> None:
    inbox = Inbox(hub["gcs"], f"{ROOT}/**")
    a3 = open_as("client", _sec(certs, "agent-3"), connect=[hub["ep"]])
    try:
        assert deliver(a3, f"{ROOT}/agent/3/state", b"own", inbox)
        a3.put(f"{ROOT}/mode", b"evil-mode")
        a3.put(f"{ROOT}/agent/5/state", b"fake-5")
        a3.put(f"{ROOT}/agent/3/state", b"canary")
        assert inbox.wait_for(b"canary")
        assert not {b"evil-mode", b"fake-5"} & inbox.payloads()
        assert replies(a3, f"{ROOT}/gcs/request") == []
    finally:
        a3.close()
        inbox.close()


def test_tls_mesh_both_ends_check_each_other_by_name(certs, hub) -> None:
    """Unlike user/password, TLS proves the acceptor to the opener too: agent 5 (the opener)
    checks agent 3 by its certificate, agent 3 checks agent 5 by its certificate."""
    ep3 = f"tls/127.0.0.1:{free_tcp_port()}"
    a3 = open_as("peer", _sec(certs, "agent-3"), listen=[ep3], connect=[hub["ep"]])
    a5 = open_as("peer", _sec(certs, "agent-5"), listen=["tls/127.0.0.1:0"],
                 connect=[hub["ep"], ep3])
    at3 = Inbox(a3, f"{ROOT}/mode", f"{ROOT}/agent/5/state")
    at5 = Inbox(a5, f"{ROOT}/mode", f"{ROOT}/agent/3/state")
    try:
        deadline = time.monotonic() + 10
        while not list(a5.info.peers_zid()) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert list(a5.info.peers_zid()), "agent 5 did not link to agent 3 over TLS"
        assert deliver(a5, f"{ROOT}/agent/5/state", b"5-own", at3)
        assert deliver(a3, f"{ROOT}/agent/3/state", b"3-own", at5)
        a5.put(f"{ROOT}/mode", b"5-mode")
        a3.put(f"{ROOT}/mode", b"3-mode")
        a5.put(f"{ROOT}/agent/5/state", b"5-canary")
        a3.put(f"{ROOT}/agent/3/state", b"3-canary")
        assert at3.wait_for(b"5-canary") and at5.wait_for(b"3-canary")
        assert b"5-mode" not in at3.payloads() and b"3-mode" not in at5.payloads()
        assert deliver(hub["gcs"], f"{ROOT}/mode", b"gcs-mode", at5)
    finally:
        at3.close()
        at5.close()
        a5.close()
        a3.close()


def test_load_tls_checks_key_mode_name_and_pair(certs, tmp_path) -> None:
    d = tmp_path / "copy"
    shutil.copytree(certs["dir"], d)
    os.chmod(d / "agent-3.key", 0o644)
    with pytest.raises(SecurityError, match=r"mode 0644.*fix: chmod 600 .*agent-3.key"):
        tls.load_tls(d, "agent-3")
    os.chmod(d / "agent-3.key", 0o600)
    shutil.copy(d / "agent-3.pem", d / "agent-5.pem")
    with pytest.raises(SecurityError, match=r"certificate of \['agent-3'\], not of 'agent-5'"):
        tls.load_tls(d, "agent-5")
    shutil.copy(certs["dir"] / "agent-5.pem", d / "agent-5.pem")
    shutil.copy(d / "agent-3.key", d / "agent-5.key")
    with pytest.raises(SecurityError, match="is not the key of"):
        tls.load_tls(d, "agent-5")
    with pytest.raises(SecurityError, match=r"agent-9.pem does not exist; fix: swarmctl certs "
                                            r"issue"):
        tls.load_tls(d, "agent-9")


def test_certs_command_creates_a_swarm_and_checks_it(tmp_path, capsys) -> None:
    d = str(tmp_path / "certs")
    assert main(["certs", "swarm", d, "--agents", "2", "--host", "10.0.0.5"]) == 0
    assert main(["certs", "check", d, "agent-2"]) == 0
    out = capsys.readouterr().out
    assert "ok: agent-2" in out and "10.0.0.5" in out
    assert os.stat(tmp_path / "certs" / "ca.key").st_mode & 0o777 == 0o600
    assert main(["certs", "init", d]) == 2  # an existing CA is kept
    assert "already exists" in capsys.readouterr().err
    assert main(["certs", "check", d, "agent-3"]) == 2
    assert "swarmctl certs issue" in capsys.readouterr().err
