"""The launcher's security (docs/security.md): a run's secrets written before anything starts,
each process given its own identity, the vehicle links locked to their vehicles, the opt-out
recorded loudly, and buses the launcher cannot secure refused."""

from __future__ import annotations

import argparse
import json
import os
import stat

import pytest

import swarmctl.launch as launch
from swarmctl.agent.settings import load_settings
from swarmctl.bus.credentials import load_credentials
from swarmctl.bus.security import SessionSecurity
from swarmctl.gcs_client import GcsClient
from swarmctl.launch import Launch, LaunchError, prepare
from swarmctl.link.signing import load_key
from tests.unit.formation.gen import octagon8
from tests.unit.test_launch_prepare import GOOD, _config


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.fixture
def plan(tmp_path):
    return prepare(_config(tmp_path, GOOD), design=octagon8(), run_dir=tmp_path / "run")


def test_a_run_is_secured_by_default_with_private_files_for_every_identity(plan):
    sec = plan.run_dir / "security"
    assert _mode(sec) == 0o700 and _mode(sec / "zenoh") == 0o700
    names = {"router", "gcs", "operator", *(f"agent-{i}" for i in range(1, 9))}
    for ident in names:
        creds = load_credentials(plan.credential(ident), ident)  # checks 0600 and the format
        assert _mode(creds.path) == 0o600
    for f in sec.rglob("*"):
        assert _mode(f) == (0o700 if f.is_dir() else 0o600), f
    for i in range(1, 9):
        assert len(load_key(plan.vehicle_key(i), i)) == 32
    run = json.loads(plan.layout.run_json.read_text())["security"]
    assert run["enabled"] is True and run["operator"] == str(plan.credential("operator"))
    assert run["gcs"] == str(plan.credential("gcs")) and run["vehicle_signing"] is True


def test_each_process_gets_its_own_identity(plan):
    lau = Launch(plan, quiet=True)
    r = lau.router_args()
    assert r[r.index("--credentials") + 1] == str(plan.credential("router"))
    g = lau.gcs_args()
    assert g[g.index("--credentials") + 1] == str(plan.credential("gcs"))
    for i in range(1, 9):
        s = load_settings(plan.layout.agent_settings(i))
        assert s.credentials == str(plan.credential(f"agent-{i}"))
        SessionSecurity.load(f"agent-{i}", s.credentials)  # the file is that agent's


def test_the_router_checks_everyone_and_each_agent_its_links(plan):
    router = load_credentials(plan.credential("router"))
    users = router.dictionary_file.read_text().split()
    assert sorted(u.split(":")[0] for u in users) == sorted(
        ["gcs", "operator", *(f"agent-{i}" for i in range(1, 9))])
    assert {s["id"] for s in router.acl["subjects"]} == {"gcs", "operator",
                                                        *(f"agent-{i}" for i in range(1, 9))}
    assert load_credentials(plan.credential("gcs")).acl is None  # a client of the router
    zid_router = router.zid
    for row in plan.design.agents:
        acl = load_credentials(plan.credential(f"agent-{row.id}")).acl
        subj = {s["id"]: s for s in acl["subjects"]}
        higher = {f"agent-{j}" for j in row.neighbours if j > row.id}
        lower = {f"agent-{j}" for j in row.neighbours if j < row.id}
        assert set(subj) == higher | lower | {"router"}
        assert subj["router"] == {"id": "router", "zids": [zid_router]}
        for h in higher:
            assert subj[h] == {"id": h, "usernames": [h]}


def test_vehicle_links_are_locked_to_the_vehicles_own_ports_and_signed(plan):
    sim = json.loads(plan.layout.sim_config.read_text())
    local = [v["ports"]["local"] for v in sim["vehicles"]]
    client = [v["ports"]["client"] for v in sim["vehicles"]]
    assert len(set(local + client)) == 16
    for i in range(1, 9):
        s = load_settings(plan.layout.agent_settings(i))
        assert s.vehicle.peer == f"127.0.0.1:{local[i - 1]}"
        # the agent and its vehicle hold the same key, and only that vehicle's
        assert s.vehicle.signing_key == str(plan.vehicle_key(i))
        assert sim["vehicles"][i - 1]["signing_key"] == str(plan.vehicle_key(i))
    assert json.loads(plan.layout.run_json.read_text())["security"]["vehicle_signing"] is True


def test_the_signing_switch_off_hands_out_no_key(tmp_path, monkeypatch):
    monkeypatch.setattr(launch, "VEHICLE_SIGNING", False)
    plan = prepare(_config(tmp_path, GOOD), design=octagon8(), run_dir=tmp_path / "run")
    sim = json.loads(plan.layout.sim_config.read_text())
    assert not any("signing_key" in v for v in sim["vehicles"])
    assert all(load_settings(plan.layout.agent_settings(i)).vehicle.signing_key is None
               for i in range(1, 9))
    assert json.loads(plan.layout.run_json.read_text())["security"]["vehicle_signing"] is False


@pytest.mark.parametrize("how", ["flag", "config"])
def test_the_opt_out_writes_no_secrets_and_says_so(tmp_path, how, capsys):
    cfg = _config(tmp_path, GOOD)
    if how == "config":
        with open(cfg, "a") as f:
            f.write("security: {enabled: false}\n")
    plan = prepare(cfg, design=octagon8(), run_dir=tmp_path / "run", insecure=how == "flag")
    assert not (plan.run_dir / "security").exists()
    assert all(load_settings(plan.layout.agent_settings(i)).credentials is None
               for i in range(1, 9))
    assert "--credentials" not in Launch(plan).gcs_args() + Launch(plan).router_args()
    run = json.loads(plan.layout.run_json.read_text())["security"]
    assert run["enabled"] is False and "NO SECURITY" in run["note"]
    assert run["why"] == ("--insecure" if how == "flag" else f"{cfg}: security.enabled: false")
    assert load_settings(plan.layout.agent_settings(1)).vehicle.peer  # the lock stays
    sim = json.loads(plan.layout.sim_config.read_text())  # nothing signs: no keys were written
    assert not any("signing_key" in v for v in sim["vehicles"])
    assert load_settings(plan.layout.agent_settings(1)).vehicle.signing_key is None
    Launch(plan, quiet=True)._say_security()
    assert "WARNING: NO SECURITY" in capsys.readouterr().err


def test_a_bus_the_launcher_cannot_secure_is_refused_before_anything_is_written(tmp_path):
    cfg = _config(tmp_path, GOOD)
    with open(cfg, "a") as f:
        f.write("bus: {mode: client, connect: [tcp/127.0.0.1:7447]}\n")
    with pytest.raises(LaunchError, match=r"bus.connect: .*fix: remove bus.connect.*--insecure"):
        prepare(cfg, design=octagon8(), run_dir=tmp_path / "run")
    assert not (tmp_path / "run").exists()
    prepare(cfg, design=octagon8(), run_dir=tmp_path / "run", insecure=True)  # opted out: ok


def test_a_reused_run_directory_gets_new_secrets(tmp_path):
    cfg = _config(tmp_path, GOOD)
    a = prepare(cfg, design=octagon8(), run_dir=tmp_path / "run")
    first = load_credentials(a.credential("gcs")).password
    b = prepare(cfg, design=octagon8(), run_dir=tmp_path / "run")
    assert load_credentials(b.credential("gcs")).password != first


def test_tools_find_the_operator_through_run_json(plan, tmp_path):
    from swarmctl.commands._target import resolve_target

    run = json.loads(plan.layout.run_json.read_text())
    run.update(state="running", launcher_pid=os.getpid())
    plan.layout.run_json.write_text(json.dumps(run))
    args = argparse.Namespace(run=str(plan.run_dir), connect=None, swarm=None, credentials=None)
    t = resolve_target(args)
    assert t.swarm == "prep" and t.connect == (plan.hub,)
    assert t.operator == plan.credential("operator") and t.gcs == plan.credential("gcs")
    other = tmp_path / "mine.json"
    args.credentials = str(other)
    assert resolve_target(args).operator == other
    remote = argparse.Namespace(run=None, connect="tcp/10.0.0.1:7447", swarm="prep",
                                credentials=str(other))
    t = resolve_target(remote)
    assert t.operator == other and t.gcs is None and t.connect == ("tcp/10.0.0.1:7447",)


class _Bus:
    def __init__(self) -> None:
        self.puts: list[str] = []
        self.closed = False

    def put(self, key: str, _payload: bytes) -> None:
        self.puts.append(key)

    def close(self) -> None:
        self.closed = True


def test_an_operator_only_client_never_commands_the_agents_itself():
    from swarmctl.bus.codec import Command
    from swarmctl.bus.keys import SwarmKeys

    bus = _Bus()
    secured = GcsClient(SwarmKeys("x"), bus, secured=True)
    assert not secured.may_command and secured.broadcast(Command.LAND) is False
    assert bus.puts == []  # the bus would drop it: nothing sent
    open_bus = GcsClient(SwarmKeys("x"), bus, secured=False)
    assert open_bus.may_command and open_bus.broadcast(Command.LAND, repeat=1)
    assert bus.puts == ["swarm/x/cmd"]


def test_a_direct_command_that_cannot_go_out_never_raises(tmp_path):
    """The emergency path (the launcher landing the swarm while stopping) must not raise: a
    command session that cannot open is reported, and False returned."""
    from swarmctl.bus.codec import Command
    from swarmctl.bus.config import BusConfig
    from swarmctl.bus.credentials import create_run_credentials
    from swarmctl.bus.keys import SwarmKeys
    from swarmctl.bus.policy import Policy, Topology
    from tests.helpers import free_tcp_port

    policy = Policy.for_swarm("x", [1])
    files = create_run_credentials(tmp_path / "z", policy, Topology.external_router(policy))
    bus = _Bus()
    bus.config = BusConfig(mode="client", connect=(f"tcp/127.0.0.1:{free_tcp_port()}",),
                           connect_timeout=0.5)
    client = GcsClient(SwarmKeys("x"), bus, secured=True,
                       commander=SessionSecurity.load("gcs", files["gcs"]))
    assert client.may_command and client.broadcast(Command.LAND) is False
    assert "nothing accepts connections" in client.command_error and bus.puts == []


def test_security_tls_puts_every_endpoint_on_tls_with_a_run_ca(tmp_path):
    cfg = _config(tmp_path, GOOD)
    with open(cfg, "a") as f:
        f.write("security: {tls: true}\n")
    plan = prepare(cfg, design=octagon8(), run_dir=tmp_path / "run")
    assert plan.hub.startswith("tls/127.0.0.1:")
    d = plan.run_dir / "security" / "tls"
    assert _mode(d) == 0o700 and _mode(d / "ca.key") == 0o600
    for ident in ("router", "gcs", "operator", *(f"agent-{i}" for i in range(1, 9))):
        sec = SessionSecurity.load(ident, plan.credential(ident))  # the file names its TLS
        assert sec.tls is not None and sec.tls.certificate == (d / f"{ident}.pem").resolve()
        assert sec.credentials is not None and sec.acl is None  # password and ACL stay
    for i in range(1, 9):
        s = load_settings(plan.layout.agent_settings(i))
        eps = s.bus.listen + s.bus.connect
        assert eps and all(ep.startswith("tls/") for ep in eps), eps
        assert s.bus.lowlatency is False  # zenoh 1.10 panics closing low-latency TLS links
    rec = json.loads(plan.layout.run_json.read_text())["security"]
    assert rec["tls"] is True and rec["tls_dir"] == str(d.resolve())


def test_security_tls_without_security_or_with_a_tcp_hub_is_refused(tmp_path):
    cfg = _config(tmp_path, GOOD)
    with open(cfg, "a") as f:
        f.write("security: {tls: true}\n")
    with pytest.raises(LaunchError, match=r"security.tls: true needs the run's security.*"
                                          r"--insecure.*fix: drop security.tls"):
        prepare(cfg, design=octagon8(), run_dir=tmp_path / "run", insecure=True)
    with open(cfg, "a") as f:
        f.write("bus: {hub: tcp/127.0.0.1:7447}\n")
    with pytest.raises(LaunchError, match=r"bus.hub: 'tcp/127.0.0.1:7447'.*fix: give a tls/ "):
        prepare(cfg, design=octagon8(), run_dir=tmp_path / "run2")
    assert not (tmp_path / "run").exists() and not (tmp_path / "run2").exists()
