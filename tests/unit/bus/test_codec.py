"""Codecs: round trips over the input space, and every kind of bad payload rejected and counted."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmctl.bus.codec import (
    MAGIC,
    VERSION,
    AgentCommand,
    AgentState,
    AgentStatus,
    Command,
    ModeCommand,
    Phase,
    Reply,
    Request,
    RequestKind,
    decode,
    decode_mode,
    decode_state,
    encode,
)
from swarmctl.bus.errors import DecodeError
from swarmctl.bus.neighbours import NeighbourStates

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
u16 = st.integers(1, 65535)
u32 = st.integers(0, 2**32 - 1)
text = st.text(max_size=40)
vec3 = st.tuples(finite, finite, finite)
f32 = st.floats(-1e3, 1e3, width=32)


@st.composite
def modes(draw) -> ModeCommand:
    m = draw(st.sampled_from([2, 3]))
    T = tuple(tuple(draw(finite) for _ in range(m)) for _ in range(m))
    t = tuple(draw(finite) for _ in range(m))
    cmd = draw(st.sampled_from([Command.FLY, Command.HOLD, Command.LAND]))
    return ModeCommand(draw(u32), draw(finite), draw(finite), draw(text), cmd, T, t)


states = st.builds(AgentState, u16, u32, finite, vec3, vec3, st.integers(0, 63))
statuses = st.builds(
    AgentStatus, u16, u32, finite, st.sampled_from(list(Phase)), u32, u32, u32, u32, u32, u32,
    u32, f32, f32, st.lists(u16, max_size=10).map(tuple), text, u32,
    f32 | st.just(float("inf")), st.tuples(u32, u32, u32, u32, u32))
requests = st.builds(Request, u32, finite, st.sampled_from(list(RequestKind)), text,
                     st.lists(st.tuples(text, finite), max_size=5).map(tuple))
replies = st.builds(Reply, u32, finite, st.booleans(), text, st.none() | modes())
commands = st.builds(AgentCommand, u32, finite, st.sampled_from(list(Command)),
                     st.integers(0, 65535))
messages = st.one_of(states, modes(), statuses, requests, replies, commands)


@settings(max_examples=60, deadline=None)
@given(messages)
def test_every_message_round_trips(msg) -> None:
    assert decode(encode(msg)) == msg


def test_state_is_compact() -> None:
    assert len(encode(AgentState(1, 1, 0.0, (0, 0, 0), (0, 0, 0)))) == 68


@settings(max_examples=60, deadline=None)
@given(messages, st.data())
def test_truncated_or_padded_payloads_are_rejected(msg, data) -> None:
    raw = encode(msg)
    cut = data.draw(st.integers(0, len(raw) - 1))
    with pytest.raises(DecodeError):
        decode(raw[:cut])
    with pytest.raises(DecodeError):
        decode(raw + b"\x00")


@given(st.binary(max_size=200))
def test_arbitrary_bytes_never_crash_the_decoder(raw: bytes) -> None:
    try:
        decode(raw)
    except DecodeError:
        pass


def test_foreign_version_type_and_wrong_kind() -> None:
    raw = bytearray(encode(AgentState(1, 1, 0.0, (0, 0, 0), (0, 0, 0))))
    with pytest.raises(DecodeError, match="bad magic"):
        decode(b"XX" + bytes(raw[2:]))
    raw[2] = VERSION + 1
    with pytest.raises(DecodeError, match="version"):
        decode_state(bytes(raw))
    with pytest.raises(DecodeError, match="unknown message type"):
        decode(MAGIC + bytes([VERSION, 99]))
    mode = encode(ModeCommand(1, 0.0, 0.0, "x", Command.FLY, ((0, 0), (0, 0)), (0, 0)))
    with pytest.raises(DecodeError, match="expected a STATE"):
        decode_state(mode + b"\x00" * (68 - len(mode)) if len(mode) < 68 else mode[:68])
    with pytest.raises(DecodeError):
        decode_mode(encode(AgentState(1, 1, 0.0, (0, 0, 0), (0, 0, 0))))


def test_huge_finite_numbers_are_kept() -> None:  # a sum of them overflows: check one by one
    big = AgentState(1, 0, 0.0, (0.0, 0.0, 8.9e307), (0.0, 0.0, 8.9e307))
    assert decode_state(encode(big)) == big


def test_non_finite_numbers_are_rejected() -> None:
    good = encode(AgentState(1, 1, 0.0, (0, 0, 0), (0, 0, 0)))
    bad = good[:20] + struct.pack("<d", float("nan")) + good[28:]
    with pytest.raises(DecodeError, match="non-finite"):
        decode_state(bad)
    m = encode(ModeCommand(1, 0.0, 0.0, "x", Command.FLY, ((0, 0), (0, 0)), (0, 0)))
    with pytest.raises(DecodeError, match="non-finite"):
        decode_mode(m[:-8] + struct.pack("<d", float("inf")))


def test_exit_is_not_a_mode_command() -> None:
    raw = bytearray(encode(ModeCommand(1, 0.0, 0.0, "x", Command.FLY, ((0, 0), (0, 0)), (0, 0))))
    raw[4 + 24] = int(Command.EXIT)  # command byte after seq u32, epoch u32, issued, activate_at
    with pytest.raises(DecodeError, match="EXIT"):
        decode_mode(bytes(raw))


def test_neighbour_store_counts_drops_and_keeps_the_newest() -> None:
    ns = NeighbourStates([2, 5])
    ns.offer(0, b"garbage")
    ns.offer(0, encode(AgentState(3, 1, 10.0, (1, 1, 1), (0, 0, 0))))  # wrong sender for the key
    ns.offer(1, encode(AgentState(5, 2, 10.0, (1, 2, 3), (0, 0, 0))))
    ns.offer(1, encode(AgentState(5, 1, 9.0, (9, 9, 9), (0, 0, 0))))  # older: ignored
    assert ns.drops.total == 2
    assert ns.slots[0] is None
    assert ns.slots[1][0].position == (1.0, 2.0, 3.0)
    assert ns.received == [0, 1]
    assert not ns.complete.is_set() and not ns.wait_fresh(10.0, 0.01)  # neighbour 2 missing
    ns.offer(0, encode(AgentState(2, 3, 10.0, (0, 0, 0), (0, 0, 0))))
    assert ns.complete.is_set() and ns.wait_fresh(10.0, 0.0)
    assert not ns.wait_fresh(10.5, 0.01)  # nothing sampled at or after 10.5 yet


def test_future_dated_states_are_dropped_and_sequence_gaps_counted() -> None:
    import time

    ns = NeighbourStates([4], max_ahead=1.0)
    now = time.time()
    ns.offer(0, encode(AgentState(4, 1, now, (1, 1, 1), (0, 0, 0))))
    ns.offer(0, encode(AgentState(4, 2, now + 1e6, (9, 9, 9), (0, 0, 0))))  # forged stamp
    assert ns.slots[0][0].position == (1.0, 1.0, 1.0) and ns.drops.total == 1
    assert "in the future" in next(iter(ns.drops.reasons))
    ns.offer(0, encode(AgentState(4, 7, now + 0.01, (2, 2, 2), (0, 0, 0))))  # 2..6 not kept
    assert ns.slots[0][0].position == (2.0, 2.0, 2.0) and ns.missed == 5
    ns.offer(0, encode(AgentState(4, 1, now + 0.02, (3, 3, 3), (0, 0, 0))))  # it restarted
    assert ns.slots[0][0].seq == 1 and ns.missed == 5


def test_a_status_carries_the_vehicle_links_refusals_by_kind() -> None:
    from swarmctl.bus.codec import LINK_DROP_KINDS

    s = AgentStatus(3, 1, 1.0, Phase.FLYING, 0, 0, 0, 0, 0, 0, 0, 0.0, 0.0,
                    link_drops=(7, 0, 12, 0, 1))
    back = decode(encode(s))
    assert back.link_drops == (7, 0, 12, 0, 1)
    assert back.link_drop_counts == {"spoofed": 7, "badsig": 12, "bad": 1}
    assert LINK_DROP_KINDS == ("spoofed", "unsigned", "badsig", "foreign", "bad")
    with pytest.raises(ValueError, match="5 counts"):
        encode(AgentStatus(3, 1, 1.0, Phase.FLYING, 0, 0, 0, 0, 0, 0, 0, 0.0, 0.0,
                           link_drops=(1, 2)))
