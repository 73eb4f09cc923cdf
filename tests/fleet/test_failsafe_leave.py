"""A CD whose autopilot takes over leaves the fleet: its requests move by the failover's own
move and nobody waits for the heartbeat timeout (fleet logic on virtual time, a real SQLite
store; the SITL version is tests/fleet/test_autopilot_failsafe.py)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import pytest
from fleet_helpers import CFG, StoreFleet, populate

from companion.fleet.election import Role
from companion.fleet.failsafe import leave_fleet
from companion.fleet.recovery import OPEN_STATUSES
from companion.store.sqlite import SQLiteRequestStore

IDS = ["cd0", "cd1", "cd2", "cd3"]


@pytest.fixture
def store(tmp_path: Path) -> Iterator[SQLiteRequestStore]:
    s = SQLiteRequestStore(tmp_path / "requests.db")
    yield s
    s.close()


def open_owners(store: SQLiteRequestStore) -> dict[str, str]:
    return {r.r_id: r.c_id_p for r in store.list(statuses=list(OPEN_STATUSES))}


def member(sf: StoreFleet, cd: str) -> SimpleNamespace:
    return SimpleNamespace(node=sf.fleet.nodes[cd], recovery=sf.recovery[cd])


def test_a_server_that_leaves_is_dropped_on_the_next_beat_and_its_requests_move(
    store: SQLiteRequestStore,
) -> None:
    populate(store, owners=IDS, n_active=40, n_pending=12, seed=3)
    sf = StoreFleet(store, IDS, static_loads={cd: 1000.0 for cd in IDS})
    sf.step(3)
    mine = {r for r, o in open_owners(store).items() if o == "cd2"}
    refused: list[str] = []
    left = leave_fleet(
        member(sf, "cd2"),
        reason="autopilot failsafe: mode RTL",
        clock=sf.clock,
        refuse=refused.append,
    )
    assert (
        not left.was_client and left.moved is None and refused == ["autopilot failsafe: mode RTL"]
    )
    sf.step(1)  # one interval, not the 3-interval timeout: the client heard "leaving"
    loss = sf.fleet.losses[-1]
    assert loss.cd_id == "cd2" and loss.leaving and loss.silent_for_s < CFG.timeout_s
    assert sf.fleet.nodes["cd0"].members == ("cd0", "cd1", "cd3")
    owners = open_owners(store)
    assert mine and {owners[r] for r in mine} <= {"cd0", "cd1", "cd3"}  # bin-packed, none lost
    assert len({owners[r] for r in mine}) > 1
    assert "cd2" not in owners.values()
    assert sf.fleet.nodes["cd2"].role is Role.EVICTED


def test_a_client_that_leaves_moves_its_requests_itself_before_anyone_elects(
    store: SQLiteRequestStore,
) -> None:
    populate(store, owners=IDS, n_active=40, n_pending=12, seed=4)
    sf = StoreFleet(store, IDS, static_loads={cd: 1000.0 for cd in IDS})
    sf.step(3)
    assert sf.fleet.clients() == ["cd0"]
    mine = {r for r, o in open_owners(store).items() if o == "cd0"}
    left = leave_fleet(member(sf, "cd0"), reason="autopilot failsafe: mode LAND", clock=sf.clock)
    assert left.was_client and left.moved is not None and left.moved.reassigned == len(mine)
    owners = open_owners(store)
    assert "cd0" not in owners.values() and len(owners) == 52  # moved at once, nothing lost
    # The others elect a client after the timeout, as for any lost client, and drop cd0.
    sf.step(8)
    clients = sf.fleet.clients(acting=True)
    assert clients and clients != ["cd0"]
    assert "cd0" not in sf.fleet.nodes[clients[0]].members
    assert "cd0" not in open_owners(store).values()
