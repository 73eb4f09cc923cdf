"""The Rerouter on hand-made perimeters: cut ahead is replaced, cut behind is not, no way out is reported."""

from __future__ import annotations

import datetime as dt
import itertools
import json
import time
from typing import Any

import numpy as np
import shapely
import shapely.geometry
from reroute_common import MARGIN_M, PERSON, admit, walk
from shapely.ops import unary_union

from companion.cd.coordinator import Coordinator
from companion.cd.reroute import Rerouter, remaining_route
from companion.cd.service import CoordinatorService, GrpcBaseStation
from companion.escape import route_blocked
from companion.store.base import RequestStatus
from groundstation.basestation.service import BaseStationService
from groundstation.firemap import ConfirmationRule, FireMap, FireReport
from missions.fires import load_fire
from missions.geodesy import LocalENU, haversine_m
from missions.perimeter import Perimeter
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import bind, make_channel, make_server


def _disk(center: tuple[float, float], radius_m: float) -> Any:
    """A round (lon, lat) polygon of ``radius_m`` metres around a (lat, lon) point."""
    enu = LocalENU(lat0_deg=center[0], lon0_deg=center[1])
    disk = shapely.geometry.Point(0, 0).buffer(radius_m)
    return shapely.transform(
        disk, lambda xy: np.column_stack(enu.to_latlon(xy[:, 0], xy[:, 1])[::-1])
    )


def _version(extra: Any, vid: str, minutes: int = 10) -> Perimeter:
    base = load_fire("paradise", at="08:30")
    assert base.time_utc is not None
    return base.with_geometry(
        unary_union([base.geometry, extra]),
        version_id=vid,
        source="test",
        time_utc=base.time_utc + dt.timedelta(minutes=minutes),
    )


def _walked_far(cd: Coordinator, r_id: str) -> Any:
    walk(cd, 300.0)  # 450 m along the route at 1.5 m/s
    req = cd.store.get(r_id)
    assert req is not None and req.status is RequestStatus.ACTIVE and req.ind > 3
    return req


def test_a_cut_ahead_of_the_walker_is_replaced_and_one_behind_is_not(
    coordinator: Coordinator,
) -> None:
    cd = coordinator
    rr = Rerouter(cd, lookahead_s=())
    r_id = admit(cd, *PERSON)
    req = _walked_far(cd, r_id)
    pos, rest = req.lambda_f, remaining_route(req)
    assert pos is not None
    # behind: a fire spot on a passed waypoint, clear of everything still ahead
    behind = next(
        p
        for p in reversed(req.lambda_esc[: req.ind])
        if haversine_m(*p, *pos) > 150
        and not route_blocked(rest, _disk(p, 40.0), margin_m=MARGIN_M)
    )
    res = rr.apply(_version(_disk(behind, 40.0), "spot-behind"))
    after = cd.store.get(r_id)
    assert after is not None
    assert res.checked == 1 and res.rerouted == 0 and after.reroutes == 0
    assert after.lambda_esc == req.lambda_esc and after.ind == req.ind

    # ahead: a fire spot on the route 300 m ahead of the walker
    s = np.concatenate(
        [[0.0], np.cumsum([haversine_m(*a, *b) for a, b in itertools.pairwise(rest)])]
    )
    ahead = rest[int(np.searchsorted(s, 300.0))]
    spot = _disk(ahead, 40.0)
    res = rr.apply(_version(unary_union([_disk(behind, 40.0), spot]), "spot-ahead", minutes=20))
    new = cd.store.get(r_id)
    assert new is not None
    assert res.cut_by_fire == 1 and res.rerouted == 1 and new.reroutes == 1
    assert new.status is RequestStatus.ACTIVE and new.ind == 0 and new.epoch == req.epoch
    assert new.lambda_esc[0] == pos and new.lambda_f == pos  # from where the person is now
    assert not route_blocked(new.lambda_esc, spot, margin_m=MARGIN_M)
    assert (
        abs(new.len_m - sum(haversine_m(*a, *b) for a, b in itertools.pairwise(new.lambda_esc)))
        < 1.0
    )
    # the guided walk goes on along the new route
    walk(cd, 60.0)
    moved = cd.store.get(r_id)
    assert moved is not None and moved.ind > 0 and moved.lambda_f != pos
    assert not route_blocked(remaining_route(moved), spot, margin_m=MARGIN_M)


def test_no_way_out_reaches_the_base_station_with_the_position(coordinator: Coordinator) -> None:
    cd = coordinator
    bs = BaseStationService()
    server = make_server(max_workers=2)
    pbg.add_BaseStationServicer_to_server(bs, server)
    port = bind(server, "127.0.0.1:0")
    server.start()
    client = GrpcBaseStation(f"127.0.0.1:{port}", c_id=cd.c_id)
    cd.base_station = client
    try:
        rr = Rerouter(cd, lookahead_s=())
        r_id = admit(cd, *PERSON)
        req = _walked_far(cd, r_id)
        pos = req.lambda_f
        assert (
            pos is not None and haversine_m(pos[0], pos[1], *PERSON) > 100
        )  # it moved since detection
        ring = _disk(pos, 500.0).difference(_disk(pos, 300.0))  # every road out crosses fire
        res = rr.apply(_version(ring, "ring"))
        assert res.no_way_out == 1 and res.rerouted == 0
        assert [e.kind for e in res.events] == ["no_way_out"]
        got = bs.state.no_route
        assert len(got) == 1 and got[0].r_id == r_id and got[0].c_id == cd.c_id
        assert haversine_m(got[0].location.lat_deg, got[0].location.lon_deg, *pos) < 0.01
        assert "ring" in got[0].reason
        held = cd.store.get(r_id)
        assert held is not None and held.status is RequestStatus.PENDING and held.lambda_f == pos
    finally:
        client.close()
        server.stop(0)


def test_drone_fire_reports_become_a_version_that_reroutes_over_grpc(
    coordinator: Coordinator,
) -> None:
    cd = coordinator
    rr = Rerouter(cd, lookahead_s=())
    service = CoordinatorService(cd, on_perimeter=rr.on_update_perimeter)
    server = make_server(max_workers=2)
    pbg.add_CoordinatorServicer_to_server(service, server)
    port = bind(server, "127.0.0.1:0")
    server.start()
    try:
        r_id = admit(cd, *PERSON)
        req = _walked_far(cd, r_id)
        rest = remaining_route(req)
        target = rest[len(rest) // 2]
        fm = FireMap(
            current=load_fire("paradise", at="08:30"), rule=ConfirmationRule(buffer_m=50.0)
        )
        t = 1.7e9
        # one drone's single sighting never moves the perimeter
        assert (
            fm.report(FireReport(lat_deg=target[0], lon_deg=target[1], t_wall_s=t, drone_id="sd1"))
            is None
        )
        new = fm.report(
            FireReport(lat_deg=target[0] + 1e-4, lon_deg=target[1], t_wall_s=t + 1, drone_id="sd2")
        )
        assert new is not None and new.source == "drone-reports"
        assert route_blocked(rest, new, margin_m=0.0)
        with make_channel(f"127.0.0.1:{port}") as ch:
            ack = pbg.CoordinatorStub(ch).UpdatePerimeter(
                pb.UpdatePerimeterRequest(
                    version_id=new.version_id, geojson=json.dumps(new.to_feature())
                ),
                timeout=30,
            )
        assert ack.ok and "1 rerouted" in ack.detail
        after = cd.store.get(r_id)
        assert after is not None and after.reroutes == 1
        assert not route_blocked(remaining_route(after), new, margin_m=MARGIN_M)
        assert rr.results[-1].version_id == new.version_id
    finally:
        server.stop(0)


def test_requests_are_served_while_a_reroute_is_running(coordinator: Coordinator) -> None:
    cd = coordinator
    rr = Rerouter(cd, lookahead_s=())
    rr.apply(_version(_disk(PERSON, 1.0), "v1"))
    cd.start(tracker=False)
    try:
        # what a running apply() holds: the Rerouter's lock and the walk lock
        with rr._apply_lock, cd.walk_lock:
            r_id = cd.submit(
                s_id="sd0", t_d_s=cd.clock.wall(), lat_deg=PERSON[0] + 0.003, lon_deg=PERSON[1]
            ).r_id
            deadline = time.monotonic() + 20
            while not cd.idle() and time.monotonic() < deadline:
                time.sleep(0.01)
            got = cd.store.get(r_id)
            assert got is not None and got.status is RequestStatus.ACTIVE and got.lambda_esc
    finally:
        cd.stop()
