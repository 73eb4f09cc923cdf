"""The IoTDB store's background fence: writes stop waiting on the owner-log query of their own
devices, and a move by another client still fences them."""

from __future__ import annotations

import time

import pytest
from store_helpers import T0, fresh_database, make_request

from companion.store.base import ProgressUpdate, RequestStatus, StaleOwner
from companion.store.iotdb import IoTDBRequestStore
from sitl.iotdb import IoTDBCluster


def _wait(cond: object, timeout_s: float = 20.0) -> None:
    t0 = time.monotonic()
    while not cond():  # type: ignore[operator]
        assert time.monotonic() - t0 < timeout_s, "the refresher never read the devices"
        time.sleep(0.05)


@pytest.mark.iotdb
def test_iotdb_background_fence_sees_a_move_and_the_write_reads_nothing(
    iotdb_single: IoTDBCluster,
) -> None:
    db = fresh_database()
    # A hard age far above the period: after its first read, a write never reads inline.
    owner = IoTDBRequestStore(iotdb_single.node_urls, database=db, fence_max_age_s=0.3)
    mover = IoTDBRequestStore(iotdb_single.node_urls, database=db)
    try:
        refresher = owner._refresher
        assert refresher is not None
        refresher.hard_age_s = 3600.0
        reqs = [make_request(i, c_id_p="cd-a", status=RequestStatus.ACTIVE) for i in range(4)]
        owner.put_many(reqs)
        ups = [
            ProgressUpdate(r.r_id, r.lambda_esc[1], T0 + 110, 1, RequestStatus.ACTIVE, 0)
            for r in reqs
        ]
        assert owner.update_many(ups) == {}
        mover.reassign_many({"cd-b": [r.r_id for r in reqs[:2]]}, epoch=7, from_c_id_p="cd-a")
        n = refresher.reads
        _wait(lambda: refresher.reads >= n + 2)
        queries: list[str] = []
        inner = owner._query

        def counted(s: object, sql: str) -> list[list[object]]:
            queries.append(sql)
            return inner(s, sql)

        owner._query = counted  # type: ignore[method-assign,assignment]
        refresher.stop()  # from here on only the write itself could query
        ups = [
            ProgressUpdate(r.r_id, r.lambda_esc[2], T0 + 120, 2, RequestStatus.ACTIVE, 0)
            for r in reqs
        ]
        refused = owner.update_many(ups)
        assert set(refused) == {r.r_id for r in reqs[:2]}
        assert all(isinstance(e, StaleOwner) for e in refused.values())
        # The owner's own device was not read again (the new owner's, never read, was).
        assert not [q for q in queries if "'cd-a'" in q], queries
        got = owner.get(reqs[0].r_id)
        assert got is not None and (got.c_id_p, got.epoch) == ("cd-b", 7)
    finally:
        owner.drop_database()
        owner.close()
        mover.close()


@pytest.mark.iotdb
def test_iotdb_without_the_refresher_a_write_reads_its_owners_inline(
    iotdb_single: IoTDBCluster,
) -> None:
    db = fresh_database()
    owner = IoTDBRequestStore(
        iotdb_single.node_urls, database=db, fence_max_age_s=0.3, background_fence=False
    )
    try:
        assert owner._refresher is None
        reqs = [make_request(i, c_id_p="cd-a", status=RequestStatus.ACTIVE) for i in range(2)]
        owner.put_many(reqs)
        time.sleep(0.4)
        queries: list[str] = []
        inner = owner._query

        def counted(s: object, sql: str) -> list[list[object]]:
            queries.append(sql)
            return inner(s, sql)

        owner._query = counted  # type: ignore[method-assign,assignment]
        ups = [
            ProgressUpdate(r.r_id, r.lambda_esc[1], T0 + 110, 1, RequestStatus.ACTIVE, 0)
            for r in reqs
        ]
        assert owner.update_many(ups) == {}
        assert [q for q in queries if "owner_log" in q]
    finally:
        owner.drop_database()
        owner.close()
