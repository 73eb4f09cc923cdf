"""SD missions follow the perimeter: the Camp Fire's 10:00 version after SDs flew half of 08:30.

Real inputs: the shipped Paradise perimeters, the plan's outline rule and spacing, the
re-partition and its energy check, the mission items the SDs would receive.
"""

from __future__ import annotations

import asyncio
from collections import Counter
from collections.abc import Sequence

import pytest

from groundstation.replan import survey_waypoints
from groundstation.replan.perimeter_follow import (
    COVERED_M,
    replan_for_perimeter,
    unsurveyed_waypoints,
)
from groundstation.replan.waypoints import flown_waypoints
from missions.clock import VirtualClock
from missions.energy import Airframe
from missions.fires import resolve_perimeter
from missions.geodesy import haversine_m, path_length_m
from missions.items import MAV_CMD_NAV_TAKEOFF, MissionItem
from missions.partition import InsufficientFleet
from missions.plan_items import sd_mission_items

BASE = (39.7596, -121.6219)
N_SD = 30


class Sink:
    def __init__(self) -> None:
        self.got: dict[str, list[MissionItem]] = {}

    async def upload_and_start(self, drone_id: str, items: Sequence[MissionItem]) -> None:
        self.got[drone_id] = list(items)


@pytest.fixture(scope="module")
def fleet() -> tuple:
    before = resolve_perimeter(fire="paradise", perimeter_path=None, at="08:30")
    after = resolve_perimeter(fire="paradise", perimeter_path=None, at="10:00")
    wps = unsurveyed_waypoints(before, flown=[])
    k = len(wps) // N_SD
    missions = {
        f"sd{i}": sd_mission_items(
            home_latlon=BASE, route_latlon=wps[i * k : (i + 1) * k], alt_m=40.0, speed_mps=5.0
        )
        for i in range(N_SD)
    }
    # Each SD half way along its route: the current item is the middle waypoint.
    seqs = {sd: survey_waypoints(items)[1][k // 2] for sd, items in missions.items()}
    positions = {sd: survey_waypoints(items)[0][k // 2] for sd, items in missions.items()}
    return before, after, missions, seqs, positions


def test_the_new_version_is_flown_where_not_yet_surveyed_within_each_battery(fleet: tuple) -> None:
    _, after, missions, seqs, positions = fleet
    sink = Sink()
    battery = {sd: 90.0 for sd in missions} | {"sd3": 22.0}  # sd3 is nearly at its reserve
    res = asyncio.run(
        replan_for_perimeter(
            perimeter=after,
            missions=missions,
            positions=positions,
            mission_seq=seqs,
            base_latlon=BASE,
            sink=sink,
            clock=VirtualClock(),
            battery_pct=battery,
            on_short="split",
        )
    )
    flown = [p for sd, items in missions.items() for p in flown_waypoints(items, seqs[sd])]
    everything = unsurveyed_waypoints(after, flown=[])
    todo = unsurveyed_waypoints(after, flown=flown)
    # The part the SDs flew (and that did not move) is not flown again; the rest is.
    assert 0 < len(todo) < len(everything)
    assert res.new_waypoints == len(todo)
    # Flown now or split off (announced), each waypoint once.
    flying = [p for route in res.parts.values() for p in route]
    split_off = [p for rest in res.left_over.values() for p in rest]
    assert Counter(flying) + Counter(split_off) == Counter(todo)
    # What each SD received is its part (degE7 in the mission items).
    for sd, route in res.parts.items():
        if route:
            got = survey_waypoints(sink.got[sd])[0]
            assert len(got) == len(route)
            assert max(haversine_m(*a, *b) for a, b in zip(got, route, strict=True)) < 0.1
    # The split legs fit: every uploaded sortie passes the planner's energy check.
    af = Airframe()
    for sd, items in sink.got.items():
        have = af.battery_wh * (battery[sd] / 100.0 - af.reserve_frac)
        route = survey_waypoints(items)[0]
        need = af.energy_wh(distance_m=path_length_m([positions[sd], *route, BASE]), speed_mps=5.0)
        assert need <= have * 1.001, f"{sd}'s sortie needs {need:.0f} Wh, has {have:.0f} Wh"
    assert "sd3" in res.left_over and len(res.parts["sd3"]) < len(res.left_over["sd3"])
    near = min(haversine_m(*p, *f) for p in todo[::50] for f in flown[::5])
    assert near > COVERED_M * 0.5
    # Every SD gets an airborne mission (no takeoff) and it was uploaded.
    assert sorted(res.uploaded) == sorted(sink.got) and not res.failed
    assert all(it.command != MAV_CMD_NAV_TAKEOFF for items in sink.got.values() for it in items)


def test_the_energy_check_refuses_when_told_to(fleet: tuple) -> None:
    _, after, missions, seqs, positions = fleet
    sink = Sink()
    battery = {sd: 90.0 for sd in missions} | {"sd3": 22.0}  # sd3 is nearly at its reserve
    with pytest.raises(InsufficientFleet, match="would need"):
        asyncio.run(
            replan_for_perimeter(
                perimeter=after,
                missions=missions,
                positions=positions,
                mission_seq=seqs,
                base_latlon=BASE,
                sink=sink,
                clock=VirtualClock(),
                battery_pct=battery,
            )
        )
    assert sink.got == {}  # nothing uploaded: the SDs keep missions they can finish
