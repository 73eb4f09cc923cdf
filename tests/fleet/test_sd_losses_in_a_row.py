"""SDs lost one after another, each while the previous re-partition uploads: nothing left unflown.

A re-partition computed after the first loss still gives parts to drones that are dead but
not yet detected; their uploads fail. When they are reported in turn, their parts (and none
of the earlier lost drones') must be spread over the drones that are really alive.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

import pytest

from groundstation.planning.fleet_plan import FleetPlan
from groundstation.planning.planner import plan_fleet
from groundstation.replan import LossResponder, SdReplan, survey_waypoints
from groundstation.replan.waypoints import unflown
from missions.clock import SystemClock
from missions.fires import load_fire
from missions.items import MissionItem


class Fleet:
    """A mission sink whose dead drones refuse the connection, as a killed companion does."""

    def __init__(self, state: dict[str, tuple[tuple[float, float], int]]) -> None:
        self.dead: set[str] = set()
        self.flying: dict[str, list[MissionItem]] = {}
        self.state = state  # what telemetry tells the base station: position, current item

    async def upload_and_start(self, drone_id: str, items: Sequence[MissionItem]) -> None:
        if drone_id in self.dead:
            raise ConnectionRefusedError(f"{drone_id}: connection refused")
        self.flying[drone_id] = list(items)
        self.state[drone_id] = (self.state[drone_id][0], 0)  # the new mission, from its start

    async def goto(self, drone_id: str, *, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        raise AssertionError("no CD is lost here")


@pytest.fixture(scope="module")
def plan() -> FleetPlan:
    return plan_fleet(perimeter=load_fire("kenneth"), n_sd=6, n_cd=3, base_latlon=None)


def _key(p: tuple[float, float]) -> tuple[float, float]:
    return round(p[0], 7), round(p[1], 7)


def test_three_sds_killed_during_the_re_partition_leave_no_waypoint_unflown(
    plan: FleetPlan,
) -> None:
    missions = {s.drone_id: list(s.items) for s in plan.sd}
    seqs = {}
    for k, s in enumerate(plan.sd):
        _, survey_seqs = survey_waypoints(s.items)
        seqs[s.drone_id] = survey_seqs[len(survey_seqs) // 3 + k]
    want: Counter[tuple[float, float]] = Counter()
    for sd, items in missions.items():
        want.update(_key(p) for p in unflown(items, seqs[sd]))
    # The state the base station has: each drone's last position and mission item.
    state = {
        sd: ((items[seqs[sd]].lat_deg, items[seqs[sd]].lon_deg), seqs[sd])
        for sd, items in missions.items()
    }
    fleet = Fleet(state)
    responder = LossResponder(
        missions=missions,
        hover={c.drone_id: c.hover_latlon for c in plan.cd},
        perimeter=load_fire("kenneth"),
        base_latlon=plan.base_latlon,
        sd_state=lambda: state,
        sink=fleet,
        mover=fleet,
        clock=SystemClock(),
    )
    try:
        a, b, c = (s.drone_id for s in plan.sd[1:4])
        fleet.dead |= {a, b, c}  # all three die; the base station hears of them one by one
        for sd in (a, b, c):
            responder.report(drone_id=sd, role="sd")
            responder.wait_idle()
        # The first two re-partitions reached some dead drones; the last one reached none.
        assert len(responder.errors) == 2
        last = responder.results[-1]
        assert isinstance(last, SdReplan) and last.failed == {}
        alive = set(missions) - {a, b, c}
        assert set(fleet.flying) <= alive and set(last.missions) <= alive
        got: Counter[tuple[float, float]] = Counter()
        for sd in last.missions:
            pts, _ = survey_waypoints(fleet.flying[sd])
            got.update(_key(p) for p in pts)
        assert got == want  # every waypoint unflown at the start, exactly once, on a live drone
    finally:
        responder.close()
