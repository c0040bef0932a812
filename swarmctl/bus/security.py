"""The one seam between a process's bus session and the swarm's security (docs/security.md).

A process gets a :class:`SessionSecurity` (its identity, and its credentials and/or TLS files,
all checked when loaded) and hands it to the session port, which does three things::

    conf = bus_config.zenoh_config()
    security.apply(conf)                     # usrpwd, access_control, transport/link/tls/*
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        raise security.refused(bus_config.connect, exc) from None
    ... wait_connected(...) raising BusError -> raise security.refused(bus_config.connect, exc)

:meth:`SessionSecurity.refused` turns Zenoh's bare "Unable to connect" into a message that
names the identity, its files and the fix, after a bounded TCP probe that tells "nothing
listens there" from "it listens but refused our handshake".
"""

from __future__ import annotations

import os
import socket
from collections.abc import Iterable
from dataclasses import dataclass

from swarmctl.bus.credentials import Credentials, load_credentials, zenoh_inserts
from swarmctl.bus.errors import SecurityError
from swarmctl.bus.tls import TlsFiles, load_tls, tls_inserts


@dataclass(frozen=True)
class SessionSecurity:
    """What one session proves and enforces. ``acl``: an ``access_control`` config to enforce
    instead of the one named in the credentials (with TLS: ``zenoh_acl(..., subjects="tls")``)."""

    identity: str
    credentials: Credentials | None = None
    tls: TlsFiles | None = None
    acl: dict | None = None

    @classmethod
    def load(cls, identity: str, credentials: str | os.PathLike | None = None,
             tls_dir: str | os.PathLike | None = None, ca: str | os.PathLike | None = None,
             acl: dict | None = None) -> SessionSecurity:
        """Load and check the files of ``identity`` (SecurityError naming file and fix); a
        credential file that names a TLS directory (``tls_dir``) brings its TLS files too."""
        creds = load_credentials(credentials, identity) if credentials is not None else None
        if tls_dir is None and creds is not None:
            tls_dir = creds.tls_dir
        files = load_tls(tls_dir, identity, ca) if tls_dir is not None else None
        if creds is None and files is None:
            raise SecurityError(f"identity {identity!r}: give its credential file and/or its TLS "
                                "directory")
        return cls(identity, creds, files, acl)

    def inserts(self) -> list[tuple[str, str]]:
        import json

        out: list[tuple[str, str]] = []
        if self.credentials is not None:
            out += [kv for kv in zenoh_inserts(self.credentials)
                    if not (self.acl is not None and kv[0] == "access_control")]
        if self.tls is not None:
            out += tls_inserts(self.tls)
        if self.acl is not None:
            out.append(("access_control", json.dumps(self.acl)))
        return out

    def apply(self, conf):
        """Insert this identity's settings into a ``zenoh.Config``; returns it."""
        for key, value in self.inserts():
            conf.insert_json5(key, value)
        return conf

    def files(self) -> list[str]:
        out = []
        if self.credentials is not None:
            out.append(str(self.credentials.path))
        if self.tls is not None:
            out += [str(self.tls.certificate), str(self.tls.private_key), str(self.tls.ca)]
        return out

    def refused(self, endpoints: Iterable[str], cause: object = None) -> SecurityError:
        return refusal(self, endpoints, cause)


def _probe(endpoint: str, timeout: float = 0.5) -> bool | None:
    """Whether something accepts TCP at a ``tcp/`` or ``tls/`` endpoint (None: cannot tell)."""
    proto, _, rest = endpoint.partition("/")
    if proto not in ("tcp", "tls") or ":" not in rest:
        return None
    host, _, port = rest.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port.split("#")[0])), timeout):
            return True
    except (OSError, ValueError):
        return False


def refusal(security: SessionSecurity | None, endpoints: Iterable[str],
            cause: object = None, hint: str | None = None) -> SecurityError:
    """The error for a session that could not link to ``endpoints``.

    ``security`` None: a session without credentials (``hint``: where the credentials are).
    """
    eps = list(endpoints)
    up = [ep for ep in eps if _probe(ep)]
    detail = f" ({str(cause).split(' at /')[0].strip()})" if cause else ""
    if not up:
        return SecurityError(
            f"nothing accepts connections at {', '.join(eps) or '(no endpoint)'}{detail}; is the "
            "swarm's router/GCS running, and is this its endpoint (see the run's run.json)?")
    where = ", ".join(up)
    if security is None:
        return SecurityError(
            f"{where} is up but refused this session: the swarm requires authentication and "
            "this session has no credentials; fix: pass the credential file of your identity"
            + (f" ({hint})" if hint else " (the operator's: <run>/security/zenoh/operator.json)"))
    what = []
    if security.credentials is not None:
        what.append(f"the password in {security.credentials.path} is not the one {where} "
                    f"holds for user {security.credentials.user!r}, or {security.identity!r} "
                    "may not connect there")
    if security.tls is not None:
        what.append(f"the certificate {security.tls.certificate} (CN {security.identity!r}) is "
                    f"not trusted there (another CA than {security.tls.ca}?), has expired, or "
                    "does not name the host dialled")
    return SecurityError(
        f"identity {security.identity!r}: {where} is up but refused the handshake{detail}: "
        + "; or ".join(what)
        + "; fix: use this run's files for the identity (<run>/security/), or re-issue them "
          "(swarmctl certs issue ... for TLS)")
