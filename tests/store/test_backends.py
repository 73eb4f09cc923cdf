"""Backend-specific behaviour: SQLite durability and sharing, IoTDB fencing race and failover,
the open_store factory."""

from __future__ import annotations

import sqlite3
import threading
import time
import uuid
from pathlib import Path

import pytest
from store_helpers import T0, fresh_database, make_request

from companion.store import open_store
from companion.store.base import (
    ProgressUpdate,
    Request,
    RequestStatus,
    StaleOwner,
    StoreError,
    StoreUnavailable,
)
from companion.store.codec import id_wall_ms
from companion.store.iotdb import IoTDBRequestStore
from companion.store.memory import MemoryRequestStore
from companion.store.sqlite import SQLiteRequestStore
from missions.clock import SystemClock
from sitl.iotdb import IoTDBCluster

# -- SQLite -----------------------------------------------------------------------------------


def test_sqlite_survives_reopen_and_uses_wal(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    s1 = SQLiteRequestStore(path)
    reqs = [make_request(i, status=RequestStatus.ACTIVE) for i in range(5)]
    for r in reqs:
        s1.put(r)
    s1.update_progress(
        reqs[0].r_id,
        lambda_f=(39.7, -121.7),
        t_f_s=T0 + 10,
        ind=1,
        status=RequestStatus.ACTIVE,
        epoch=0,
    )
    s1.close()
    with sqlite3.connect(path) as raw:
        assert raw.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    s2 = SQLiteRequestStore(path)
    assert {r.r_id for r in s2.list()} == {r.r_id for r in reqs}
    got = s2.get(reqs[0].r_id)
    assert got is not None and got.lambda_f == (39.7, -121.7)
    assert s2.count_rows() == {"requests": 5, "progress": 1}
    s2.close()
    with pytest.raises(StoreError, match="closed"):
        s2.get(reqs[0].r_id)


def test_sqlite_two_handles_fence_each_other(tmp_path: Path) -> None:
    # Two coordinators (two connections) on one file: the reassign of one fences the other.
    path = tmp_path / "shared.sqlite"
    owner, rescuer = SQLiteRequestStore(path), SQLiteRequestStore(path)
    r = make_request(1, status=RequestStatus.ACTIVE)
    owner.put(r)
    rescuer.reassign([r.r_id], new_c_id_p="cd-2", epoch=1)
    with pytest.raises(StaleOwner):
        owner.update_progress(
            r.r_id, lambda_f=(1.0, 1.0), t_f_s=T0 + 5, ind=1, status=RequestStatus.ACTIVE, epoch=0
        )
    assert owner.history(r.r_id) == []
    owner.close()
    rescuer.close()


def test_sqlite_racing_reassigns_one_wins(tmp_path: Path) -> None:
    # Many threads with their own handles try to take the same requests at the same epoch.
    path = tmp_path / "race.sqlite"
    setup = SQLiteRequestStore(path)
    reqs = [make_request(i) for i in range(10)]
    for r in reqs:
        setup.put(r)
    wins: list[str] = []
    losses: list[str] = []

    def take(cd: str) -> None:
        s = SQLiteRequestStore(path, busy_timeout_s=10.0)
        try:
            s.reassign([r.r_id for r in reqs], new_c_id_p=cd, epoch=1)
            wins.append(cd)
        except StaleOwner:
            losses.append(cd)
        finally:
            s.close()

    threads = [threading.Thread(target=take, args=(f"cd-{k}",)) for k in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(wins) == 1 and len(losses) == 5
    assert {r.c_id_p for r in setup.list()} == {wins[0]}
    setup.close()


def test_sqlite_locked_file_is_unavailable_not_corrupt(tmp_path: Path) -> None:
    path = tmp_path / "locked.sqlite"
    s = SQLiteRequestStore(path, busy_timeout_s=0.1)
    blocker = sqlite3.connect(path, isolation_level=None)
    blocker.execute("BEGIN EXCLUSIVE")
    with pytest.raises(StoreUnavailable):
        s.put(make_request(1))
    blocker.execute("ROLLBACK")
    blocker.close()
    s.put(make_request(2))
    assert len(s.list()) == 1
    s.close()


# -- factory ----------------------------------------------------------------------------------


def test_open_store_specs(tmp_path: Path) -> None:
    assert isinstance(open_store("memory:"), MemoryRequestStore)
    s = open_store(f"sqlite:{tmp_path / 'x' / 'f.sqlite'}")
    assert isinstance(s, SQLiteRequestStore)
    s.close()
    assert (tmp_path / "x" / "f.sqlite").exists()


@pytest.mark.parametrize(
    ("spec", "needle"),
    [
        ("sqlite", "no ':'"),
        ("sqlite:", "needs a path"),
        ("iotdb:", "HOST:PORT"),
        ("iotdb:localhost", "bad IoTDB node URL"),
        ("iotdb:127.0.0.1:6667/bad-name", "database name"),
        ("postgres:x", "unknown backend 'postgres'"),
        ("memory:x", "takes no argument"),
    ],
)
def test_open_store_rejects_bad_specs(spec: str, needle: str) -> None:
    with pytest.raises(StoreError, match=needle):
        open_store(spec)


def test_iotdb_nothing_listening_is_unavailable() -> None:
    # Port 9 (discard) on loopback: nothing listens there.
    with pytest.raises(StoreUnavailable, match="unavailable"):
        IoTDBRequestStore(["127.0.0.1:9"], retry_s=0.5, connect_timeout_s=0.2)


# -- IoTDB ------------------------------------------------------------------------------------


@pytest.mark.iotdb
def test_iotdb_open_store_and_late_write_of_old_owner_is_invisible(
    iotdb_single: IoTDBCluster,
) -> None:
    db = fresh_database()
    store = open_store(f"iotdb:{','.join(iotdb_single.node_urls)}/{db}")
    assert isinstance(store, IoTDBRequestStore)
    try:
        r = make_request(1, status=RequestStatus.ACTIVE)
        store.put(r)
        store.update_progress(
            r.r_id,
            lambda_f=r.lambda_esc[1],
            t_f_s=T0 + 10,
            ind=1,
            status=RequestStatus.ACTIVE,
            epoch=0,
        )
        # The race of docs/datastore.md: the old owner passed its epoch check, then the
        # reassignment landed, then the old owner's row arrives (later t_f, old epoch).
        store.reassign([r.r_id], new_c_id_p="cd-2", epoch=1)
        # Written after the move (the row time is the writer's clock: now), about a time
        # before it (t_f = T0 + 20), into the old owner's device.
        late = (
            "cd-1",
            store.writer,
            round(time.time() * 1000) + 5,
            [r.r_id, 0, 0.0, 0.0, T0 + 20, 7, RequestStatus.PROCESSED.value],
        )
        store._run(lambda s: store._insert(s, "progress_log", [late]))
        got = store.get(r.r_id)
        assert got is not None
        assert (got.c_id_p, got.epoch, got.ind, got.status) == ("cd-2", 1, 1, RequestStatus.ACTIVE)
        assert got.lambda_f == r.lambda_esc[1]
        assert [x.r_id for x in store.list(c_id_p="cd-2", statuses=[RequestStatus.ACTIVE])] == [
            r.r_id
        ]
        # The late row is kept in the old epoch's history, not in the state.
        assert [h.epoch for h in store.history(r.r_id)] == [0, 0]
    finally:
        store.drop_database()
        store.close()


@pytest.mark.iotdb
def test_iotdb_two_clients_see_each_others_writes(iotdb_single: IoTDBCluster) -> None:
    db = fresh_database()
    a = IoTDBRequestStore(iotdb_single.node_urls, database=db)
    b = IoTDBRequestStore(iotdb_single.node_urls, database=db)
    try:
        reqs = [make_request(i, c_id_p="cd-a") for i in range(8)]
        for r in reqs:
            a.put(r)
        b.reassign([r.r_id for r in reqs[:3]], new_c_id_p="cd-b", epoch=2)
        with pytest.raises(StaleOwner):
            a.update_progress(
                reqs[0].r_id,
                lambda_f=(1.0, 1.0),
                t_f_s=T0 + 1,
                ind=1,
                status=RequestStatus.ACTIVE,
                epoch=0,
            )
        assert {r.r_id for r in a.list(c_id_p="cd-b")} == {r.r_id for r in reqs[:3]}
        assert {r.r_id for r in b.list(c_id_p="cd-a")} == {r.r_id for r in reqs[3:]}
        assert a.count_rows()["doc_log"] == 8  # a move copies no doc
        # Devices are (CD, session): 8 requests and a move made no per-request device.
        assert a.count_devices() == {"owner_log": 3, "doc_log": 1, "progress_log": 0}
    finally:
        a.drop_database()
        a.close()
        b.close()


def test_iotdb_lists_more_docs_than_one_thrift_frame_holds(iotdb_single: IoTDBCluster) -> None:
    """A listing bigger than the client's 16 MB frame limit comes back whole, fetch by fetch."""
    from companion.store.iotdb_rows import doc_values

    db = fresh_database()
    store = IoTDBRequestStore(iotdb_single.node_urls, database=db)
    try:
        reqs = [make_request(i, n_waypoints=700) for i in range(1000)]
        doc_bytes = sum(len(str(v)) for r in reqs for v in doc_values(r))
        assert doc_bytes > 16_384_000  # more than one frame: the case that failed
        for k in range(0, len(reqs), 100):
            store.put_many(reqs[k : k + 100])
        assert {r.r_id for r in store.list()} == {r.r_id for r in reqs}
    finally:
        store.drop_database()
        store.close()


def test_iotdb_a_retried_drop_of_a_database_already_gone_ends(iotdb_single: IoTDBCluster) -> None:
    """A drop whose session reconnects after the database went away (a DataNode died)."""
    db = fresh_database()
    a = IoTDBRequestStore(iotdb_single.node_urls, database=db, retry_s=3.0)
    b = IoTDBRequestStore(iotdb_single.node_urls, database=db)
    try:
        a.put(make_request(0))
        b.drop_database()  # gone under a's open session
        a._db.drop()  # a's connection lost, as when its DataNode dies
        a.drop_database()  # reconnects: USE finds no database; the drop is done, not an error
    finally:
        a.close()
        b.close()


def test_request_new_ids_carry_their_creation_time() -> None:
    before = time.time() * 1000
    ids = [Request.new_id() for _ in range(1000)]
    after = time.time() * 1000
    assert len(set(ids)) == 1000
    born = [id_wall_ms(i) for i in ids]
    assert all(b is not None and before - 1 <= b <= after + 1 for b in born)
    assert id_wall_ms(str(uuid.uuid4())) is None  # no time: lookups read the whole log


@pytest.mark.iotdb
def test_iotdb_a_move_by_another_client_fences_cached_owners(iotdb_single: IoTDBCluster) -> None:
    """Each client caches ownership; a move written by another must still fence it."""
    db = fresh_database()
    owner = IoTDBRequestStore(iotdb_single.node_urls, database=db)
    mover = IoTDBRequestStore(iotdb_single.node_urls, database=db)
    heir = IoTDBRequestStore(iotdb_single.node_urls, database=db)
    try:
        reqs = [make_request(i, c_id_p="cd-a", status=RequestStatus.ACTIVE) for i in range(5)]
        for r in reqs:
            owner.put(r)
        ups = [
            ProgressUpdate(r.r_id, r.lambda_esc[1], T0 + 110, 1, RequestStatus.ACTIVE, 0)
            for r in reqs
        ]
        assert owner.update_many(ups) == {}
        mover.reassign_many({"cd-b": [r.r_id for r in reqs[:3]]}, epoch=7, from_c_id_p="cd-a")
        ups = [
            ProgressUpdate(r.r_id, r.lambda_esc[2], T0 + 120, 2, RequestStatus.ACTIVE, 0)
            for r in reqs
        ]
        refused = owner.update_many(ups)
        assert set(refused) == {r.r_id for r in reqs[:3]}
        assert all(isinstance(e, StaleOwner) for e in refused.values())
        # The heir never saw these requests: it learns the new epoch from the store.
        ups = [
            ProgressUpdate(r.r_id, r.lambda_esc[3], T0 + 130, 3, RequestStatus.ACTIVE, 7)
            for r in reqs[:3]
        ]
        assert heir.update_many(ups) == {}
        for r in reqs[:3]:
            got = owner.get(r.r_id)
            assert got is not None and (got.c_id_p, got.epoch, got.ind) == ("cd-b", 7, 3)
        # A second hop: the old owner's cache follows it.
        mover.reassign_many({"cd-c": [reqs[0].r_id]}, epoch=9, from_c_id_p="cd-b")
        assert isinstance(
            heir.update_many(
                [ProgressUpdate(reqs[0].r_id, (0.0, 0.0), T0 + 140, 4, RequestStatus.ACTIVE, 7)]
            )[reqs[0].r_id],
            StaleOwner,
        )
        assert [o.r_id for o in owner.owned(c_id_p="cd-a")] == sorted(r.r_id for r in reqs[3:])
        assert [o.r_id for o in owner.owned(c_id_p="cd-c")] == [reqs[0].r_id]
    finally:
        owner.drop_database()
        for s_ in (owner, mover, heir):
            s_.close()


@pytest.mark.iotdb
def test_iotdb_rid_minted_on_a_fast_clock_is_refused_an_old_one_is_found(
    iotdb_single: IoTDBCluster,
) -> None:
    """Lookups are bounded by the rID's creation time: one ahead of the real clock is refused."""
    db = fresh_database()
    a = IoTDBRequestStore(iotdb_single.node_urls, database=db)
    b = IoTDBRequestStore(iotdb_single.node_urls, database=db)
    try:
        # A sped-up fleet clock (an emulation's) runs ahead of the real clock the rows use.
        fleet = SystemClock(speedup=20.0, anchor_wall_s=time.time() - 30.0)
        ahead = make_request(0).copy(r_id=Request.new_id(wall_s=fleet.wall()))
        with pytest.raises(StoreError, match="ahead of this store's clock"):
            a.put(ahead)
        assert b.get(ahead.r_id) is None and a.count_rows()["doc_log"] == 0
        # An outbox entry resent an hour after its rID was minted: the bound only reads more.
        old = make_request(1, status=RequestStatus.ACTIVE).copy(
            r_id=Request.new_id(wall_s=time.time() - 3600.0)
        )
        a.put(old)
        up = ProgressUpdate(old.r_id, old.lambda_esc[1], T0 + 10, 1, RequestStatus.ACTIVE, 0)
        assert b.update_many([up]) == {}
        got = a.get(old.r_id)
        assert got is not None and got.ind == 1
    finally:
        a.drop_database()
        a.close()
        b.close()
