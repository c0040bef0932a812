"""`swarmctl prepare CONFIG --hosts hosts.yaml --out DIR`: one bundle per host, each holding what
its processes need (settings, its own credentials, the vehicle URL, a start script) and no other
host's secrets; bad hosts files are refused as FILE: FIELD: problem; fix before anything is
written."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from swarmctl.agent.settings import load_settings
from swarmctl.bus.credentials import load_credentials
from swarmctl.config import ConfigError
from swarmctl.config.swarm import load_swarm
from swarmctl.deploy import prepare_bundles
from swarmctl.launch import LaunchError

ROOT = Path(__file__).resolve().parents[3]
HOSTS = """ground: {address: 10.77.0.1, router_port: 7447}
companions:
  - {name: comp-a, address: 10.77.0.11, agents: [1, 2, 3, 4], vehicle_address: 10.78.0.11,
     autopilot_address: 10.78.0.2}
  - {name: comp-b, address: 10.77.0.12, agents: [5, 6, 7, 8], vehicle_address: 10.78.0.12,
     autopilot_address: 10.78.0.2, vehicle_urls: {"8": "udpout:192.168.7.2:14550"}}
emulator: {address: 10.78.0.2}
"""


def _hosts(tmp_path: Path, text: str = HOSTS) -> Path:
    p = tmp_path / "hosts.yaml"
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def bundles(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bundles")
    return prepare_bundles(ROOT / "configs/demo8.yaml", _hosts(tmp), tmp / "out")


def test_each_companion_holds_its_agents_settings_and_only_their_credentials(bundles):
    out = bundles.out
    for name, ids in (("comp-a", range(1, 5)), ("comp-b", range(5, 9))):
        b = out / name
        assert sorted(p.name for p in b.glob("agent-*.json")) == [f"agent-{i}.json" for i in ids]
        idents = {p.name.split(".")[0] for p in (b / "security/zenoh").iterdir()}
        assert idents == {f"agent-{i}" for i in ids}
        assert (b / "security").stat().st_mode & 0o077 == 0
        for i in ids:
            s = load_settings(b / f"agent-{i}.json")
            assert s.credentials == f"security/zenoh/agent-{i}.json" and s.run_dir == "records"
            creds = load_credentials(b / s.credentials, f"agent-{i}")
            assert creds.identity == f"agent-{i}"
            assert s.bus.mode == "peer" and s.bus.listen == (f"tcp/{b.name and _addr(name)}:"
                                                              f"{7450 + i}",)
            assert s.bus.connect[0] == "tcp/10.77.0.1:7447"
            assert not s.bus.lowlatency  # a cut link must not block the control loop
            for j in s.row.neighbours:  # lower neighbours at their own host's address
                if j < i:
                    assert f"tcp/{_addr('comp-a' if j <= 4 else 'comp-b')}:{7450 + j}" \
                        in s.bus.connect
            if i == 8:
                assert s.vehicle.url == "udpout:192.168.7.2:14550" and s.vehicle.peer is None
            else:
                assert s.vehicle.url == f"udpin:{_vaddr(name)}:{14540 + i}"
                assert s.vehicle.peer == f"10.78.0.2:{14580 + i}"


def _addr(name: str) -> str:
    return {"comp-a": "10.77.0.11", "comp-b": "10.77.0.12"}[name]


def _vaddr(name: str) -> str:
    return {"comp-a": "10.78.0.11", "comp-b": "10.78.0.12"}[name]


def test_the_ground_bundle_is_a_run_directory_with_its_own_secrets_only(bundles):
    g = bundles.out / "ground"
    idents = {p.name.split(".")[0] for p in (g / "security/zenoh").iterdir()}
    assert idents == {"router", "gcs", "operator"}
    assert not (g / "agents").exists() and not (g / "security/mavlink").exists()
    cfg = load_swarm(g / "swarm.yaml")  # self-contained: its formation and mission beside it
    assert cfg.formation == (g / "formation.yaml").resolve()
    assert cfg.mission == (g / "mission.yaml").resolve()
    info = json.loads((g / "run.json").read_text())
    assert info["hub"] == "tcp/10.77.0.1:7447" and info["n"] == 8
    script = (g / "start.sh").read_text()
    assert "$SWARMCTL router --listen tcp/10.77.0.1:7447 --swarm demo8" in script
    assert "--credentials security/zenoh/router.json" in script
    assert "$SWARMCTL gcs swarm.yaml --design design.json --run-dir . --bus-mode client " \
           "--connect tcp/10.77.0.1:7447 --credentials security/zenoh/gcs.json" in script
    assert str(bundles.out) not in script  # every path relative: the folder can be copied


def test_the_vehicles_bundle_sends_to_each_companion(bundles):
    v = bundles.out / "vehicles"
    sim = json.loads((v / "sim.json").read_text())
    ports = {e["sysid"]: e["ports"] for e in sim["vehicles"]}
    assert ports[1] == {"client": 14541, "local": 14581, "client_host": "10.78.0.11",
                        "host": "10.78.0.2"}
    assert ports[6]["client_host"] == "10.78.0.12"
    assert "sim --vehicles 8 --config sim.json --run-dir records" in (v / "start.sh").read_text()


def test_signed_vehicle_links_get_their_keys_in_both_bundles_by_relative_path(bundles):
    """The agent and its vehicle hold the same key, each bundle its own copy (0600), named by
    a path inside the bundle: the folders can be copied to other machines."""
    out = bundles.out
    sim = json.loads((out / "vehicles/sim.json").read_text())
    for e in sim["vehicles"]:
        i = e["sysid"]
        assert e["signing_key"] == f"security/mavlink/vehicle-{i}.key"
        comp = out / ("comp-a" if i <= 4 else "comp-b")
        s = load_settings(comp / f"agent-{i}.json")
        assert s.vehicle.signing_key == f"security/mavlink/vehicle-{i}.key"
        mine, theirs = comp / s.vehicle.signing_key, out / "vehicles" / e["signing_key"]
        assert mine.read_bytes() == theirs.read_bytes()
        assert mine.stat().st_mode & 0o077 == 0 and theirs.stat().st_mode & 0o077 == 0
    other = out / "comp-a/security/mavlink"
    assert sorted(p.name for p in other.iterdir()) == [f"vehicle-{i}.key" for i in range(1, 5)]


def test_start_scripts_are_valid_shell(bundles):
    for script in bundles.out.glob("*/start.sh"):
        r = subprocess.run(["sh", "-n", str(script)], capture_output=True, text=True)
        assert r.returncode == 0, (script, r.stderr)
        assert script.stat().st_mode & 0o100


@pytest.mark.parametrize("edit, match", [
    (lambda t: t.replace("[5, 6, 7, 8]", "[5, 6, 7]").replace('"8": ', '"7": '),
     r"hosts.yaml: companions: agent\(s\) \[8\] run nowhere; add them"),
    (lambda t: t.replace("[5, 6, 7, 8]", "[4, 5, 6, 7, 8]"),
     r"companions\[1\].agents: agent 4 is also on 'comp-a'; put each agent on one companion"),
    (lambda t: t.replace("[5, 6, 7, 8]", "[5, 6, 7, 8, 9]"),
     r"companions: agent\(s\) \[9\] are not in the formation \(8 agents\)"),
    (lambda t: t.replace("10.77.0.12,", "10.77.0.300,"),
     r"companions\[1\].address: '10.77.0.300' is not an IPv4 address"),
    (lambda t: t.replace('"8":', '"3":'),
     r"companions\[1\].vehicle_urls.3: '3' is not one of this companion's agents"),
    (lambda t: t.replace("udpout:192.168.7.2", "serial:/dev/ttyACM0"),
     r"vehicle_urls.8: 'serial:/dev/ttyACM0:14550' is not a MAVLink UDP URL; write udpin"),
    (lambda t: t.replace("name: comp-b", "name: comp-a"),
     r"companions\[1\].name: duplicate companion 'comp-a'"),
    (lambda t: t.replace("ground: {address: 10.77.0.1, router_port: 7447}",
                         "ground: {address: 10.77.0.1, router_prot: 7447}"),
     r"ground.router_prot: unknown field; did you mean .router_port"),
])
def test_bad_hosts_files_are_refused_naming_the_field(tmp_path, edit, match):
    with pytest.raises(ConfigError, match=match):
        prepare_bundles(ROOT / "configs/demo8.yaml", _hosts(tmp_path, edit(HOSTS)),
                        tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_a_non_empty_output_folder_or_a_fixed_hub_is_refused(tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "old").write_text("")
    with pytest.raises(LaunchError, match="not empty; fix: give a new folder"):
        prepare_bundles(ROOT / "configs/demo8.yaml", _hosts(tmp_path), tmp_path / "out")
    cfg = tmp_path / "s.yaml"
    cfg.write_text((ROOT / "configs/demo8.yaml").read_text().replace(
        "formation: paper8.yaml", f"formation: {ROOT}/configs/paper8.yaml").replace(
        "mission: missions/demo.yaml", f"mission: {ROOT}/configs/missions/demo.yaml")
        + "  hub: tcp/127.0.0.1:7447\n")
    with pytest.raises(LaunchError, match="bus.hub: .*fix: remove bus.hub"):
        prepare_bundles(cfg, _hosts(tmp_path), tmp_path / "out2")


def test_the_cli_prints_one_command_per_host(tmp_path):
    r = subprocess.run([sys.executable, "-m", "swarmctl", "prepare",
                        str(ROOT / "configs/demo8.yaml"), "--hosts", str(_hosts(tmp_path)),
                        "--out", str(tmp_path / "out")], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    for line in ("ground       on 10.77.0.1       sh ground/start.sh",
                 "comp-a       on 10.77.0.11      sh comp-a/start.sh",
                 "vehicles     on 10.78.0.2       sh vehicles/start.sh"):
        assert line in r.stdout


def test_insecure_bundles_hold_no_secrets_and_say_so(tmp_path):
    from swarmctl.deploy import describe

    b = prepare_bundles(ROOT / "configs/demo8.yaml", _hosts(tmp_path), tmp_path / "out",
                        insecure=True)
    assert not list(b.out.glob("*/security"))
    assert load_settings(b.out / "comp-a/agent-1.json").credentials is None
    assert "--credentials" not in (b.out / "ground/start.sh").read_text()
    assert "WARNING: no security (--insecure)" in describe(b)


def test_a_companion_runs_its_agents_in_pods_when_the_config_asks(tmp_path):
    cfg = tmp_path / "pods.yaml"
    text = (ROOT / "configs/demo8.yaml").read_text()
    cfg.write_text(text.replace("control:\n", "control:\n  agents_per_process: 3\n", 1)
                   .replace("formation: paper8.yaml", f"formation: {ROOT}/configs/paper8.yaml")
                   .replace("mission: missions/demo.yaml",
                            f"mission: {ROOT}/configs/missions/demo.yaml"))
    b = prepare_bundles(cfg, _hosts(tmp_path), tmp_path / "out")
    script = (b.out / "comp-a/start.sh").read_text()
    assert "$SWARMCTL pod agent-1.json agent-2.json agent-3.json &" in script
    assert "$SWARMCTL pod agent-4.json &" in script and "$SWARMCTL agent" not in script
    r = subprocess.run(["sh", "-n", str(b.out / "comp-a/start.sh")], capture_output=True)
    assert r.returncode == 0, r.stderr
