"""Per-process Zenoh credentials of one run: user/password per identity, dictionaries, ACLs.

:func:`create_run_credentials` writes, in a directory only its owner can enter (0700), for
every identity of the :class:`~swarmctl.bus.policy.Policy`:

    <identity>.json       its credential: identity, user, password (random, ``secrets``), its
                          Zenoh id for the run (every identity but the operator, which may run
                          several sessions at once) and the names of the two files below  (0600)
    <identity>.users      the ``user:password`` dictionary Zenoh checks the openers of its
                          links against: only the identities the topology lets connect  (0600)
    <identity>.acl.json   its ``access_control`` config, generated from the policy  (0600)

:func:`load_credentials` reads one back and refuses, naming the identity, the file and the fix,
a missing, malformed or group/world-readable file; :func:`zenoh_inserts` gives the
``(path, json5)`` pairs to insert into that identity's ``zenoh.Config``.

A user/password proves the opener of a link to its acceptor (Zenoh's usrpwd extension: an HMAC
of the password over the acceptor's nonce, so the password never crosses the link). The acceptor
must hold the opener's password in its dictionary: the GCS holds every identity's, an agent its
higher-id neighbours'. On one host all files belong to one user; the boundary is other users
and other hosts (use TLS across hosts: no acceptor learns a secret there, see bus/tls.py).
"""

from __future__ import annotations

import json
import os
import re
import secrets
from dataclasses import dataclass
from pathlib import Path

from swarmctl.bus.errors import SecurityError
from swarmctl.bus.policy import OPERATOR, Policy, Topology, zenoh_acl
from swarmctl.private_files import PrivateFileError, private_dir, read_private, write_private

FORMAT = "swarmctl-credentials/1"
_USER = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_PASSWORD = re.compile(r"^[A-Za-z0-9_-]{16,256}$")  # no ':' nor spaces (the dictionary format)
_ZID = re.compile(r"^[1-9a-f][0-9a-f]{0,31}$")
FIX = ("use the file the launcher wrote for this run (<run>/security/zenoh/<identity>.json), or "
       "write new ones with swarmctl.bus.credentials.create_run_credentials")


@dataclass(frozen=True)
class Credentials:
    """One identity's credential, loaded and checked (see :func:`load_credentials`)."""

    identity: str
    user: str
    password: str
    path: Path
    zid: str | None = None
    dictionary_file: Path | None = None
    acl: dict | None = None
    tls_dir: Path | None = None  # its TLS directory (bus/tls.py), when the bus runs over TLS

    def __repr__(self) -> str:  # never print the password
        return (f"Credentials(identity={self.identity!r}, path='{self.path}', "
                f"accepts={'yes' if self.dictionary_file else 'no'})")


def new_zid() -> str:
    """A random Zenoh id: 32 hex digits, the first not 0 (Zenoh refuses leading zeros)."""
    return secrets.choice("123456789abcdef") + secrets.token_hex(16)[1:]


def create_run_credentials(directory: str | os.PathLike, policy: Policy, topology: Topology,
                           overwrite: bool = False, tls_dir: str | os.PathLike | None = None
                           ) -> dict[str, Path]:
    """Write the credentials of every identity of ``policy``; returns identity -> its .json.

    Links are checked by user name (:func:`swarmctl.bus.policy.zenoh_acl` with usernames).
    ``tls_dir``: the identities' TLS directory (bus/tls.py), named in every file (relative to
    it when beside it), so each session also runs mutual TLS on its ``tls/`` endpoints.
    """
    d = private_dir(directory)
    passwords = {ident: secrets.token_urlsafe(32) for ident in policy.identities}
    # fixed Zenoh ids: the links a session opens are checked by the acceptor's zid (policy.py)
    zids = {ident: new_zid() for ident in policy.identities if ident != OPERATOR}
    out: dict[str, Path] = {}
    try:
        for ident in policy.identities:
            entry: dict = {"format": FORMAT, "identity": ident, "user": ident,
                           "password": passwords[ident], "zid": zids.get(ident),
                           "dictionary_file": None, "access_control_file": None}
            if tls_dir is not None:
                entry["tls_dir"] = os.path.relpath(Path(tls_dir).resolve(), d.resolve())
            if ident in topology.accepts:
                users = "".join(f"{u}:{passwords[u]}\n" for u in sorted(topology.accepts[ident]))
                write_private(d / f"{ident}.users", users, overwrite)
                entry["dictionary_file"] = f"{ident}.users"
                acl = zenoh_acl(policy, topology, ident, "usernames", zids)
                write_private(d / f"{ident}.acl.json", json.dumps(acl, indent=1) + "\n",
                              overwrite)
                entry["access_control_file"] = f"{ident}.acl.json"
            out[ident] = write_private(d / f"{ident}.json", json.dumps(entry, indent=1) + "\n",
                                       overwrite)
    except PrivateFileError as exc:
        raise SecurityError(f"credentials in {d}: {exc}") from None
    return out


def _fail(identity: str, path: Path, problem: str, fix: str = FIX) -> SecurityError:
    return SecurityError(f"Zenoh credentials of {identity!r}: {path}: {problem}; fix: {fix}")


def load_credentials(path: str | os.PathLike, identity: str | None = None) -> Credentials:
    """Read and check one credential file (and its dictionary and ACL files, if named).

    ``identity``: the identity the caller expects to be (a mismatch is an error).
    """
    p = Path(path)
    who = identity or p.stem
    try:
        raw = read_private(p)
    except PrivateFileError as exc:
        raise _fail(who, p, str(exc).removeprefix(f"{p} "),
                    f"run `chmod 600 {p}`" if "mode" in str(exc) else FIX) from None
    try:
        entry = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise _fail(who, p, f"not JSON ({exc})") from None
    if not isinstance(entry, dict) or entry.get("format") != FORMAT:
        raise _fail(who, p, f"not a swarmctl credential file (field 'format' must be {FORMAT!r})")
    for name in ("identity", "user", "password"):
        if not isinstance(entry.get(name), str):
            raise _fail(who, p, f"field {name!r} is missing or not a string")
    if identity is not None and entry["identity"] != identity:
        raise _fail(who, p, f"this is the credential of {entry['identity']!r}, not {identity!r}",
                    f"pass the file of {identity!r}")
    who = entry["identity"]
    if not _USER.match(entry["user"]):
        raise _fail(who, p, f"field 'user' {entry['user']!r} is not 1-64 letters, digits, "
                    "'_', '.' or '-'")
    if not _PASSWORD.match(entry["password"]):
        raise _fail(who, p, "field 'password' must be 16-256 letters, digits, '_' or '-'")
    zid = entry.get("zid")
    if zid is not None and not (isinstance(zid, str) and _ZID.match(zid)):
        raise _fail(who, p, f"field 'zid' {zid!r} must be 1-32 lowercase hex digits, the first "
                    "not 0")
    dictionary = acl = None
    if entry.get("dictionary_file") is not None:
        dictionary = p.parent / str(entry["dictionary_file"])
        try:
            _check_dictionary(read_private(dictionary).decode())
        except PrivateFileError as exc:
            raise _fail(who, dictionary, str(exc).removeprefix(f"{dictionary} ")) from None
        except (UnicodeDecodeError, ValueError) as exc:
            raise _fail(who, dictionary, f"malformed dictionary: {exc}") from None
    if entry.get("access_control_file") is not None:
        acl_path = p.parent / str(entry["access_control_file"])
        try:
            acl = json.loads(read_private(acl_path))
        except PrivateFileError as exc:
            raise _fail(who, acl_path, str(exc).removeprefix(f"{acl_path} ")) from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise _fail(who, acl_path, f"access control is not JSON ({exc})") from None
        if not isinstance(acl, dict) or acl.get("enabled") is not True:
            raise _fail(who, acl_path, "access control must be an object with enabled: true")
    tls_dir = entry.get("tls_dir")
    if tls_dir is not None and not isinstance(tls_dir, str):
        raise _fail(who, p, f"field 'tls_dir' {tls_dir!r} must be a directory path")
    return Credentials(who, entry["user"], entry["password"], p, zid, dictionary, acl,
                       None if tls_dir is None else (p.parent / tls_dir).resolve())


def _check_dictionary(text: str) -> None:
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        user, sep, password = line.partition(":")
        if not sep or not _USER.match(user.strip()) or not _PASSWORD.match(password.strip()):
            raise ValueError(f"line {n} is not 'user:password'")


def zenoh_inserts(creds: Credentials) -> list[tuple[str, str]]:
    """The ``(path, json5)`` pairs for ``creds``'s ``zenoh.Config``:
    ``for k, v in zenoh_inserts(c): conf.insert_json5(k, v)``.

    ``id``: the session's Zenoh id for the run (the sessions it links to check it by that id).
    ``transport/auth/usrpwd``: the user and password this session proves when it opens a link,
    and (if it accepts links) the dictionary its openers are checked against; an acceptor with
    an empty dictionary refuses every opener. ``access_control``: the policy's ACL.
    """
    usrpwd = {"user": creds.user, "password": creds.password}
    if creds.dictionary_file is not None:
        usrpwd["dictionary_file"] = str(creds.dictionary_file.resolve())
    out = [("id", json.dumps(creds.zid))] if creds.zid is not None else []
    out.append(("transport/auth/usrpwd", json.dumps(usrpwd)))
    if creds.acl is not None:
        out.append(("access_control", json.dumps(creds.acl)))
    return out
