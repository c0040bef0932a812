"""MAVLink 2 framing for many vehicles at once.

pymavlink packs one message at a time and computes the X.25 CRC (CRC-16/MCRF4XX) in pure Python,
~5-8 us a message. Telemetry for N vehicles is the same message with N different payloads, so we
fill one numpy record array (N rows, the message's wire layout), compute the N CRCs together with a
table-driven loop over byte columns, and slice the result into N datagrams. Payloads are not
truncated (MAVLink 2 allows that; every receiver must accept full-length payloads).
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass

import numpy as np

STX_V2 = 0xFD
HEADER_LEN = 10  # STX, len, incompat, compat, seq, sysid, compid, msgid(3)


def _crc_table() -> np.ndarray:
    table = np.zeros(256, dtype=np.uint16)
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
        table[byte] = crc
    return table


CRC_TABLE = _crc_table()
_CRC_LIST = [int(c) for c in CRC_TABLE]


def crc_bytes(data: bytes, crc: int = 0xFFFF) -> int:
    """X.25 CRC of one buffer (the scalar path, for single messages)."""
    table = _CRC_LIST
    for b in data:
        crc = (crc >> 8) ^ table[(crc ^ b) & 0xFF]
    return crc


def crc_rows(rows: np.ndarray, extra: int) -> np.ndarray:
    """X.25 CRC of every row of a (N, L) uint8 array, then of the message's crc_extra byte."""
    crc = np.full(rows.shape[0], 0xFFFF, dtype=np.uint16)
    table = CRC_TABLE
    for k in range(rows.shape[1]):
        crc = (crc >> 8) ^ table[(crc ^ rows[:, k]) & 0xFF]
    return (crc >> 8) ^ table[(crc ^ extra) & 0xFF]


_TOKEN = re.compile(r"(\d*)([a-zA-Z])")
_NUMPY = {"b": "i1", "B": "u1", "h": "<i2", "H": "<u2", "i": "<i4", "I": "<u4", "q": "<i8",
          "Q": "<u8", "f": "<f4", "d": "<f8", "c": "S1", "s": "S"}


def payload_dtype(fmt: str, names: list[str]) -> np.dtype:
    """numpy dtype with the wire layout of a pymavlink struct format, fields named in wire order."""
    fields = []
    tokens = _TOKEN.findall(fmt.lstrip("<"))
    if len(tokens) != len(names):
        raise ValueError(f"format {fmt!r} has {len(tokens)} fields, expected {len(names)}")
    for (count, code), name in zip(tokens, names, strict=True):
        if code == "s":
            fields.append((name, f"S{count or 1}"))
        elif count and int(count) > 1:
            fields.append((name, _NUMPY[code], (int(count),)))
        else:
            fields.append((name, _NUMPY[code]))
    dtype = np.dtype(fields)
    assert dtype.itemsize == struct.calcsize(fmt), fmt
    return dtype


@dataclass(frozen=True)
class MessageSpec:
    """Wire facts of one MAVLink message, taken from pymavlink's generated class."""

    msgid: int
    name: str
    crc_extra: int
    dtype: np.dtype

    @classmethod
    def of(cls, message_class) -> MessageSpec:
        return cls(
            msgid=message_class.id,
            name=message_class.msgname,
            crc_extra=message_class.crc_extra,
            dtype=payload_dtype(message_class.unpacker.format,
                                list(message_class.ordered_fieldnames)),
        )


class BatchPacker:
    """Packs one message type for many vehicles: fill `payload(n)`, then `frames(...)`."""

    def __init__(self, spec: MessageSpec) -> None:
        self.spec = spec
        plen = spec.dtype.itemsize
        self.frame_len = HEADER_LEN + plen + 2
        self._plen = plen
        self._header_dtype = np.dtype([("stx", "u1"), ("len", "u1"), ("inc", "u1"), ("cmp", "u1"),
                                       ("seq", "u1"), ("sys", "u1"), ("comp", "u1"),
                                       ("msgid", "u1", (3,))])

    def payload(self, n: int) -> np.ndarray:
        """A zeroed record array of n payloads to fill field by field."""
        return np.zeros(n, dtype=self.spec.dtype)

    def frames(self, payload: np.ndarray, sysids: np.ndarray, seqs: np.ndarray,
               compid: int = 1, incompat: np.ndarray | None = None) -> list[bytes]:
        """One complete MAVLink 2 frame per row; seqs are the link's sequence numbers (mod 256).
        `incompat`: per row incompatibility flags (1 = signed: the caller appends the signature
        block, sim.signing.sign; the flag is covered by the CRC, so it is set here)."""
        n = payload.shape[0]
        buf = np.empty((n, self.frame_len), dtype=np.uint8)
        head = buf[:, :HEADER_LEN].copy().view(self._header_dtype).reshape(n)
        head["stx"] = STX_V2
        head["len"] = self._plen
        head["inc"] = 0 if incompat is None else incompat.astype(np.uint8)
        head["cmp"] = 0
        head["seq"] = seqs.astype(np.uint8)
        head["sys"] = sysids.astype(np.uint8)
        head["comp"] = compid
        mid = self.spec.msgid
        head["msgid"] = (mid & 0xFF, (mid >> 8) & 0xFF, (mid >> 16) & 0xFF)
        buf[:, :HEADER_LEN] = head.view(np.uint8).reshape(n, HEADER_LEN)
        buf[:, HEADER_LEN:HEADER_LEN + self._plen] = payload.view(np.uint8).reshape(n, self._plen)
        crc = crc_rows(buf[:, 1:HEADER_LEN + self._plen], self.spec.crc_extra)
        buf[:, -2] = crc & 0xFF
        buf[:, -1] = crc >> 8
        raw = buf.tobytes()
        step = self.frame_len
        return [raw[k:k + step] for k in range(0, n * step, step)]
