"""MAVLink 2 signing keys: one per vehicle, kept in a file only its owner can read.

The MAVLink 2 signing scheme (mavlink.io "Message signing"): each signed frame carries a link
id, a 48-bit timestamp in 10 µs units since 2015-01-01 00:00 UTC and the first 48 bits of
SHA-256(secret key + frame + link id + timestamp). A receiver rejects a bad signature and,
per (link id, system id, component id) stream, any timestamp not newer than the last it
accepted (replay), and a new stream whose timestamp is more than a minute behind its own clock.

The 32-byte secret key is SHA-256 of a passphrase, as MAVProxy (``signing setup/key
PASSPHRASE``), Mission Planner and QGroundControl derive it; a key file holds the passphrase
(one line), so the same file works with those tools: ``signing key $(cat vehicle-3.key)``.
No pymavlink here (link/vehicle.py applies the key).
"""

from __future__ import annotations

import hashlib
import os
import re
import secrets
import time
from pathlib import Path

from swarmctl.link.errors import SigningError
from swarmctl.private_files import PrivateFileError, private_dir, read_private, write_private

EPOCH_2015 = 1420070400  # 2015-01-01 00:00:00 UTC, the signing timestamp's epoch
_PASSPHRASE = re.compile(r"^[\x21-\x7e]{16,200}$")  # printable ASCII, no spaces (MAVProxy args)


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte signing key of a passphrase (SHA-256, as MAVProxy/Mission Planner/QGC)."""
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def signing_timestamp(unix_time: float | None = None) -> int:
    """Now (or ``unix_time``) in the signing timestamp's units: 10 µs since 2015-01-01."""
    t = time.time() if unix_time is None else unix_time
    return max(0, int((t - EPOCH_2015) * 100_000))


def write_key(path: str | os.PathLike, passphrase: str | None = None,
              overwrite: bool = False) -> Path:
    """Write a key file (mode 0600): ``passphrase`` or a new random one (256 bits)."""
    phrase = passphrase if passphrase is not None else secrets.token_urlsafe(32)
    if not _PASSPHRASE.match(phrase):
        raise SigningError("a signing passphrase must be 16-200 printable ASCII characters "
                           "without spaces")
    try:
        return write_private(path, phrase + "\n", overwrite)
    except PrivateFileError as exc:
        raise SigningError(f"signing key: {exc}") from None


def create_vehicle_keys(directory: str | os.PathLike, sysids, overwrite: bool = False
                        ) -> dict[int, Path]:
    """One key file per vehicle, ``vehicle-<sysid>.key`` (0600), in a 0700 directory.

    One key per vehicle rather than per swarm: a leaked key file then exposes one vehicle, and
    a signed frame recorded on one vehicle's link never verifies on another's.
    """
    d = private_dir(directory)
    return {int(i): write_key(d / f"vehicle-{int(i)}.key", overwrite=overwrite) for i in sysids}


def load_key(path: str | os.PathLike, sysid: int | None = None) -> bytes:
    """The 32-byte key of a key file; SigningError naming the vehicle, the file and the fix."""
    p = Path(path)
    who = f"vehicle {sysid}" if sysid is not None else "vehicle link"
    try:
        raw = read_private(p)
    except PrivateFileError as exc:
        msg = str(exc)
        fix = (f"run `chmod 600 {p}`" if "mode" in msg else
               "use the key the launcher wrote for this run (<run>/security/mavlink/"
               "vehicle-<id>.key) or create one with swarmctl.link.signing.write_key")
        raise SigningError(f"{who}: signing key {msg}; fix: {fix}") from None
    try:
        lines = [ln.strip() for ln in raw.decode("ascii").splitlines() if ln.strip()]
    except UnicodeDecodeError:
        lines = []
    if len(lines) != 1 or not _PASSPHRASE.match(lines[0]):
        raise SigningError(f"{who}: signing key {p} is malformed: it must hold one passphrase "
                           "line (16-200 printable ASCII characters, no spaces); fix: write a "
                           "new one with swarmctl.link.signing.write_key and give the vehicle "
                           "the same")
    return key_from_passphrase(lines[0])
