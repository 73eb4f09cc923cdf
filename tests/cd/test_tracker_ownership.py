"""The tracker reads this CD's ownership from the store every Nth round or on a notice,
not every round, and never walks a request moved away for longer than N rounds.

Real parts: the SQLite store and the Coordinator's tracker on a virtual clock. The store is
wrapped only to count its ``owned`` queries.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from companion.cd.coordinator import Coordinator
from companion.cd.tracker import OWNED_REREAD_ROUNDS
from companion.store.base import Request, RequestStatus
from companion.store.sqlite import SQLiteRequestStore
from missions.clock import VirtualClock
from missions.geodesy import path_length_m

ROUTE = [(39.7600, -121.6200), (39.7590, -121.6190), (39.7580, -121.6180), (39.7570, -121.6170)]
WALK_S = 10.0  # the coordinator's default ε


class CountingStore:
    """A real store; counts the ownership queries (one IoTDB query each)."""

    def __init__(self, inner: SQLiteRequestStore) -> None:
        self.inner = inner
        self.owned_calls = 0

    def owned(self, **kw: Any) -> Any:
        self.owned_calls += 1
        return self.inner.owned(**kw)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def _setup(
    tmp_path: Path, n: int
) -> tuple[CountingStore, VirtualClock, Coordinator, list[Request]]:
    store = CountingStore(SQLiteRequestStore(tmp_path / "cd.sqlite"))
    clock = VirtualClock(start_s=0.0, wall_offset_s=1.7e9)
    cd = Coordinator(c_id="cd0", planner=None, store=store, clock=clock)  # type: ignore[arg-type]
    reqs = []
    for _ in range(n):
        r = Request(
            r_id=Request.new_id(),
            t_d_s=clock.wall(),
            lambda_d=ROUTE[0],
            s_id="sd0",
            c_id_e="cd0",
            c_id_p="cd0",
            status=RequestStatus.ACTIVE,
            lambda_esc=list(ROUTE),
            len_m=path_length_m(ROUTE),
            lambda_f=ROUTE[0],
            t_f_s=clock.wall(),
            ind=0,
        )
        cd.store_one(r)
        reqs.append(r)
    return store, clock, cd, reqs


def test_ownership_is_read_every_nth_round_not_every_round(tmp_path: Path) -> None:
    store, clock, cd, _ = _setup(tmp_path, 3)
    rounds = 12  # two minutes of rounds at ε = 10 s
    for _ in range(rounds):
        clock.advance(WALK_S)
        assert cd.track_once() == 3  # every request walked every round all the same
    # one read per round before: 12 queries; now rounds 0 and N
    assert store.owned_calls == cd.tracker.owned_reads == -(-rounds // OWNED_REREAD_ROUNDS)
    assert store.owned_calls <= rounds // 4
    assert cd.load()[1] == 3
    store.close()


def test_a_request_moved_away_silently_stops_being_tracked_at_the_next_reread(
    tmp_path: Path,
) -> None:
    """No notice and no write (the evacuee has not moved): only the re-read can drop it."""
    store, clock, cd, reqs = _setup(tmp_path, 3)
    clock.advance(WALK_S)
    assert cd.track_once() == 3  # round 0: reads ownership
    store.reassign([reqs[0].r_id], new_c_id_p="cd1", epoch=2)
    counts = []
    for _ in range(OWNED_REREAD_ROUNDS):
        clock.advance(1.0)  # under ε: nothing to write, so the fence never speaks
        cd.track_once()
        counts.append(cd.load()[1])
    # still counted for rounds 1..N-1, dropped at round N (the re-read), never longer
    assert counts == [3] * (OWNED_REREAD_ROUNDS - 1) + [2]
    store.close()


def test_a_refused_write_or_a_notice_drops_a_moved_request_at_once(tmp_path: Path) -> None:
    store, clock, cd, reqs = _setup(tmp_path, 3)
    clock.advance(WALK_S)
    assert cd.track_once() == 3
    # moved with a write due: the store refuses it (fence) and the tracker lets it go
    store.reassign([reqs[0].r_id], new_c_id_p="cd1", epoch=2)
    clock.advance(WALK_S)
    assert cd.track_once() == 2
    assert cd.load()[1] == 2 and store.owned_calls == 1
    clock.advance(WALK_S)
    assert cd.track_once() == 2 and store.owned_calls == 2  # the refusal asked for a re-read
    # moved with nothing to write, but notified: gone on the next round
    store.reassign([reqs[1].r_id], new_c_id_p="cd1", epoch=3)
    cd.tracker.ownership_changed()
    clock.advance(1.0)
    cd.track_once()
    assert cd.load()[1] == 1 and store.owned_calls == 3
    moved = store.get(reqs[0].r_id)
    assert moved is not None and (moved.c_id_p, moved.epoch) == ("cd1", 2)
    store.close()


def test_a_take_over_is_walked_from_the_next_round(tmp_path: Path) -> None:
    store, clock, cd, reqs = _setup(tmp_path, 2)
    heir = Coordinator(c_id="cd1", planner=None, store=store, clock=clock)  # type: ignore[arg-type]
    clock.advance(WALK_S)
    assert heir.track_once() == 0 and cd.track_once() == 2
    store.reassign([reqs[0].r_id], new_c_id_p="cd1", epoch=2)
    accepted, _ = heir.take_over([reqs[0].r_id], epoch=2)  # the Reassign RPC's notice
    assert accepted == [reqs[0].r_id]
    clock.advance(WALK_S)
    assert heir.track_once() == 1
    walked = store.get(reqs[0].r_id)
    assert walked is not None and walked.t_f_s == clock.wall() and walked.epoch == 2
    store.close()


def test_reread_rounds_must_be_positive() -> None:
    from companion.cd.tracker import Tracker

    with pytest.raises(ValueError, match="owned_reread_rounds"):
        Tracker(
            c_id="cd0",
            store=None,  # type: ignore[arg-type]
            clock=VirtualClock(),
            position_source=None,  # type: ignore[arg-type]
            events=None,  # type: ignore[arg-type]
            stats=None,  # type: ignore[arg-type]
            interval_s=1.0,
            owned_reread_rounds=0,
        )
