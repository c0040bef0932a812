"""TLS for the bus across hosts: a swarm CA, per-identity certificates, mutual-TLS Zenoh inserts.

Built on the ``cryptography`` library (X.509 building and verification; no hand-written ASN.1).
Layout of a certificate directory (``swarmctl certs``; docs/security.md):

    ca.pem                 the swarm's CA certificate: the trust root every host gets
    ca.key                 the CA's private key (0600): keep it off the drones, it issues
    <identity>.pem         a certificate: CN = the identity (``gcs``, ``agent-3``, ...), SAN =
                           the host names / IP addresses it listens on, for server and client
    <identity>.key         its private key (0600): only on the host that runs the identity

Keys are ECDSA P-256. With ``enable_mtls`` both ends of every link present a certificate signed
by the CA, so each end knows the other's identity (the certificate's common name) and the
access policy checks both directions (``zenoh_acl(..., subjects="tls")``); the connecting side
also checks that the certificate names the host it dialled (``verify_name_on_connect``).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from swarmctl.bus.errors import SecurityError
from swarmctl.private_files import PrivateFileError, private_dir, read_private, write_private

DEFAULT_HOSTS = ("localhost", "127.0.0.1")
CA_DAYS = 3650
CERT_DAYS = 365


def _x509():
    from cryptography import x509

    return x509


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _fix(directory: Path, identity: str) -> str:
    return f"swarmctl certs issue {directory} {identity} --host <its host name or IP>"


@dataclass(frozen=True)
class TlsFiles:
    """The TLS material of one identity: the CA to trust, its certificate and private key."""

    identity: str
    ca: Path
    certificate: Path
    private_key: Path


def create_ca(directory: str | os.PathLike, name: str | None = None,
              days: int = CA_DAYS, overwrite: bool = False) -> Path:
    """A self-signed CA (``ca.pem``, ``ca.key`` 0600) in ``directory``; returns ca.pem.

    ``name`` (its CN) defaults to ``swarmctl CA <8 hex digits>``, unique, so that an error about
    a certificate of another CA can name which one."""
    import secrets

    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    x509 = _x509()
    from cryptography.x509.oid import NameOID

    d = private_dir(directory)
    if (d / "ca.pem").exists() and not overwrite:
        raise SecurityError(f"{d / 'ca.pem'} already exists; keep it (every certificate of the "
                            "swarm chains to it) or pass --force to replace it")
    key = ec.generate_private_key(ec.SECP256R1())
    name = name or f"swarmctl CA {secrets.token_hex(4)}"
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    now = _now()
    cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True,
                                         crl_sign=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))
    write_private(d / "ca.key", key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption()), overwrite=True)
    (d / "ca.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return d / "ca.pem"


def _load_ca(d: Path):
    from cryptography.hazmat.primitives import serialization

    x509 = _x509()
    try:
        cert = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
        key = serialization.load_pem_private_key(read_private(d / "ca.key"), None)
    except FileNotFoundError:
        raise SecurityError(f"{d / 'ca.pem'} does not exist; fix: swarmctl certs init {d}") \
            from None
    except PrivateFileError as exc:
        raise SecurityError(f"the CA key: {exc}; it issues the swarm's certificates: keep it "
                            f"where only you can read it, or create a new CA with swarmctl "
                            f"certs init {d} --force") from None
    except ValueError as exc:
        raise SecurityError(f"{d}: the CA certificate or key is malformed ({exc}); fix: "
                            f"swarmctl certs init {d} --force") from None
    return cert, key


def issue(directory: str | os.PathLike, identity: str, hosts: Iterable[str] = DEFAULT_HOSTS,
          days: int = CERT_DAYS, not_before: dt.datetime | None = None,
          overwrite: bool = False) -> TlsFiles:
    """A certificate for ``identity`` (CN) valid for ``hosts`` (DNS names or IP addresses),
    signed by the CA of ``directory``; writes ``<identity>.pem`` and ``<identity>.key`` (0600).

    ``days`` may be negative with ``not_before`` in the past: an expired certificate (tests).
    """
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    x509 = _x509()
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    d = Path(directory)
    if not identity or "/" in identity or identity.startswith("."):
        raise SecurityError(f"certificate identity {identity!r} must be a plain name like "
                            "'gcs' or 'agent-3'")
    if (d / f"{identity}.pem").exists() and not overwrite:
        raise SecurityError(f"{d / (identity + '.pem')} already exists; pass --force to "
                            "re-issue it")
    ca_cert, ca_key = _load_ca(d)
    names: list = []
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    if not names:
        raise SecurityError(f"certificate of {identity!r}: give at least one --host")
    key = ec.generate_private_key(ec.SECP256R1())
    start = not_before or (_now() - dt.timedelta(minutes=5))
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, identity)]))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(start + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False,
                                         crl_sign=False, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    write_private(d / f"{identity}.key", key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption()), overwrite=True)
    (d / f"{identity}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return TlsFiles(identity, d / "ca.pem", d / f"{identity}.pem", d / f"{identity}.key")


def load_tls(directory: str | os.PathLike, identity: str, ca: str | os.PathLike | None = None,
             now: dt.datetime | None = None) -> TlsFiles:
    """The TLS files of ``identity`` in ``directory``, checked before any session opens: the
    key is private (0600) and belongs to the certificate, the certificate names ``identity``, is
    within its validity period and is signed by the CA (``ca``, default ``directory/ca.pem``)."""
    from cryptography.exceptions import InvalidSignature
    from cryptography.hazmat.primitives import serialization

    x509 = _x509()
    from cryptography.x509.oid import NameOID

    d = Path(directory)
    ca_path = Path(ca) if ca is not None else d / "ca.pem"
    cert_path, key_path = d / f"{identity}.pem", d / f"{identity}.key"
    where = f"TLS identity {identity!r}"
    for p in (ca_path, cert_path):
        if not p.is_file():
            raise SecurityError(f"{where}: {p} does not exist; fix: "
                                + (f"swarmctl certs init {d}" if p == ca_path
                                   else _fix(d, identity)))
    try:
        key = serialization.load_pem_private_key(read_private(key_path), None)
    except PrivateFileError as exc:
        fix = f"chmod 600 {key_path}" if "mode" in str(exc) else _fix(d, identity)
        raise SecurityError(f"{where}: {exc}; fix: {fix}") from None
    except (ValueError, TypeError) as exc:
        raise SecurityError(f"{where}: {key_path} is not an unencrypted PEM private key "
                            f"({exc}); fix: {_fix(d, identity)} --force") from None
    try:
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        ca_cert = x509.load_pem_x509_certificate(ca_path.read_bytes())
    except ValueError as exc:
        raise SecurityError(f"{where}: {cert_path} or {ca_path} is not a PEM certificate "
                            f"({exc})") from None
    cns = [a.value for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
    if cns != [identity]:
        raise SecurityError(f"{where}: {cert_path} is the certificate of {cns}, not of "
                            f"{identity!r}; fix: {_fix(d, identity)} --force")
    t = now or _now()
    if t > cert.not_valid_after_utc:
        raise SecurityError(f"{where}: {cert_path} expired on "
                            f"{cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC; fix: "
                            f"{_fix(d, identity)} --force")
    if t < cert.not_valid_before_utc:
        raise SecurityError(f"{where}: {cert_path} is not valid before "
                            f"{cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC (check this "
                            "host's clock)")
    if t > ca_cert.not_valid_after_utc:
        raise SecurityError(f"{where}: the CA {ca_path} expired on "
                            f"{ca_cert.not_valid_after_utc:%Y-%m-%d}; fix: a new CA "
                            f"(swarmctl certs init {d} --force) and new certificates")
    try:
        cert.verify_directly_issued_by(ca_cert)
    except (ValueError, TypeError, InvalidSignature):
        raise SecurityError(
            f"{where}: {cert_path} is not signed by the CA {ca_path} (issuer "
            f"{cert.issuer.rfc4514_string()!r}); the other hosts will refuse it; fix: issue it "
            f"from this swarm's CA: {_fix(d, identity)} --force") from None
    if key.public_key().public_numbers() != cert.public_key().public_numbers():
        raise SecurityError(f"{where}: {key_path} is not the key of {cert_path}; fix: "
                            f"{_fix(d, identity)} --force")
    return TlsFiles(identity, ca_path, cert_path, key_path)


def tls_inserts(files: TlsFiles) -> list[tuple[str, str]]:
    """``(path, json5)`` pairs for a ``zenoh.Config``: mutual TLS with ``files`` on every
    ``tls/`` endpoint (listen and connect), links closed when the peer's certificate expires."""
    tls = {
        "root_ca_certificate": str(files.ca.resolve()),
        "listen_private_key": str(files.private_key.resolve()),
        "listen_certificate": str(files.certificate.resolve()),
        "connect_private_key": str(files.private_key.resolve()),
        "connect_certificate": str(files.certificate.resolve()),
        "enable_mtls": True,
        "verify_name_on_connect": True,
        "close_link_on_expiration": True,
    }
    return [(f"transport/link/tls/{k}", json.dumps(v)) for k, v in tls.items()]


def certificate_summary(path: str | os.PathLike) -> dict:
    """CN, issuer, SANs and validity of a certificate (``swarmctl certs check``)."""
    x509 = _x509()
    from cryptography.x509.oid import NameOID

    cert = x509.load_pem_x509_certificate(Path(path).read_bytes())
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        hosts = [str(v) for v in san.get_values_for_type(x509.DNSName)] + \
            [str(v) for v in san.get_values_for_type(x509.IPAddress)]
    except x509.ExtensionNotFound:
        hosts = []
    return {"cn": [a.value for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)],
            "issuer": cert.issuer.rfc4514_string(), "hosts": hosts,
            "not_before": cert.not_valid_before_utc.isoformat(),
            "not_after": cert.not_valid_after_utc.isoformat()}
