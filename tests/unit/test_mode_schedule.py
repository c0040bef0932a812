"""ModeSchedule: modes ordered by (epoch, seq), switched on their tick; implausible ones refused."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from swarmctl.bus.codec import Command, ModeCommand
from swarmctl.control import ModeSchedule

Z = ((0.0, 0.0), (0.0, 0.0))


def mode(seq: int, at: float, epoch: int = 1000, name: str = "m") -> ModeCommand:
    return ModeCommand(seq, at, at, name, Command.FLY, Z, (0.0, 0.0), epoch)


def test_a_restarted_gcs_is_obeyed_though_its_numbers_start_again() -> None:
    s = ModeSchedule(mode(0, 0.0, epoch=0, name="zero"))
    assert s.offer(mode(40, 10.0, epoch=1000, name="old")) and s.at_tick(10.0)
    assert not s.offer(mode(3, 11.0, epoch=1000))  # an old number of the same GCS: replay
    assert s.offer(mode(1, 12.0, epoch=1100, name="new"))  # the restarted GCS
    assert not s.offer(mode(41, 12.5, epoch=1000))  # the dead GCS's generation is over
    assert s.at_tick(12.0) and s.active.name == "new"


def test_a_newer_epoch_drops_the_older_epochs_pending_modes() -> None:
    s = ModeSchedule(mode(0, 0.0, epoch=0))
    s.offer(mode(5, 20.0, epoch=1000, name="late-old"))
    s.offer(mode(1, 15.0, epoch=1100, name="new"))
    assert s.at_tick(25.0) and s.active.name == "new" and s.pending == []


def test_implausible_modes_are_named() -> None:
    s = ModeSchedule(mode(0, 0.0, epoch=1000))
    now = 2000.0
    assert s.implausible(mode(1, now + 0.3), now) is None
    assert "jumps" in s.implausible(mode(2**32 - 1, now + 0.3), now)
    assert "ahead" in s.implausible(mode(1, now + 1e6), now)
    assert "future" in s.implausible(mode(1, now, epoch=int(now) + 3600), now)


@given(st.lists(st.tuples(st.integers(0, 3), st.integers(1, 50), st.floats(0, 9.5)),
                min_size=1, max_size=30),
       st.permutations(range(30)))
def test_every_order_of_arrival_gives_the_same_active_mode(modes, order) -> None:
    """Agents receive the same modes in different orders: on a tick by which all of them are
    due they agree (the newest by epoch, then seq)."""
    made = [mode(seq, at, epoch=1000 + e) for e, seq, at in modes]
    arrival = [made[i] for i in order if i < len(made)]
    a, b = ModeSchedule(mode(0, 0.0, epoch=0)), ModeSchedule(mode(0, 0.0, epoch=0))
    for m in made:
        a.offer(m)
    for m in arrival:
        b.offer(m)
    a.at_tick(10.0)
    b.at_tick(10.0)
    newest = max(made, key=lambda m: (m.epoch, m.seq))
    assert (a.active.epoch, a.active.seq) == (b.active.epoch, b.active.seq) == (
        newest.epoch, newest.seq)
