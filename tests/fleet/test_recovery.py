"""CD-loss recovery on a real store (SQLite): nothing lost, nothing duplicated, old owners fenced."""

from __future__ import annotations

import random
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest
from fleet_helpers import StoreFleet, make_request, populate

from companion.fleet.binpack import brute_force
from companion.fleet.election import Role
from companion.fleet.recovery import (
    OPEN_STATUSES,
    Superseded,
    item_sizes,
    recover_lost_cd,
    resume_points,
)
from companion.store.base import Ownership, RequestStatus, StaleOwner
from companion.store.sqlite import SQLiteRequestStore
from missions.clock import VirtualClock

IDS = [f"cd{i}" for i in range(5)]


@pytest.fixture
def store(tmp_path: Path) -> Iterator[SQLiteRequestStore]:
    s = SQLiteRequestStore(tmp_path / "requests.db")
    yield s
    s.close()


def owners_of_open(store: SQLiteRequestStore) -> Counter[str]:
    c: Counter[str] = Counter()
    for cd in IDS:
        for r in store.list(c_id_p=cd, statuses=list(OPEN_STATUSES)):
            c[r.r_id] += 1
    return c


def test_lost_client_requests_move_once_each_and_resume_where_they_were(
    store: SQLiteRequestStore,
) -> None:
    before = {r.r_id: r for r in populate(store, owners=IDS, n_active=120, n_pending=30, seed=1)}
    sf = StoreFleet(store, IDS)
    sf.step(3)
    victim = [r for r in before.values() if r.c_id_p == "cd0"]
    sf.fleet.kill("cd0")
    # Requests keep arriving at the survivors while the failover runs.
    rng = random.Random(9)
    arrivals = []
    for i in range(8):
        sf.step()
        r = make_request(
            rng, owner=IDS[1 + i % 4], status=RequestStatus.PENDING, t_wall_s=1.8e9 + i
        )
        store.put(r)
        arrivals.append(r)
    assert [(lo.cd_id, lo.detected_by) for lo in sf.fleet.losses] == [("cd0", "cd1")]
    rec = sf.recovery["cd1"].records[0].reassignment
    assert rec is not None and rec.lost == 0 and rec.duplicated == 0
    assert rec.reassigned == len(victim) == rec.n_active + rec.n_pending
    owners = owners_of_open(store)
    assert set(owners) == set(before) | {r.r_id for r in arrivals}  # zero lost
    assert max(owners.values()) == 1  # zero duplicated
    assert store.list(c_id_p="cd0", statuses=list(OPEN_STATUSES)) == []
    for r in arrivals:  # untouched by the recovery
        assert store.get(r.r_id).c_id_p == r.c_id_p  # type: ignore[union-attr]
    loss = sf.fleet.losses[0]
    for cd, ids in rec.moved.items():
        for p in resume_points(store=store, cd_id=cd, r_ids=ids):
            old = before[p.r_id]
            assert p.epoch == loss.epoch
            assert (p.ind, p.status, list(p.route)) == (old.ind, old.status, old.lambda_esc)
            assert p.lambda_f == (old.lambda_f if old.lambda_f is not None else old.lambda_d)
    assert sorted((cd, n) for cd, n, _, _ in sf.notified) == sorted(
        (cd, len(v)) for cd, v in rec.moved.items()
    )
    # The dead CD's last progress write (old epoch) is refused.
    moved_active = next(r for r in victim if r.status is RequestStatus.ACTIVE)
    with pytest.raises(StaleOwner):
        store.update_progress(
            moved_active.r_id,
            lambda_f=moved_active.lambda_d,
            t_f_s=1.9e9,
            ind=moved_active.ind,
            status=RequestStatus.ACTIVE,
            epoch=moved_active.epoch,
        )


def test_second_failure_moves_the_first_ones_again_under_a_newer_epoch(
    store: SQLiteRequestStore,
) -> None:
    orig = {
        r.r_id: r.c_id_p for r in populate(store, owners=IDS, n_active=60, n_pending=10, seed=2)
    }
    sf = StoreFleet(store, IDS)
    sf.step(3)
    sf.fleet.kill("cd0")
    sf.step(8)
    sf.fleet.kill("cd1")
    sf.step(10)
    assert [lo.cd_id for lo in sf.fleet.losses] == ["cd0", "cd1"]
    assert sf.recovery["cd2"].records[0].reassignment.reassigned > 0  # type: ignore[union-attr]
    owners = owners_of_open(store)
    assert len(owners) == 70 and max(owners.values()) == 1
    assert {r.c_id_p for r in store.list(statuses=list(OPEN_STATUSES))} <= {"cd2", "cd3", "cd4"}
    first, second = sf.fleet.losses
    now = {r.r_id: r for r in store.list(statuses=list(OPEN_STATUSES))}
    assert {now[k].epoch for k, o in orig.items() if o == "cd1"} == {second.epoch}
    assert {now[k].epoch for k, o in orig.items() if o == "cd0"} <= {first.epoch, second.epoch}
    assert {now[k].epoch for k, o in orig.items() if o not in ("cd0", "cd1")} == {0}


def test_partitioned_cd_that_heals_cannot_serve_moved_requests(store: SQLiteRequestStore) -> None:
    reqs = populate(store, owners=IDS, n_active=50, n_pending=0, seed=3)
    mine = [r for r in reqs if r.c_id_p == "cd3"]
    sf = StoreFleet(store, IDS)
    sf.step(3)
    sf.fleet.network.partition({"cd3"})  # cd3 alone, but (worst case) still reaching the store
    sf.step(6)
    assert [lo.cd_id for lo in sf.fleet.losses] == ["cd3"]
    # cd3 does not know: it keeps walking its evacuees and is refused on every one.
    refused = 0
    for r in mine:
        with pytest.raises(StaleOwner):
            store.update_progress(
                r.r_id,
                lambda_f=r.lambda_esc[r.ind],
                t_f_s=1.9e9,
                ind=r.ind + 1,
                status=RequestStatus.ACTIVE,
                epoch=r.epoch,
            )
        refused += 1
    assert refused == len(mine) > 0
    # And a request it accepted while cut off is not lost: the client's sweep moves it.
    late = make_request(random.Random(4), owner="cd3", status=RequestStatus.PENDING, t_wall_s=1.9e9)
    store.put(late)
    sf.step(1)
    assert store.get(late.r_id).c_id_p in {"cd0", "cd1", "cd2", "cd4"}  # type: ignore[union-attr]
    sf.fleet.network.heal()
    sf.step(4)
    assert sf.fleet.nodes["cd3"].role is Role.EVICTED
    owners = owners_of_open(store)
    assert len(owners) == 51 and max(owners.values()) == 1
    assert store.list(c_id_p="cd3", statuses=list(OPEN_STATUSES)) == []


def test_a_stale_client_reassignment_is_superseded(store: SQLiteRequestStore) -> None:
    populate(store, owners=["cd2", "cd3"], n_active=10, n_pending=0, seed=5)
    clock = VirtualClock()
    new = recover_lost_cd(
        store=store,
        lost_cd="cd2",
        survivors_loads_m={"cd3": 0.0, "cd4": 0.0},
        epoch=2_000_001,
        clock=clock,
    )
    assert new.reassigned == 5
    target = next(iter(new.moved))
    with pytest.raises(Superseded):  # the old term's client, late, moves them back
        recover_lost_cd(
            store=store,
            lost_cd=target,
            survivors_loads_m={"cd2": 0.0},
            epoch=1_000_002,
            clock=clock,
        )


def test_recovery_packing_is_optimal_on_a_small_real_batch(store: SQLiteRequestStore) -> None:
    populate(store, owners=["cd9"], n_active=7, n_pending=0, seed=6)
    loads = {"cd1": 1500.0, "cd2": 0.0, "cd3": 800.0}
    rec = recover_lost_cd(
        store=store, lost_cd="cd9", survivors_loads_m=loads, epoch=1_000_001, clock=VirtualClock()
    )
    sizes = item_sizes(store.list(statuses=[RequestStatus.ACTIVE]))
    _, opt = brute_force(sizes, loads)
    assert rec.packing is not None
    assert rec.packing.makespan_m <= opt * 1.05


def test_a_superseded_recovery_moves_none_on_any_survivor(store: SQLiteRequestStore) -> None:
    # A newer client already took one of cd2's requests; the stale client's batch for all
    # survivors is refused as a whole: nothing is split between the two reassignments.
    reqs = populate(store, owners=["cd2"], n_active=12, n_pending=4, seed=8)
    taken = reqs[5].r_id
    store.reassign([taken], new_c_id_p="cd6", epoch=2_000_001)
    before = {r.r_id: (r.c_id_p, r.epoch) for r in store.list()}
    stale = {r.r_id: r for r in reqs}
    stale[taken] = stale[taken].copy(c_id_p="cd2")

    class StaleView:
        """The stale client's view: it still sees ``taken`` on cd2 (its read was before the move)."""

        def owned(self, **kw: object) -> list[Ownership]:
            return sorted(
                (Ownership(r.r_id, r.c_id_p, r.epoch, r.status, r.len_m) for r in stale.values()),
                key=lambda o: o.r_id,
            )

        def __getattr__(self, name: str) -> object:
            return getattr(store, name)

    with pytest.raises(Superseded):
        recover_lost_cd(
            store=StaleView(),
            lost_cd="cd2",  # type: ignore[arg-type]
            survivors_loads_m={"cd3": 0.0, "cd4": 500.0, "cd5": 900.0},
            epoch=1_000_002,
            clock=VirtualClock(),
        )
    assert {r.r_id: (r.c_id_p, r.epoch) for r in store.list()} == before


class CountingStore(SQLiteRequestStore):
    """The real SQLite store, counting who read whose ownership."""

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self.owned_reads: Counter[str] = Counter()

    def owned(self, *, c_id_p: str, statuses=None):  # type: ignore[no-untyped-def]
        self.owned_reads[c_id_p] += 1
        return super().owned(c_id_p=c_id_p, statuses=statuses)


def test_only_the_client_and_the_next_in_line_warm_the_peers_ownership(tmp_path: Path) -> None:
    store = CountingStore(tmp_path / "fleet.sqlite")
    ids = ["cd0", "cd1", "cd2", "cd3", "cd4"]
    populate(store, owners=ids, n_active=20, n_pending=5)
    sf = StoreFleet(store, ids, static_loads={cd: 0.0 for cd in ids})
    sf.step(2)
    assert sf.fleet.clients() == ["cd0"]
    warmers = [cd for cd, rec in sf.recovery.items() if rec.warms_here()]
    assert warmers == ["cd0", "cd1"]  # the client and the first to stand when it is lost
    store.owned_reads.clear()
    sf.clock.advance(10.0)  # past warm_every_s, no beat in between
    for rec in sf.recovery.values():
        rec.warm()
    # Each warmer reads its 4 peers once: 8 reads a round, not 5 x 4 = 20.
    assert sum(store.owned_reads.values()) == 8
    assert store.owned_reads["cd0"] == 1 and store.owned_reads["cd1"] == 1
    # The client lost: cd1 becomes client and cd2 is next in line.
    sf.fleet.kill("cd0")
    sf.step(8)
    assert sf.fleet.clients() == ["cd1"]
    assert [cd for cd, rec in sf.recovery.items() if cd != "cd0" and rec.warms_here()] == [
        "cd1",
        "cd2",
    ]
