"""MAVLink 2 signing on the vehicle's side, as ArduPilot does it (libraries/GCS_MAVLink/
GCS_Signing.cpp and the C library's ``mavlink_signature_check``). Pure: frame bytes in, a verdict
out; no sockets, no pymavlink (the server signs what it sends by setting its pymavlink
``MAVLink.signing`` fields: secret_key, sign_outgoing, link_id, timestamp).

The rules, per vehicle (one key shared by its links, one replay state per stream):

* A frame is accepted if it is MAVLink 2, signed, its signature (first 48 bits of
  SHA-256(key + frame up to the timestamp)) verifies, and its timestamp is newer than the last
  accepted on its stream (link id, system id, component id); a new stream may lag the vehicle's
  signing clock by at most one minute. The signature is checked before the timestamp is stored,
  so a forged frame cannot advance a stream.
* Unsigned frames are accepted only for RADIO_STATUS (109) and RADIO (166): a telemetry radio
  inserts these itself and cannot sign; they only report link quality and drive flow control.
  Everything else unsigned (COMMAND_LONG, SET_MODE, setpoints, MAVLink 1) is dropped, counted.
* A trusted channel accepts everything (ArduPilot: channel 0, USB): it is how a key is set,
  changed or removed without knowing the old one. SETUP_SIGNING (256) is honoured from a trusted
  channel, or correctly signed with the current key; a key and timestamp of all zeros disables
  signing. ArduPilot starts a (re)loaded key a minute after its last saved timestamp so that no
  frame recorded before a restart can be replayed.
* What the vehicle sends is signed with its key: the SIGNED incompatibility flag (covered by the
  CRC), then link id, timestamp and signature (:func:`sign`); the vehicle's timestamps only
  grow, at least one per frame and never behind the wall clock (:meth:`VehicleSigning.stamp`).

Key files (the only I/O here, :func:`read_key_file`) hold one passphrase line; the key is its
SHA-256, as MAVProxy (``signing setup/key PASSPHRASE``), Mission Planner and QGroundControl
derive it, so one file serves the emulator, the agent and those tools.
"""

from __future__ import annotations

import enum
import hashlib
import os
import re
import stat
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path

EPOCH_2015 = 1420070400
NEW_STREAM_WINDOW = 60 * 100_000  # one minute in 10 us units
ACCEPT_UNSIGNED = frozenset({109, 166})  # RADIO_STATUS, RADIO (ArduPilot's accept_list)
SETUP_SIGNING = 256
_HEADER = struct.Struct("<BBBBBBBHB")  # magic len incompat compat seq sysid compid msgid(24 bit)
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13  # link id (1), timestamp (6), signature (6)
_PASSPHRASE = re.compile(r"^[\x21-\x7e]{16,200}$")  # printable ASCII, no spaces (MAVProxy args)


class Verdict(enum.Enum):
    SIGNED = "signed"                  # accepted: a valid signature, a fresh timestamp
    UNSIGNED_ALLOWED = "unsigned ok"   # accepted: no key, a trusted channel, or the accept list
    UNSIGNED = "unsigned"              # dropped: no (valid) signature block, or MAVLink 1
    BAD_SIGNATURE = "bad signature"    # dropped
    REPLAY = "replay"                  # dropped: not newer than its stream's last timestamp
    OLD_STREAM = "old stream"          # dropped: a new stream more than a minute behind
    MALFORMED = "malformed"            # dropped: not a whole MAVLink frame

    @property
    def accepted(self) -> bool:
        return self in (Verdict.SIGNED, Verdict.UNSIGNED_ALLOWED)


def signing_timestamp(unix_time: float) -> int:
    return max(0, int((unix_time - EPOCH_2015) * 100_000))


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte signing key of a passphrase (SHA-256, as MAVProxy/Mission Planner/QGC)."""
    return hashlib.sha256(passphrase.encode("ascii")).digest()


class KeyFileError(ValueError):
    """A key file that is missing, open to other users or malformed (message: why; fix)."""


def read_key_file(path: str | os.PathLike) -> bytes:
    """The key of a key file: one passphrase line (16-200 printable ASCII characters, no
    spaces) in a regular file that only its owner can read (mode 0600)."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise KeyFileError(f"{p} does not exist; give the key file the agent uses "
                           "(e.g. <run>/security/mavlink/vehicle-<sysid>.key)") from None
    except OSError as exc:
        raise KeyFileError(f"{p} cannot be read ({exc.strerror}); check the path") from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f"{p} is not a regular file; give the key file itself")
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise KeyFileError(f"{p} has mode {mode:04o}: readable by other users; "
                           f"run chmod 600 {p}")
    try:
        lines = [ln.strip() for ln in p.read_bytes().decode("ascii").splitlines() if ln.strip()]
    except (OSError, UnicodeDecodeError):
        lines = []
    if len(lines) != 1 or not _PASSPHRASE.match(lines[0]):
        raise KeyFileError(f"{p} is malformed: it must hold one passphrase line (16-200 "
                           "printable ASCII characters, no spaces); write a new one")
    return key_from_passphrase(lines[0])


def sign(frame: bytes, key: bytes, link_id: int, timestamp: int) -> bytes:
    """A whole MAVLink 2 frame whose incompatibility flags already carry IFLAG_SIGNED (the CRC
    covers them) -> the frame with its signature block: link id, timestamp, and the first 48
    bits of SHA-256(key + frame + link id + timestamp)."""
    tail = bytes((link_id & 0xFF,)) + (timestamp & 0xFFFFFFFFFFFF).to_bytes(6, "little")
    return frame + tail + hashlib.sha256(key + frame + tail).digest()[:6]


@dataclass(frozen=True)
class Frame:
    """The header fields of one MAVLink frame that signing needs."""

    version: int
    msgid: int
    sysid: int
    compid: int
    signed: bool
    link_id: int = 0
    timestamp: int = 0


def parse(frame: bytes) -> Frame | None:
    """Header of one whole frame (MAVLink 1 or 2), None if the length does not add up."""
    if len(frame) >= 8 and frame[0] == 0xFE and len(frame) == 8 + frame[1]:
        return Frame(1, frame[5], frame[3], frame[4], False)
    if len(frame) < 12 or frame[0] != 0xFD:
        return None
    magic, plen, incompat, _compat, _seq, sysid, compid, mid_lo, mid_hi = _HEADER.unpack_from(
        frame)
    signed = bool(incompat & 0x01)
    if len(frame) != 12 + plen + (13 if signed else 0):
        return None
    msgid = mid_lo | mid_hi << 16
    if not signed:
        return Frame(2, msgid, sysid, compid, False)
    tlow, thigh = struct.unpack_from("<IH", frame, len(frame) - 12)
    return Frame(2, msgid, sysid, compid, True, frame[-13], tlow | thigh << 32)


@dataclass
class VehicleSigning:
    """One vehicle's signing state. ``key`` None: signing off (everything accepted)."""

    key: bytes | None = None
    timestamp: int = 0  # the vehicle's signing clock (10 us since 2015), also what it signs with
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.key is not None and len(self.key) != 32:
            raise ValueError("a MAVLink signing key is 32 bytes")
        if self.key is not None and not self.timestamp:
            self.timestamp = signing_timestamp(time.time())

    @property
    def enabled(self) -> bool:
        return self.key is not None

    def tick(self, unix_time: float) -> None:
        """Advance the signing clock to the wall clock (ArduPilot: on GPS time)."""
        self.timestamp = max(self.timestamp, signing_timestamp(unix_time))

    def stamp(self, now: int) -> int:
        """The timestamp of the next frame this vehicle sends (`now`: the wall clock in signing
        units): one more than the last, and never behind the wall clock, so that every
        receiver's stream of this vehicle only moves forward."""
        self.timestamp = max(self.timestamp + 1, now)
        return self.timestamp

    def check(self, frame: bytes, trusted: bool = False) -> Verdict:
        """The verdict on one received frame (and count it by verdict)."""
        v = self._check(frame, trusted)
        self.counts[v.value] = self.counts.get(v.value, 0) + 1
        return v

    def _check(self, frame: bytes, trusted: bool) -> Verdict:
        h = parse(frame)
        if h is None:
            return Verdict.MALFORMED
        if self.key is None:
            return Verdict.UNSIGNED_ALLOWED
        verdict = self._verify(frame, h) if h.signed else Verdict.UNSIGNED
        if verdict is Verdict.SIGNED:
            return verdict
        if trusted or h.msgid in ACCEPT_UNSIGNED:
            return Verdict.UNSIGNED_ALLOWED  # ArduPilot: accept_unsigned_callback
        return verdict

    def _verify(self, frame: bytes, h: Frame) -> Verdict:
        digest = hashlib.sha256(self.key + frame[:-6]).digest()[:6]
        if digest != frame[-6:]:
            return Verdict.BAD_SIGNATURE
        stream = (h.link_id, h.sysid, h.compid)
        last = self.streams.get(stream)
        if last is not None and h.timestamp <= last:
            return Verdict.REPLAY
        if last is None and h.timestamp + NEW_STREAM_WINDOW < self.timestamp:
            return Verdict.OLD_STREAM
        self.streams[stream] = h.timestamp
        self.timestamp = max(self.timestamp, h.timestamp)
        return Verdict.SIGNED

    def setup_signing(self, secret_key: bytes, initial_timestamp: int, verdict: Verdict,
                      trusted: bool) -> bool:
        """Apply a SETUP_SIGNING whose frame got ``verdict``: only from a trusted channel or
        signed with the current key (a new key must never come from an unproven sender).
        All zeros (key and timestamp) turns signing off. Returns whether it was applied."""
        if not (trusted or verdict is Verdict.SIGNED or self.key is None):
            return False
        if len(secret_key) != 32:
            return False
        if not any(secret_key) and initial_timestamp == 0:
            self.key = None
            self.streams.clear()
            return True
        self.key = bytes(secret_key)
        self.timestamp = max(self.timestamp, int(initial_timestamp))
        self.streams.clear()
        return True
