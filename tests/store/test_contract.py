"""The RequestStore contract, run against every backend (memory, SQLite, IoTDB single node)."""

from __future__ import annotations

import math
import threading

import pytest
from store_helpers import T0, make_request

from companion.store.base import (
    ProgressUpdate,
    Request,
    RequestStatus,
    RequestStore,
    StaleOwner,
    StoreError,
    UnknownRequest,
)


def test_put_get_round_trips_every_field(store: RequestStore) -> None:
    reqs = [make_request(1), make_request(2, status=RequestStatus.ACTIVE, n_waypoints=300)]
    for r in reqs:
        store.put(r)
    for r in reqs:
        got = store.get(r.r_id)
        assert got == r  # dataclass equality: every field, lists and None included
    assert store.get(Request.new_id()) is None


def test_put_replaces_the_whole_request(store: RequestStore) -> None:
    r = make_request(1, status=RequestStatus.ACTIVE)
    store.put(r)
    rerouted = r.copy(
        lambda_esc=[(39.70, -121.60), (39.69, -121.59)],
        len_m=222.0,
        ind=0,
        reroutes=r.reroutes + 1,
        safe_zone_id=None,
        t_f_s=r.t_f_s,
    )
    store.put(rerouted)
    assert store.get(r.r_id) == rerouted
    assert len(store.list()) == 1


def test_ten_second_updates_keep_history_and_current_state(store: RequestStore) -> None:
    r = make_request(3, status=RequestStatus.ACTIVE)
    store.put(r)
    walk = r.lambda_esc[:12]
    for k, point in enumerate(walk):
        status = RequestStatus.PROCESSED if k == len(walk) - 1 else RequestStatus.ACTIVE
        store.update_progress(
            r.r_id, lambda_f=point, t_f_s=T0 + 100 + 10 * k, ind=k + 1, status=status, epoch=0
        )
    got = store.get(r.r_id)
    assert got is not None
    assert got.lambda_f == walk[-1]
    assert got.t_f_s == T0 + 100 + 10 * (len(walk) - 1)
    assert got.ind == len(walk)
    assert got.status is RequestStatus.PROCESSED
    assert got.lambda_esc == r.lambda_esc and got.len_m == r.len_m  # untouched by updates
    hist = store.history(r.r_id)  # type: ignore[attr-defined]
    assert [h.lambda_f for h in hist] == walk
    assert [h.ind for h in hist] == list(range(1, len(walk) + 1))


def test_older_update_is_history_not_current_state(store: RequestStore) -> None:
    r = make_request(2, status=RequestStatus.ACTIVE)
    store.put(r)
    store.update_progress(
        r.r_id,
        lambda_f=r.lambda_esc[2],
        t_f_s=T0 + 200,
        ind=2,
        status=RequestStatus.ACTIVE,
        epoch=0,
    )
    store.update_progress(
        r.r_id,
        lambda_f=r.lambda_esc[1],
        t_f_s=T0 + 190,
        ind=1,
        status=RequestStatus.ACTIVE,
        epoch=0,
    )
    got = store.get(r.r_id)
    assert got is not None and (got.lambda_f, got.t_f_s, got.ind) == (r.lambda_esc[2], T0 + 200, 2)
    assert [h.ind for h in store.history(r.r_id)] == [1, 2]  # type: ignore[attr-defined]


def test_put_after_updates_replaces_dynamic_fields(store: RequestStore) -> None:
    r = make_request(3, status=RequestStatus.ACTIVE)
    store.put(r)
    store.update_progress(
        r.r_id,
        lambda_f=r.lambda_esc[3],
        t_f_s=T0 + 300,
        ind=3,
        status=RequestStatus.ACTIVE,
        epoch=0,
    )
    # A coordinator that never read the update back puts its own (older) copy as PROCESSED.
    done = r.copy(status=RequestStatus.PROCESSED)
    store.put(done)
    assert store.get(r.r_id) == done
    # A reroute put at the same t_f as the last update leaves that update's history intact.
    store.update_progress(
        r.r_id,
        lambda_f=r.lambda_esc[4],
        t_f_s=T0 + 310,
        ind=4,
        status=RequestStatus.ACTIVE,
        epoch=0,
    )
    rerouted = r.copy(
        lambda_esc=r.lambda_esc[::-1],
        ind=0,
        lambda_f=r.lambda_esc[4],
        t_f_s=T0 + 310,
        reroutes=r.reroutes + 1,
    )
    store.put(rerouted)
    assert store.get(r.r_id) == rerouted
    hist = store.history(r.r_id)  # type: ignore[attr-defined]
    assert [(h.ind, h.lambda_f) for h in hist] == [(3, r.lambda_esc[3]), (4, r.lambda_esc[4])]


def test_replayed_update_is_not_duplicated(store: RequestStore) -> None:
    r = make_request(4, status=RequestStatus.ACTIVE)
    store.put(r)
    for _ in range(3):
        store.update_progress(
            r.r_id,
            lambda_f=(39.75, -121.63),
            t_f_s=T0 + 50,
            ind=1,
            status=RequestStatus.ACTIVE,
            epoch=0,
        )
    assert len(store.history(r.r_id)) == 1  # type: ignore[attr-defined]


def test_list_filters_by_owner_and_status(store: RequestStore) -> None:
    owners = ["cd-1", "cd-2", "cd-3"]
    statuses = [RequestStatus.PENDING, RequestStatus.ACTIVE, RequestStatus.PROCESSED]
    reqs = [make_request(i, c_id_p=owners[i % 3], status=statuses[(i // 3) % 3]) for i in range(18)]
    for r in reqs:
        store.put(r)
    open_states = [RequestStatus.ACTIVE, RequestStatus.PENDING]
    for owner in owners:
        want = {r.r_id for r in reqs if r.c_id_p == owner and r.status in open_states}
        got = store.list(c_id_p=owner, statuses=open_states)
        assert {r.r_id for r in got} == want
        assert all(r.c_id_p == owner and r.status in open_states for r in got)
    assert {r.r_id for r in store.list(statuses=[RequestStatus.PROCESSED])} == {
        r.r_id for r in reqs if r.status is RequestStatus.PROCESSED
    }
    assert store.list(statuses=[]) == []
    everything = store.list()
    assert len(everything) == len(reqs)
    assert [r.t_d_s for r in everything] == sorted(r.t_d_s for r in reqs)


def test_status_change_by_update_moves_request_between_filters(store: RequestStore) -> None:
    r = make_request(5, c_id_p="cd-2", status=RequestStatus.ACTIVE)
    store.put(r)
    assert [x.r_id for x in store.list(c_id_p="cd-2", statuses=[RequestStatus.ACTIVE])] == [r.r_id]
    store.update_progress(
        r.r_id,
        lambda_f=r.lambda_esc[-1],
        t_f_s=T0 + 900,
        ind=len(r.lambda_esc),
        status=RequestStatus.PROCESSED,
        epoch=0,
    )
    assert store.list(c_id_p="cd-2", statuses=[RequestStatus.ACTIVE]) == []
    assert [x.r_id for x in store.list(c_id_p="cd-2", statuses=[RequestStatus.PROCESSED])] == [
        r.r_id
    ]


def test_reassign_bumps_epoch_and_fences_old_owner(store: RequestStore) -> None:
    a, b = make_request(6, status=RequestStatus.ACTIVE), make_request(7)
    store.put(a)
    store.put(b)
    store.update_progress(
        a.r_id, lambda_f=a.lambda_esc[1], t_f_s=T0 + 10, ind=1, status=RequestStatus.ACTIVE, epoch=0
    )
    store.reassign([a.r_id, b.r_id], new_c_id_p="cd-9", epoch=4)
    moved = {r.r_id: r for r in store.list(c_id_p="cd-9")}
    assert set(moved) == {a.r_id, b.r_id}
    assert {r.epoch for r in moved.values()} == {4}
    assert moved[a.r_id].lambda_f == a.lambda_esc[1]  # progress survives the move
    assert store.list(c_id_p="cd-1") == []
    # The partitioned old owner comes back and writes with its old epoch.
    with pytest.raises(StaleOwner):
        store.update_progress(
            a.r_id, lambda_f=(0.0, 0.0), t_f_s=T0 + 20, ind=2, status=RequestStatus.ACTIVE, epoch=0
        )
    with pytest.raises(StaleOwner):
        store.put(a.copy(ind=5))
    got = store.get(a.r_id)
    assert got is not None and got.lambda_f == a.lambda_esc[1] and got.ind == 1
    assert got.c_id_p == "cd-9"
    # The new owner carries on under the new epoch.
    store.update_progress(
        a.r_id, lambda_f=a.lambda_esc[2], t_f_s=T0 + 30, ind=2, status=RequestStatus.ACTIVE, epoch=4
    )
    got = store.get(a.r_id)
    assert got is not None and got.lambda_f == a.lambda_esc[2] and got.epoch == 4


def test_reassign_refuses_older_epoch_and_moves_none(store: RequestStore) -> None:
    a, b = make_request(8), make_request(9)
    store.put(a)
    store.put(b)
    store.reassign([a.r_id], new_c_id_p="cd-2", epoch=5)
    with pytest.raises(StaleOwner):
        store.reassign([b.r_id, a.r_id], new_c_id_p="cd-3", epoch=5)
    with pytest.raises(StaleOwner):
        store.reassign([b.r_id, a.r_id], new_c_id_p="cd-3", epoch=3)
    got_a, got_b = store.get(a.r_id), store.get(b.r_id)
    assert got_a is not None and (got_a.c_id_p, got_a.epoch) == ("cd-2", 5)
    assert got_b is not None and (got_b.c_id_p, got_b.epoch) == ("cd-1", 0)
    # Retrying the same move is a no-op, not an error.
    store.reassign([a.r_id], new_c_id_p="cd-2", epoch=5)
    got_a = store.get(a.r_id)
    assert got_a is not None and (got_a.c_id_p, got_a.epoch) == ("cd-2", 5)


def test_reassign_many_moves_each_group_under_one_epoch(store: RequestStore) -> None:
    reqs = [
        make_request(20 + i, status=RequestStatus.ACTIVE if i % 2 else RequestStatus.PENDING)
        for i in range(6)
    ]
    for r in reqs:
        store.put(r)
    walker = reqs[1]
    store.update_progress(
        walker.r_id,
        lambda_f=walker.lambda_esc[3],
        t_f_s=T0 + 40,
        ind=3,
        status=RequestStatus.ACTIVE,
        epoch=0,
    )
    moves = {
        "cd-7": [reqs[0].r_id, reqs[1].r_id, reqs[2].r_id],
        "cd-8": [reqs[3].r_id],
        "cd-9": [reqs[4].r_id],
    }
    store.reassign_many(moves, epoch=3)
    for cd, ids in moves.items():
        got = store.list(c_id_p=cd)
        assert sorted(r.r_id for r in got) == sorted(ids)
        assert {r.epoch for r in got} == {3}
    # The one not named stays where it was, and every moved request keeps its progress.
    assert [r.r_id for r in store.list(c_id_p="cd-1")] == [reqs[5].r_id]
    got_w = store.get(walker.r_id)
    assert got_w is not None and (got_w.lambda_f, got_w.ind) == (walker.lambda_esc[3], 3)
    got_p = store.get(reqs[2].r_id)
    assert got_p is not None and got_p.status is RequestStatus.PENDING
    assert got_p.lambda_esc == reqs[2].lambda_esc and got_p.len_m == reqs[2].len_m
    # The old owner is fenced on every moved request, the new owner writes at epoch 3.
    with pytest.raises(StaleOwner):
        store.update_progress(
            walker.r_id,
            lambda_f=(0.0, 0.0),
            t_f_s=T0 + 50,
            ind=4,
            status=RequestStatus.ACTIVE,
            epoch=0,
        )
    with pytest.raises(StaleOwner):
        store.put(reqs[3].copy(ind=2))
    store.update_progress(
        walker.r_id,
        lambda_f=walker.lambda_esc[4],
        t_f_s=T0 + 50,
        ind=4,
        status=RequestStatus.ACTIVE,
        epoch=3,
    )
    got_w = store.get(walker.r_id)
    assert got_w is not None and (got_w.c_id_p, got_w.ind, got_w.epoch) == ("cd-7", 4, 3)
    # Retrying the same batch is a no-op.
    store.reassign_many(moves, epoch=3)
    assert sorted(r.r_id for r in store.list(c_id_p="cd-8")) == [reqs[3].r_id]
    got_w = store.get(walker.r_id)
    assert got_w is not None and got_w.ind == 4


def test_reassign_many_is_all_or_none(store: RequestStore) -> None:
    a, b, c = make_request(30), make_request(31), make_request(32)
    for r in (a, b, c):
        store.put(r)
    store.reassign([a.r_id], new_c_id_p="cd-2", epoch=5)
    # A stale epoch for one request of one group refuses the whole batch.
    with pytest.raises(StaleOwner):
        store.reassign_many({"cd-3": [b.r_id], "cd-4": [c.r_id, a.r_id]}, epoch=5)
    with pytest.raises(UnknownRequest):
        store.reassign_many({"cd-3": [b.r_id], "cd-4": [Request.new_id()]}, epoch=6)
    with pytest.raises(StoreError, match="both"):
        store.reassign_many({"cd-3": [b.r_id], "cd-4": [b.r_id]}, epoch=6)
    got = {r.r_id: (r.c_id_p, r.epoch) for r in store.list()}
    assert got == {a.r_id: ("cd-2", 5), b.r_id: ("cd-1", 0), c.r_id: ("cd-1", 0)}
    store.reassign_many({}, epoch=9)
    store.reassign_many({"cd-3": [b.r_id], "cd-4": [c.r_id, a.r_id]}, epoch=6)
    got = {r.r_id: (r.c_id_p, r.epoch) for r in store.list()}
    assert got == {a.r_id: ("cd-4", 6), b.r_id: ("cd-3", 6), c.r_id: ("cd-4", 6)}


def test_list_by_owner_follows_moves_away_and_back(store: RequestStore) -> None:
    a, b = make_request(35, status=RequestStatus.ACTIVE), make_request(36)
    store.put(a)
    store.put(b)
    store.reassign_many({"cd-2": [a.r_id, b.r_id]}, epoch=1)
    store.reassign_many({"cd-1": [a.r_id]}, epoch=2)  # back home, under a newer epoch
    assert [(r.r_id, r.epoch) for r in store.list(c_id_p="cd-1")] == [(a.r_id, 2)]
    assert [(r.r_id, r.epoch) for r in store.list(c_id_p="cd-2")] == [(b.r_id, 1)]
    assert store.list(c_id_p="cd-3") == []


def test_update_errors_are_typed(store: RequestStore) -> None:
    r = make_request(10, status=RequestStatus.ACTIVE)
    store.put(r)
    with pytest.raises(UnknownRequest):
        store.update_progress(
            Request.new_id(),
            lambda_f=(1.0, 2.0),
            t_f_s=T0,
            ind=0,
            status=RequestStatus.ACTIVE,
            epoch=0,
        )
    with pytest.raises(UnknownRequest):
        store.reassign([Request.new_id()], new_c_id_p="cd-2", epoch=1)
    with pytest.raises(StoreError, match="reassign first"):
        store.update_progress(
            r.r_id, lambda_f=(1.0, 2.0), t_f_s=T0, ind=0, status=RequestStatus.ACTIVE, epoch=7
        )
    with pytest.raises(StoreError, match="s_id"):
        store.put(make_request(11).copy(s_id=""))
    with pytest.raises(StoreError, match="t_d_s"):
        store.put(make_request(12).copy(t_d_s=math.nan))
    assert [x.r_id for x in store.list()] == [r.r_id]  # nothing refused was stored


def test_many_writes_all_read_back(store: RequestStore) -> None:
    # apache/iotdb#12087: a client once dropped inserts silently; count what comes back.
    reqs = [make_request(i, c_id_p=f"cd-{i % 4}") for i in range(40)]
    for r in reqs:
        store.put(r)
    for r in reqs[:20]:
        store.update_progress(
            r.r_id,
            lambda_f=r.lambda_esc[1],
            t_f_s=T0 + 500,
            ind=1,
            status=RequestStatus.ACTIVE,
            epoch=0,
        )
    got = {r.r_id: r for r in store.list()}
    assert set(got) == {r.r_id for r in reqs}
    assert sum(1 for r in got.values() if r.status is RequestStatus.ACTIVE) == 20


def test_concurrent_writers_from_threads(store: RequestStore) -> None:
    per_thread, n_threads = 10, 4
    errors: list[BaseException] = []

    def writer(k: int) -> None:
        try:
            for i in range(per_thread):
                r = make_request(100 * k + i, c_id_p=f"cd-{k}", status=RequestStatus.ACTIVE)
                store.put(r)
                store.update_progress(
                    r.r_id,
                    lambda_f=r.lambda_esc[1],
                    t_f_s=T0 + 1000 + i,
                    ind=1,
                    status=RequestStatus.ACTIVE,
                    epoch=0,
                )
        except BaseException as e:  # surfaced below, in the test thread
            errors.append(e)

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(n_threads)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    for k in range(n_threads):
        mine = store.list(c_id_p=f"cd-{k}", statuses=[RequestStatus.ACTIVE])
        assert len(mine) == per_thread
        assert all(r.ind == 1 for r in mine)


def test_update_many_writes_each_and_returns_the_refused(store: RequestStore) -> None:
    reqs = [make_request(60 + i, status=RequestStatus.ACTIVE) for i in range(4)]
    for r in reqs:
        store.put(r)
    store.reassign([reqs[1].r_id], new_c_id_p="cd-2", epoch=4)
    ghost = Request.new_id()
    ups = [
        ProgressUpdate(r.r_id, r.lambda_esc[2], T0 + 200, 2, RequestStatus.ACTIVE, 0) for r in reqs
    ]
    ups[3] = ProgressUpdate(
        reqs[3].r_id,
        reqs[3].lambda_esc[-1],
        T0 + 200,
        len(reqs[3].lambda_esc),
        RequestStatus.PROCESSED,
        0,
    )
    ups.append(ProgressUpdate(ghost, (0.0, 0.0), T0 + 200, 1, RequestStatus.ACTIVE, 0))
    refused = store.update_many(ups)
    assert set(refused) == {reqs[1].r_id, ghost}
    assert isinstance(refused[reqs[1].r_id], StaleOwner)
    assert isinstance(refused[ghost], UnknownRequest)
    for r in (reqs[0], reqs[2]):
        got = store.get(r.r_id)
        assert got is not None and (got.ind, got.lambda_f) == (2, r.lambda_esc[2])
    moved = store.get(reqs[1].r_id)
    assert moved is not None and moved.ind == reqs[1].ind  # the refused update wrote nothing
    done = store.get(reqs[3].r_id)
    assert done is not None and done.status is RequestStatus.PROCESSED
    assert store.update_many([]) == {}


def test_owned_lists_what_the_failover_packs(store: RequestStore) -> None:
    reqs = [
        make_request(70 + i, status=RequestStatus.ACTIVE if i % 2 else RequestStatus.PENDING)
        for i in range(6)
    ]
    for r in reqs:
        store.put(r)
    store.update_progress(
        reqs[5].r_id,
        lambda_f=reqs[5].lambda_esc[-1],
        t_f_s=T0 + 190,
        ind=9,
        status=RequestStatus.PROCESSED,
        epoch=0,
    )
    store.reassign_many({"cd-5": [reqs[0].r_id, reqs[1].r_id]}, epoch=2, from_c_id_p="cd-1")
    open_ = [RequestStatus.ACTIVE, RequestStatus.PENDING]
    mine = store.owned(c_id_p="cd-1", statuses=open_)
    assert [o.r_id for o in mine] == sorted(r.r_id for r in reqs[2:5])
    by_id = {r.r_id: r for r in reqs}
    for o in mine:
        assert (o.c_id_p, o.epoch, o.status, o.len_m) == (
            "cd-1",
            0,
            by_id[o.r_id].status,
            by_id[o.r_id].len_m,
        )
    assert {o.r_id for o in store.owned(c_id_p="cd-1")} == {r.r_id for r in reqs[2:]}
    theirs = store.owned(c_id_p="cd-5", statuses=open_)
    assert [(o.r_id, o.epoch) for o in theirs] == sorted((r.r_id, 2) for r in reqs[:2])
    assert store.owned(c_id_p="cd-9") == []
    # A wrong hint is only a hint: the request is judged on its real owner.
    store.reassign_many({"cd-6": [reqs[0].r_id]}, epoch=3, from_c_id_p="cd-1")
    got = store.get(reqs[0].r_id)
    assert got is not None and (got.c_id_p, got.epoch) == ("cd-6", 3)
    with pytest.raises(StaleOwner):
        store.reassign_many({"cd-7": [reqs[0].r_id]}, epoch=3, from_c_id_p="cd-6")


def test_put_many_is_checked_whole_before_anything_is_written(store: RequestStore) -> None:
    reqs = [make_request(80 + i, status=RequestStatus.ACTIVE) for i in range(5)]
    store.put_many(reqs)
    assert sorted(r.r_id for r in store.list()) == sorted(r.r_id for r in reqs)
    assert store.get(reqs[2].r_id) == reqs[2]
    store.reassign([reqs[0].r_id], new_c_id_p="cd-2", epoch=3)
    fresh = make_request(90)
    rerouted = reqs[1].copy(len_m=55.0, reroutes=reqs[1].reroutes + 1)
    with pytest.raises(StaleOwner):
        store.put_many([fresh, rerouted, reqs[0].copy(ind=4)])  # reqs[0] was moved
    assert store.get(fresh.r_id) is None
    got = store.get(reqs[1].r_id)
    assert got == reqs[1]
    store.put_many([fresh, rerouted])
    got = store.get(reqs[1].r_id)
    assert got == rerouted
    assert [o.r_id for o in store.owned(c_id_p="cd-2")] == [reqs[0].r_id]


def test_get_many_reads_what_get_reads_for_many_at_once(store: RequestStore) -> None:
    """A take-over's read: current states (moves and updates included), unknown ones left out."""
    reqs = [make_request(300 + i, status=RequestStatus.ACTIVE) for i in range(250)]
    store.put_many(reqs)
    store.update_progress(
        reqs[3].r_id,
        lambda_f=reqs[3].lambda_esc[1],
        t_f_s=T0 + 310,
        ind=1,
        status=RequestStatus.ACTIVE,
        epoch=0,
    )
    store.reassign_many({"cd-9": [reqs[7].r_id]}, epoch=4, from_c_id_p="cd-1")
    missing = Request.new_id()
    wanted = [r.r_id for r in reqs[::-1]] + [missing, reqs[0].r_id]  # more than one query's worth
    got = store.get_many(wanted)
    assert set(got) == {r.r_id for r in reqs}
    for r_id in (reqs[0].r_id, reqs[3].r_id, reqs[7].r_id, reqs[249].r_id):
        one = store.get(r_id)
        assert one is not None and got[r_id] == one
    assert (got[reqs[3].r_id].ind, got[reqs[7].r_id].c_id_p) == (1, "cd-9")
    assert store.get_many([]) == {} and store.get_many([missing]) == {}
