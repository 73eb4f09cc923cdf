"""BufferedStore: a real store goes away mid-run; every write lands once it is back."""

from __future__ import annotations

import sqlite3
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from store_helpers import T0, fresh_database, make_request

from companion.store.base import RequestStatus, StaleOwner, StoreError
from companion.store.buffered import BufferedStore, BufferFull, QueuedWrite
from companion.store.iotdb import IoTDBRequestStore
from companion.store.sqlite import SQLiteRequestStore
from missions.clock import SystemClock, VirtualClock
from sitl.iotdb import IoTDBCluster, free_port_offset, is_assembled, start_single

# -- SQLite: another process holds the file's lock (a real outage mode of an embedded store) ---


class FileLock:
    """Holds an exclusive SQLite lock on ``path`` from a separate connection."""

    def __init__(self, path: Path) -> None:
        self.conn = sqlite3.connect(path, isolation_level=None)

    def __enter__(self) -> FileLock:
        self.conn.execute("BEGIN EXCLUSIVE")
        return self

    def __exit__(self, *exc: object) -> None:
        self.conn.execute("ROLLBACK")
        self.conn.close()


def test_sqlite_outage_buffers_in_order_and_loses_nothing(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    clock = VirtualClock()
    store = BufferedStore(SQLiteRequestStore(path, busy_timeout_s=0.05), clock=clock, retry_s=2.0)
    before = [make_request(i, status=RequestStatus.ACTIVE) for i in range(5)]
    for r in before:
        store.put(r)
    assert store.pending == 0
    during = [make_request(10 + i, status=RequestStatus.ACTIVE) for i in range(5)]
    with FileLock(path):
        for r in during:
            store.put(r)
        # Order matters: an update, a move, then an update under the new epoch.
        r0 = before[0]
        store.update_progress(
            r0.r_id,
            lambda_f=r0.lambda_esc[1],
            t_f_s=T0 + 10,
            ind=1,
            status=RequestStatus.ACTIVE,
            epoch=0,
        )
        store.reassign([r0.r_id], new_c_id_p="cd-7", epoch=3)
        store.update_progress(
            r0.r_id,
            lambda_f=r0.lambda_esc[2],
            t_f_s=T0 + 20,
            ind=2,
            status=RequestStatus.ACTIVE,
            epoch=3,
        )
        assert store.pending == 5 + 3
        assert store.outages == 1
        # Reads fall back to the local view, which already has the buffered writes.
        assert {r.r_id for r in store.list()} == {r.r_id for r in before + during}
        got = store.get(r0.r_id)
        assert got is not None and (got.c_id_p, got.epoch, got.ind) == ("cd-7", 3, 2)
        many = store.get_many([r0.r_id, during[2].r_id])
        assert set(many) == {r0.r_id, during[2].r_id} and many[r0.r_id] == got
        assert [r.r_id for r in store.list(c_id_p="cd-7")] == [r0.r_id]
        # A stale write the local view can judge is refused at once, not queued.
        with pytest.raises(StaleOwner):
            store.update_progress(
                r0.r_id,
                lambda_f=(0.0, 0.0),
                t_f_s=T0 + 30,
                ind=3,
                status=RequestStatus.ACTIVE,
                epoch=0,
            )
        clock.advance(5.0)
        assert store.flush() == 8  # still locked: nothing lands, nothing is dropped
    assert store.flush() == 8  # retry_s has not passed since the failed attempt
    clock.advance(2.5)
    assert store.flush() == 0
    assert store.rejected == []
    fresh = SQLiteRequestStore(path)
    assert {r.r_id for r in fresh.list()} == {r.r_id for r in before + during}
    got = fresh.get(before[0].r_id)
    assert got is not None and (got.c_id_p, got.epoch, got.ind) == ("cd-7", 3, 2)
    assert [(h.epoch, h.ind) for h in fresh.history(before[0].r_id)] == [(0, 1), (3, 2)]
    fresh.close()
    store.close()


def test_replayed_write_refused_by_store_is_reported(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    clock = VirtualClock()
    seen: list[tuple[QueuedWrite, StoreError]] = []
    store = BufferedStore(
        SQLiteRequestStore(path, busy_timeout_s=0.05),
        clock=clock,
        retry_s=1.0,
        on_rejected=lambda w, e: seen.append((w, e)),
    )
    r = make_request(1, status=RequestStatus.ACTIVE)
    store.put(r)
    other = make_request(2)
    with FileLock(path) as lock:
        store.update_progress(
            r.r_id,
            lambda_f=(39.7, -121.6),
            t_f_s=T0 + 1,
            ind=1,
            status=RequestStatus.ACTIVE,
            epoch=0,
        )
        store.put(other)
        # Meanwhile the rescuer moved r (it got the lock first, after ours is released).
        lock.conn.execute(
            "UPDATE requests SET epoch = 9, c_id_p = 'cd-9' WHERE r_id = ?", (r.r_id,)
        )
        lock.conn.execute("COMMIT")
        lock.conn.execute("BEGIN")
    clock.advance(1.0)
    assert store.flush() == 0
    assert [w.method for w, _ in seen] == ["update_progress"]
    assert isinstance(seen[0][1], StaleOwner)
    fresh = SQLiteRequestStore(path)
    assert fresh.get(other.r_id) is not None  # the write behind the refused one still landed
    assert fresh.history(r.r_id) == []
    fresh.close()
    store.close()


def test_buffer_full_refuses_loudly(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    clock = VirtualClock()
    store = BufferedStore(
        SQLiteRequestStore(path, busy_timeout_s=0.02), clock=clock, retry_s=1.0, max_buffer=3
    )
    reqs = [make_request(i) for i in range(4)]
    with FileLock(path):
        for r in reqs[:3]:
            store.put(r)
        with pytest.raises(BufferFull):
            store.put(reqs[3])
    clock.advance(1.0)
    assert store.drain(timeout_s=5.0)
    assert {r.r_id for r in SQLiteRequestStore(path).list()} == {r.r_id for r in reqs[:3]}
    store.close()


def test_sqlite_outage_buffers_a_reassign_many_as_one_batch(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    clock = VirtualClock()
    store = BufferedStore(SQLiteRequestStore(path, busy_timeout_s=0.05), clock=clock, retry_s=1.0)
    reqs = [make_request(i, status=RequestStatus.ACTIVE) for i in range(4)]
    for r in reqs:
        store.put(r)
    store.list()  # the local view learns the states
    moves = {"cd-7": [reqs[0].r_id, reqs[1].r_id], "cd-8": [reqs[2].r_id]}
    with FileLock(path):
        store.reassign_many(moves, epoch=2)
        assert store.pending == 1
        assert sorted(r.r_id for r in store.list(c_id_p="cd-7")) == sorted(moves["cd-7"])
        # The local view fences the old owner at once.
        with pytest.raises(StaleOwner):
            store.update_progress(
                reqs[2].r_id,
                lambda_f=(0.0, 0.0),
                t_f_s=T0 + 30,
                ind=3,
                status=RequestStatus.ACTIVE,
                epoch=0,
            )
    clock.advance(1.5)
    assert store.flush() == 0 and store.rejected == []
    fresh = SQLiteRequestStore(path)
    got = {r.r_id: (r.c_id_p, r.epoch) for r in fresh.list()}
    assert got == {
        reqs[0].r_id: ("cd-7", 2),
        reqs[1].r_id: ("cd-7", 2),
        reqs[2].r_id: ("cd-8", 2),
        reqs[3].r_id: ("cd-1", 0),
    }
    fresh.close()


# -- IoTDB: kill -9 the only DataNode of a dedicated single node, then start it again --------


@pytest.fixture(scope="module")
def doomed_iotdb(
    tmp_path_factory: pytest.TempPathFactory, iotdb_single: IoTDBCluster
) -> Iterator[IoTDBCluster]:
    """A single node of our own (free ports), so killing it disturbs no other test."""
    assert is_assembled()
    cluster = start_single(
        base_dir=tmp_path_factory.mktemp("doomed"),
        port_offset=free_port_offset(1, start=1200),
        progress=False,
    )
    yield cluster
    cluster.stop()


@pytest.mark.iotdb
@pytest.mark.slow
def test_iotdb_datanode_killed_mid_run_every_request_lands(doomed_iotdb: IoTDBCluster) -> None:
    # A killed node refuses connections at once; the socket timeout only bounds a hung one.
    inner = IoTDBRequestStore(doomed_iotdb.node_urls, database=fresh_database(), retry_s=1.0)
    store = BufferedStore(inner, clock=SystemClock(), retry_s=1.0)
    reqs = [make_request(i, status=RequestStatus.ACTIVE, n_waypoints=6) for i in range(14)]
    restarter: threading.Thread | None = None
    t_kill = t_back = 0.0
    for i, r in enumerate(reqs):
        if i == 4:
            doomed_iotdb.stop_datanode(0)  # kill -9 by PID
            t_kill = time.monotonic()
        if i == 7:
            restarter = threading.Thread(target=doomed_iotdb.restart_datanode, args=(0,))
            restarter.start()
        store.put(r)
        for k in range(1, 4):
            store.update_progress(
                r.r_id,
                lambda_f=r.lambda_esc[k],
                t_f_s=T0 + 10 * k,
                ind=k,
                status=RequestStatus.ACTIVE,
                epoch=0,
            )
        if i == 6:
            assert store.pending > 0  # the outage was real and the writes queued
            assert len(store.list()) == i + 1  # the local view answers meanwhile
    assert restarter is not None
    restarter.join()
    assert store.drain(timeout_s=90.0), f"{store.pending} writes still buffered"
    t_back = time.monotonic()
    print(f"outage+restart+drain: {t_back - t_kill:.1f} s, {store.outages} outage(s)")
    assert store.rejected == []
    check = IoTDBRequestStore(doomed_iotdb.node_urls, database=inner.database)
    got = {r.r_id: r for r in check.list()}
    assert set(got) == {r.r_id for r in reqs}
    for r in reqs:
        assert got[r.r_id].ind == 3 and got[r.r_id].lambda_f == r.lambda_esc[3]
        assert [h.ind for h in check.history(r.r_id)] == [1, 2, 3]  # each once, in order
    check.drop_database()
    check.close()
    store.close()
