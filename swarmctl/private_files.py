"""Files holding secrets (passwords, private keys, signing keys): written 0600, checked on load.

Shared by the adapters that keep secrets (bus/credentials.py, bus/tls.py, link/signing.py); each
wraps :class:`PrivateFileError` in its own layer's error with the identity and the fix.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path


class PrivateFileError(Exception):
    """A secret file that is missing, unreadable or readable by group/others (message: why)."""


def private_dir(path: str | os.PathLike) -> Path:
    """Create (if needed) a directory only its owner can enter (0700)."""
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True)
    os.chmod(p, 0o700)
    return p


def write_private(path: str | os.PathLike, data: str | bytes, overwrite: bool = False) -> Path:
    """Write ``data`` to ``path`` with mode 0600 from the first byte (never briefly readable)."""
    p = Path(path)
    if p.exists() and not overwrite:
        raise PrivateFileError(f"{p} already exists; delete it or write elsewhere")
    raw = data.encode() if isinstance(data, str) else bytes(data)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, raw)
    finally:
        os.close(fd)
    os.replace(tmp, p)
    return p


def read_private(path: str | os.PathLike) -> bytes:
    """The content of a secret file; PrivateFileError if missing or open to group/others."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise PrivateFileError(f"{p} does not exist") from None
    except OSError as exc:
        raise PrivateFileError(f"{p} cannot be read: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise PrivateFileError(f"{p} is not a regular file")
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise PrivateFileError(f"{p} has mode {mode:04o}: readable by other users")
    try:
        return p.read_bytes()
    except OSError as exc:
        raise PrivateFileError(f"{p} cannot be read: {exc.strerror}") from None
