"""Group commit of a CD's puts (companion.cd.writer) on a real SQLite store."""

from __future__ import annotations

import math
import sqlite3
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from companion.cd.intake_queue import STOP, IntakeQueue
from companion.cd.writer import GroupWriter
from companion.store.base import Request, RequestStatus, StaleOwner
from companion.store.sqlite import SQLiteRequestStore


def _req(i: int) -> Request:
    return Request(
        r_id=Request.new_id(),
        t_d_s=1.7e9 + i,
        lambda_d=(39.76, -121.62 + 1e-4 * i),
        s_id="sd0",
        c_id_e="cd0",
        c_id_p="cd0",
        status=RequestStatus.PENDING,
    )


class _GatedStore(SQLiteRequestStore):
    """A real SQLite store whose first put_many waits until the test opens the gate."""

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self.gate = threading.Event()

    def put_many(self, reqs: Sequence[Request]) -> None:
        self.gate.wait(30.0)
        super().put_many(reqs)


def _wait_for(cond: Callable[[], bool], timeout_s: float = 30.0) -> None:
    deadline_s = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline_s, "timed out waiting for the writer"
        time.sleep(0.005)


def test_puts_queued_behind_a_slow_write_share_batches_and_all_land(tmp_path: Path) -> None:
    store = _GatedStore(tmp_path / "s.sqlite")
    writer = GroupWriter(store, max_batch=16)
    reqs = [_req(i) for i in range(120)]
    threads = [threading.Thread(target=writer.put, args=(r,)) for r in reqs]
    threads[0].start()
    _wait_for(lambda: writer._flushing)  # the first put holds the store
    for t in threads[1:]:
        t.start()
    _wait_for(lambda: len(writer._queue) == 119)
    store.gate.set()
    for t in threads:
        t.join()
    assert sorted(r.r_id for r in store.list()) == sorted(r.r_id for r in reqs)
    # The first put alone, then the 119 that queued behind it in batches of 16.
    assert writer.batches == 1 + math.ceil(119 / 16)
    store.close()


def test_a_moved_request_is_refused_alone_and_the_rest_land(tmp_path: Path) -> None:
    store = SQLiteRequestStore(tmp_path / "s.sqlite")
    writer = GroupWriter(store)
    reqs = [_req(i) for i in range(5)]
    writer.put_all(reqs)
    store.reassign([reqs[2].r_id], new_c_id_p="cd1", epoch=4)
    routed = [r.copy(status=RequestStatus.ACTIVE, len_m=100.0 + i) for i, r in enumerate(reqs)]
    errors = writer.put_all(routed)
    assert [type(e) for e in errors] == [type(None)] * 2 + [StaleOwner] + [type(None)] * 2
    got = {r.r_id: r for r in store.list()}
    assert got[reqs[2].r_id].c_id_p == "cd1" and got[reqs[2].r_id].status is RequestStatus.PENDING
    assert all(got[r.r_id].status is RequestStatus.ACTIVE for i, r in enumerate(reqs) if i != 2)
    store.close()


def test_a_locked_store_is_retried_until_it_frees(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    store = SQLiteRequestStore(path, busy_timeout_s=0.05)
    retries: list[float] = []
    writer = GroupWriter(store, on_retry=lambda exc, delay_s: retries.append(delay_s))
    holder = sqlite3.connect(path, isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    r = _req(0)
    t = threading.Thread(target=writer.put, args=(r,))
    t.start()
    for _ in range(400):
        if retries:
            break
        t.join(0.05)
    assert retries, "the locked store should have been retried"
    holder.execute("COMMIT")
    holder.close()
    t.join(30)
    assert not t.is_alive() and store.get(r.r_id) is not None
    store.close()


def test_intake_queue_serves_new_detections_before_taken_over_ones_and_drains_before_stop() -> None:
    q = IntakeQueue()
    for i in range(3):
        q.put(f"taken{i}", low=True)
    q.put("new0")
    q.put(STOP)
    q.put("new1")
    got = [q.get() for _ in range(6)]
    assert got == ["new0", "new1", "taken0", "taken1", "taken2", STOP]
    assert q.empty()
    # A steady stream of new detections does not starve the taken-over ones.
    for i in range(3):
        q.put(f"taken{i}", low=True)
    for i in range(12):
        q.put(f"new{i}")
    first = [q.get() for _ in range(8)]
    assert sum(x.startswith("taken") for x in first) == 2 and first[0].startswith("new")


def test_a_refused_write_is_final_and_an_outage_is_paced_on_the_injected_clock(
    tmp_path: Path,
) -> None:
    from missions.clock import VirtualClock

    # A closed store refuses (StoreError, not StoreUnavailable): no retry, the caller hears it.
    closed = SQLiteRequestStore(tmp_path / "c.sqlite")
    closed.close()
    retries: list[float] = []
    writer = GroupWriter(closed, on_retry=lambda exc, delay_s: retries.append(delay_s))
    err = writer.put_all([_req(0)])[0]
    assert err is not None and "closed" in str(err) and retries == []
    # A locked file is an outage: retried with backoff on the virtual clock until it frees.
    path = tmp_path / "s.sqlite"
    store = SQLiteRequestStore(path, busy_timeout_s=0.01)
    holder = sqlite3.connect(path, isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    clock = VirtualClock()

    def on_retry(exc: object, delay_s: float) -> None:
        retries.append(delay_s)
        if len(retries) == 6:
            holder.execute("COMMIT")

    writer = GroupWriter(store, on_retry=on_retry, clock=clock)
    r = _req(1)
    writer.put(r)
    holder.close()
    assert retries == [0.05, 0.1, 0.2, 0.4, 0.8, 1.6]
    assert clock.monotonic() == sum(retries)  # slept on the injected clock, not time.sleep
    assert store.get(r.r_id) is not None
    store.close()
