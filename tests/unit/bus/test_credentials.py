"""Run credentials: files 0600 in a 0700 directory, exact dictionaries, clear refusals."""

from __future__ import annotations

import json
import os

import pytest

from swarmctl.bus.credentials import create_run_credentials, load_credentials, zenoh_inserts
from swarmctl.bus.errors import SecurityError
from swarmctl.bus.policy import Policy, Topology

POLICY = Policy.for_swarm("demo", [1, 2, 3], {1: [2], 2: [1, 3], 3: [2]})


@pytest.fixture
def files(tmp_path):
    return create_run_credentials(tmp_path / "zenoh", POLICY, Topology.neighbour_mesh(POLICY))


def _mode(p) -> int:
    return os.stat(p).st_mode & 0o777


def test_every_file_is_private_and_dictionaries_hold_only_the_openers(files, tmp_path) -> None:
    d = tmp_path / "zenoh"
    assert _mode(d) == 0o700
    assert set(files) == {"gcs", "agent-1", "agent-2", "agent-3", "operator", "router"}
    for p in d.iterdir():
        assert _mode(p) == 0o600, p
    users = lambda name: sorted(ln.split(":")[0] for ln in
                                (d / f"{name}.users").read_text().splitlines())
    assert users("gcs") == ["agent-1", "agent-2", "agent-3", "operator"]
    assert users("agent-1") == ["agent-2"]
    assert users("agent-3") == []  # accepts nobody: every opener is refused
    assert not (d / "operator.users").exists()  # a client accepts nothing


def test_credentials_load_back_and_give_the_zenoh_inserts(files) -> None:
    c = load_credentials(files["agent-2"], "agent-2")
    assert (c.identity, c.user) == ("agent-2", "agent-2") and len(c.password) >= 32
    assert c.password not in repr(c)
    ins = dict(zenoh_inserts(c))
    assert json.loads(ins["id"]) == c.zid
    usrpwd = json.loads(ins["transport/auth/usrpwd"])
    assert usrpwd["user"] == "agent-2" and usrpwd["dictionary_file"].endswith("agent-2.users")
    assert json.loads(ins["access_control"])["default_permission"] == "deny"
    op = load_credentials(files["operator"])
    assert op.zid is None and "id" not in dict(zenoh_inserts(op))  # several tools at once
    passwords = {load_credentials(p).password for p in files.values()}
    assert len(passwords) == len(files)  # one secret per identity


def test_a_missing_file_names_identity_file_and_fix(tmp_path) -> None:
    p = tmp_path / "agent-3.json"
    with pytest.raises(SecurityError, match=r"credentials of 'agent-3': .*agent-3.json: does not "
                                            r"exist; fix: use the file the launcher wrote"):
        load_credentials(p, "agent-3")


def test_a_readable_file_is_refused_with_chmod(files) -> None:
    os.chmod(files["gcs"], 0o644)
    with pytest.raises(SecurityError, match=r"'gcs'.*mode 0644.*fix: run `chmod 600 .*gcs.json`"):
        load_credentials(files["gcs"])


def test_a_readable_dictionary_is_refused(files, tmp_path) -> None:
    os.chmod(tmp_path / "zenoh" / "gcs.users", 0o640)
    with pytest.raises(SecurityError, match=r"gcs.users: has mode 0640"):
        load_credentials(files["gcs"])


@pytest.mark.parametrize("edit, match", [
    (lambda e: "not json", "not JSON"),
    (lambda e: {**e, "format": "v0"}, "not a swarmctl credential file"),
    (lambda e: {k: v for k, v in e.items() if k != "password"}, "'password' is missing"),
    (lambda e: {**e, "password": "a:b"}, "'password' must be"),
    (lambda e: {**e, "zid": "0abc"}, "'zid'"),
    (lambda e: {**e, "user": "bad user"}, "'user'"),
])
def test_malformed_files_say_which_field(files, edit, match) -> None:
    p = files["agent-1"]
    entry = json.loads(p.read_text())
    new = edit(entry)
    p.write_text(new if isinstance(new, str) else json.dumps(new))
    os.chmod(p, 0o600)
    with pytest.raises(SecurityError, match=match):
        load_credentials(p)


def test_the_wrong_identity_is_refused(files) -> None:
    with pytest.raises(SecurityError, match="credential of 'agent-1', not 'agent-2'"):
        load_credentials(files["agent-1"], "agent-2")


def test_existing_credentials_are_not_overwritten(files, tmp_path) -> None:
    with pytest.raises(SecurityError, match="already exists"):
        create_run_credentials(tmp_path / "zenoh", POLICY, Topology.neighbour_mesh(POLICY))
