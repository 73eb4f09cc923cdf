"""SD loss: the unsurveyed perimeter is re-partitioned among survivors and flown over MAVLink."""

from __future__ import annotations

import asyncio
import random
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest

from groundstation.planning.fleet_plan import FleetPlan
from groundstation.planning.planner import plan_fleet
from groundstation.planning.replan import unsurveyed_from_plan
from groundstation.replan import (
    CoverageError,
    VehicleFleet,
    remaining_waypoints,
    replan_after_sd_loss,
)
from groundstation.replan.cd_loss import replan_after_cd_loss
from groundstation.replan.sd_loss import check_coverage
from missions.clock import SystemClock, VirtualClock
from missions.fires import load_fire
from missions.geodesy import haversine_m
from missions.items import MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_WAYPOINT, MissionItem
from missions.mavlink import Vehicle
from sitl.scenarios.plots import plot_hover_map, plot_repartition_map

LatLon = tuple[float, float]


class RecordingSink:
    """The MissionSink seam, keeping what each drone would get."""

    def __init__(self, fail: Sequence[str] = ()) -> None:
        self.got: dict[str, list[MissionItem]] = {}
        self.fail = set(fail)

    async def upload_and_start(self, drone_id: str, items: Sequence[MissionItem]) -> None:
        if drone_id in self.fail:
            raise ConnectionError("link down")
        self.got[drone_id] = list(items)


@pytest.fixture(scope="module")
def kenneth_plan() -> FleetPlan:
    return plan_fleet(perimeter=load_fire("kenneth"), n_sd=10, n_cd=3, base_latlon=None)


def progress(
    plan: FleetPlan, seed: int
) -> tuple[dict[str, int], dict[str, LatLon], dict[str, list[LatLon]]]:
    rng = random.Random(seed)
    flown = {s.drone_id: rng.randint(1, len(s.route_latlon) - 1) for s in plan.sd}
    pos = {s.drone_id: s.route_latlon[flown[s.drone_id] - 1] for s in plan.sd}
    rem = remaining_waypoints(
        missions={s.drone_id: s.route_latlon for s in plan.sd}, current_index=flown
    )
    return flown, pos, rem


def test_every_unsurveyed_waypoint_goes_to_exactly_one_survivor(
    kenneth_plan: FleetPlan, tmp_path: Path
) -> None:
    plan = kenneth_plan
    flown, pos, rem = progress(plan, seed=1)
    lost = plan.sd[3].drone_id
    unsurveyed = unsurveyed_from_plan(plan, surveyed=flown)
    sink = RecordingSink()
    res = asyncio.run(
        replan_after_sd_loss(
            lost=[lost],
            remaining=rem,
            positions=pos,
            unsurveyed=unsurveyed,
            base_latlon=plan.base_latlon,
            sink=sink,
            clock=VirtualClock(),
            alt_m=40.0,
        )
    )
    assert lost not in res.parts and sorted(res.parts) == sorted(set(pos) - {lost})
    flat = Counter(p for pts in res.parts.values() for p in pts)
    assert flat == Counter(unsurveyed)  # each once, none missing, none invented
    assert len(rem[lost]) > 0 and all(flat[p] == 1 for p in rem[lost])
    for sd, items in sink.got.items():
        assert items[0].seq == 0 and MAV_CMD_NAV_TAKEOFF not in [
            it.command for it in items
        ]  # airborne
        wps = [(it.lat_deg, it.lon_deg) for it in items if it.command == MAV_CMD_NAV_WAYPOINT][1:]
        assert [(round(a, 7), round(b, 7)) for a, b in wps] == [
            (round(a, 7), round(b, 7)) for a, b in res.parts[sd]
        ]
    assert sorted(res.uploaded) == sorted(sd for sd, pts in res.parts.items() if pts)
    # A survivor starts near where it is, not across the fire.
    starts = [haversine_m(*pos[sd], *pts[0]) for sd, pts in res.parts.items() if pts]
    assert sorted(starts)[len(starts) // 2] < 1500.0
    out = plot_repartition_map(
        before=rem, after=res.parts, lost=[lost], positions=pos, path=tmp_path / "rep.png"
    )
    assert out.stat().st_size > 10_000


def test_a_survivor_that_refuses_its_mission_is_named_and_the_others_still_fly(
    kenneth_plan: FleetPlan,
) -> None:
    from groundstation.replan import ReplanUploadError

    _flown, pos, rem = progress(kenneth_plan, seed=2)
    kw: dict[str, Any] = {
        "lost": [sorted(pos)[0]],
        "remaining": rem,
        "positions": pos,
        "base_latlon": kenneth_plan.base_latlon,
        "clock": VirtualClock(),
        "alt_m": 40.0,
    }
    dry = asyncio.run(replan_after_sd_loss(sink=RecordingSink(), **kw))
    sink = RecordingSink(fail=[max(dry.parts, key=lambda sd: len(dry.parts[sd]))])
    with pytest.raises(ReplanUploadError) as ei:
        asyncio.run(replan_after_sd_loss(sink=sink, **kw))
    assert list(ei.value.failed) == list(sink.fail)
    assert len(ei.value.done) == len(sink.got) > 0


def test_coverage_check_catches_a_dropped_waypoint() -> None:
    pts = [(34.0, -118.0), (34.001, -118.0), (34.002, -118.0)]
    check_coverage(pts, {"a": pts[:2], "b": pts[2:]})
    with pytest.raises(CoverageError, match="1 of 3 waypoint"):
        check_coverage(pts, {"a": pts[:2]})
    with pytest.raises(CoverageError, match="1 extra"):
        check_coverage(pts, {"a": pts, "b": pts[:1]})


def _run(coro: Any, timeout_s: float = 120.0) -> Any:
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


def test_new_missions_reach_the_flying_survivors_over_mavlink(
    kenneth_plan: FleetPlan, tmp_path: Path
) -> None:
    sitl = pytest.importorskip("sitl.vehicle")
    plan = kenneth_plan
    survivors = [s.drone_id for s in plan.sd[:3]]
    lost = plan.sd[3].drone_id
    _flown, pos, rem = progress(plan, seed=3)
    rem = {k: v for k, v in rem.items() if k in [*survivors, lost]}
    pos = {k: v for k, v in pos.items() if k in [*survivors, lost]}
    with sitl.SitlFleet(
        instances=3, home=plan.base_latlon, speedup=5.0, base_port=0, ekf_settle_s=2.0
    ) as fleet:

        async def go() -> tuple[Any, dict[str, list[int]], dict[str, str]]:
            vs = {
                sd: await Vehicle.connect(fleet.vehicles[i].url, clock=SystemClock())
                for i, sd in enumerate(survivors)
            }
            try:
                await asyncio.gather(*(v.takeoff(alt_m=40.0) for v in vs.values()))
                clock = SystemClock()
                t0 = clock.monotonic()
                res = await replan_after_sd_loss(
                    lost=[lost],
                    remaining=rem,
                    positions=pos,
                    base_latlon=plan.base_latlon,
                    sink=VehicleFleet(vs),
                    clock=clock,
                    alt_m=40.0,
                    detected_at_s=t0,
                )
                got = {
                    sd: [it.command for it in (await v.download_mission()).items]
                    for sd, v in vs.items()
                }
                modes = {sd: v.state.mode for sd, v in vs.items()}
                return res, got, modes
            finally:
                for v in vs.values():
                    await v.close()

        res, got, modes = _run(go())
    for sd in survivors:
        assert got[sd] == [it.command for it in res.missions[sd]]
        assert modes[sd] == "AUTO"
    assert Counter(p for pts in res.parts.values() for p in pts) == Counter(
        p for v in rem.values() for p in v
    )


def test_cd_loss_moves_survivors_to_new_hover_points(
    kenneth_plan: FleetPlan, tmp_path: Path
) -> None:
    class Moves:
        def __init__(self) -> None:
            self.sent: dict[str, tuple[float, float, float]] = {}

        async def goto(
            self, drone_id: str, *, lat_deg: float, lon_deg: float, alt_m: float
        ) -> None:
            self.sent[drone_id] = (lat_deg, lon_deg, alt_m)

    before = {c.drone_id: c.hover_latlon for c in kenneth_plan.cd}
    lost = kenneth_plan.cd[0].drone_id
    mover = Moves()
    perimeter = load_fire("kenneth")
    res = asyncio.run(
        replan_after_cd_loss(
            lost=[lost],
            perimeter=perimeter,
            positions=before,
            mover=mover,
            clock=VirtualClock(),
            alt_m=60.0,
        )
    )
    assert sorted(mover.sent) == sorted(set(before) - {lost}) == sorted(res.after)
    for cd, (lat, lon, alt) in mover.sent.items():
        assert alt == 60.0 and (lat, lon) == res.after[cd]
    assert len(set(res.after.values())) == len(res.after)
    out = plot_hover_map(
        before=before,
        after=res.after,
        lost=[lost],
        perimeter=perimeter,
        path=tmp_path / "hover.png",
    )
    assert out.stat().st_size > 10_000


def test_fleet_uploads_sent_ahead_arrive_exactly_once_with_loss(kenneth_plan: FleetPlan) -> None:
    # FLEET_RETRY sends items ahead of the vehicle's requests; over a lossy link the vehicle
    # must still end up with exactly our list, in order (read back and compared).
    sitl = pytest.importorskip("sitl.vehicle")
    from groundstation.planning.replan import repartition_missions
    from groundstation.replan.vehicles import FLEET_RETRY

    route = [p for s in kenneth_plan.sd for p in s.route_latlon][:60]
    items = repartition_missions({"sd-x": route}, base_latlon=kenneth_plan.base_latlon, alt_m=40.0)[
        "sd-x"
    ]
    assert len(items) > 3 * FLEET_RETRY.ahead
    with sitl.SitlFleet(
        instances=1,
        home=kenneth_plan.base_latlon,
        speedup=5.0,
        base_port=0,
        ekf_settle_s=0.5,
        loss_pct=3.0,
        seed=7,
    ) as fleet:

        async def go() -> list[int]:
            vs = [
                await Vehicle.connect(fv.url, clock=SystemClock(), retry=FLEET_RETRY)
                for fv in fleet.vehicles
            ]
            try:
                sent = await asyncio.gather(*(v.upload_mission(items, verify=True) for v in vs))
                return [len(x) for x in sent]
            finally:
                for v in vs:
                    await v.close()

        n_sent = _run(go())
    assert n_sent == [len(items)]
