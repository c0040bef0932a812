"""Vectorised MAVLink 2 framing decodes exactly like pymavlink's own packing."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav
from pymavlink.generator.mavcrc import x25crc

from sim.frames import BatchPacker, MessageSpec, crc_bytes, crc_rows
from sim.telemetry import PACKERS, STREAMS

finite = st.floats(-1e6, 1e6, allow_nan=False, width=32)


@given(st.binary(min_size=0, max_size=300))
def test_scalar_and_vector_crc_match_pymavlink(data):
    assert crc_bytes(data) == x25crc(data).crc
    if data:
        rows = np.frombuffer(data, np.uint8)[None, :]
        expected = x25crc(data + b"\x07").crc
        assert int(crc_rows(rows, 7)[0]) == expected


@settings(max_examples=50)
@given(st.lists(st.tuples(st.integers(1, 255), st.integers(0, 255), finite, finite, finite,
                          finite, st.integers(0, 2**32 - 1)), min_size=1, max_size=20))
def test_local_position_batches_decode(rows):
    packer = BatchPacker(MessageSpec.of(mav.MAVLink_local_position_ned_message))
    p = packer.payload(len(rows))
    sysids = np.array([r[0] for r in rows])
    seqs = np.array([r[1] for r in rows])
    p["x"], p["y"], p["z"], p["vx"] = (np.array([r[k] for r in rows]) for k in (2, 3, 4, 5))
    p["time_boot_ms"] = [r[6] for r in rows]
    parser = mav.MAVLink(None)
    msgs = parser.parse_buffer(b"".join(packer.frames(p, sysids, seqs)))
    assert len(msgs) == len(rows)
    for msg, row in zip(msgs, rows, strict=True):
        assert msg.get_type() == "LOCAL_POSITION_NED"
        assert (msg.get_srcSystem(), msg.get_seq(), msg.get_srcComponent()) == (row[0], row[1], 1)
        assert msg.x == np.float32(row[2]) and msg.vx == np.float32(row[5])
        assert msg.time_boot_ms == row[6]


def test_every_stream_packs_a_decodable_frame():
    parser = mav.MAVLink(None)
    for stream, packer in zip(STREAMS, PACKERS, strict=True):
        frames = packer.frames(packer.payload(3), np.array([1, 2, 3]), np.array([0, 1, 2]))
        msgs = parser.parse_buffer(b"".join(frames))
        assert [m.get_type() for m in msgs] == [stream.name] * 3
