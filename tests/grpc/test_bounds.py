"""Bounded inputs at every service: oversized, NaN, duplicate and unknown values are refused
with the field named, and nothing already accepted is lost."""

from __future__ import annotations

import time
from pathlib import Path

import grpc
import pytest
from grpc_servers import (
    PARADISE,
    base_station_server,
    coordinator_server,
    coordinator_stub,
    submit_msg,
)

from companion.fleet.grpc_adapter import FleetHeartbeatServicer
from companion.fleet.membership import CoordinatorNode
from companion.store.base import Request
from missions.clock import VirtualClock
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import bind, make_channel, make_server


def _code(call: object, *args: object) -> tuple[grpc.StatusCode, str]:
    with pytest.raises(grpc.RpcError) as e:
        call(*args, timeout=10)  # type: ignore[operator]
    return e.value.code(), e.value.details() or ""


def test_oversized_stamps_are_refused_and_listing_keeps_working(tmp_path: Path) -> None:
    with coordinator_server(tmp_path) as (target, _svc, _):
        stub = coordinator_stub(target)
        ok = stub.SubmitRequest(submit_msg(detection_id="fine"), timeout=10)
        big = submit_msg(detection_id="big")
        for i in range(100_000):
            big.stamps.mono_s[f"stage{i}"] = float(i)
        code, why = _code(stub.SubmitRequest, big)
        assert code is grpc.StatusCode.INVALID_ARGUMENT
        assert why.startswith("stamps.mono_s: 100001 entries")
        long_id = submit_msg(detection_id="x" * 5000)
        assert _code(stub.SubmitRequest, long_id)[1].startswith("detection_id: 5000 characters")
        listed = stub.ListRequests(pb.ListRequestsRequest(), timeout=10).requests
        assert [r.r_id for r in listed] == [ok.r_id]


def test_records_stored_before_the_bound_still_list(tmp_path: Path) -> None:
    with coordinator_server(tmp_path) as (target, svc, _):
        for k in range(3):  # three 3 MB requests written before intake was bounded
            svc.cd.store.put(
                Request(
                    r_id=f"old{k}",
                    t_d_s=1.0,
                    lambda_d=PARADISE,
                    s_id="sd0",
                    c_id_e="cd0",
                    c_id_p="cd0",
                    stamps={f"s{i}": float(i) for i in range(100_000)},
                )
            )
        stub = coordinator_stub(target)
        got: list[str] = []
        token = ""
        for _ in range(10):
            page = stub.ListRequests(pb.ListRequestsRequest(page_token=token), timeout=30)
            got += [r.r_id for r in page.requests]
            token = page.next_page_token
            if not token:
                break
        assert got == ["old0", "old1", "old2"]


def test_list_requests_is_paged(tmp_path: Path) -> None:
    with coordinator_server(tmp_path) as (target, svc, _):
        ids = {
            svc.cd.submit(
                s_id="sd0",
                t_d_s=1.0,
                lat_deg=PARADISE[0] + 0.01 * i,  # apart: not merged as one person
                lon_deg=PARADISE[1],
                detection_id=str(i),
            ).r_id
            for i in range(25)
        }
        stub = coordinator_stub(target)
        pages = []
        token = ""
        while True:
            page = stub.ListRequests(
                pb.ListRequestsRequest(page_size=10, page_token=token), timeout=10
            )
            pages.append(len(page.requests))
            token = page.next_page_token
            if not token:
                break
        assert pages == [10, 10, 5]
        code, why = _code(stub.ListRequests, pb.ListRequestsRequest(page_size=5000))
        assert code is grpc.StatusCode.INVALID_ARGUMENT and why.startswith("page_size")
        all_ids = {r.r_id for r in stub.ListRequests(pb.ListRequestsRequest(), timeout=10).requests}
        assert all_ids == ids


@pytest.mark.parametrize("conf", [float("nan"), 1.5, -0.1, float("inf")])
def test_a_confidence_outside_0_1_or_nan_is_refused(tmp_path: Path, conf: float) -> None:
    with coordinator_server(tmp_path) as (target, svc, _):
        code, why = _code(coordinator_stub(target).SubmitRequest, submit_msg(conf=conf))
        assert code is grpc.StatusCode.INVALID_ARGUMENT and why.startswith("conf:")
        assert svc.cd.store.list() == []


def test_hover_plan_lost_drone_and_loads_are_checked() -> None:
    roster = {"cd0": "cd", "cd1": "cd", "sd0": "sd"}
    with base_station_server(
        hover_planner=lambda c_ids: {c: PARADISE for c in c_ids}, known_drones=roster
    ) as (target, svc):
        with make_channel(target) as ch:
            stub = pbg.BaseStationStub(ch)
            many = pb.HoverPlanRequest(c_ids=[f"cd{i}" for i in range(10_000)])
            code, why = _code(stub.HoverPlan, many)
            assert code is grpc.StatusCode.INVALID_ARGUMENT
            assert why == "c_ids: 10000 entries, more than the 256 allowed"
            code, why = _code(stub.HoverPlan, pb.HoverPlanRequest(c_ids=["cd0", "cd1", "cd0"]))
            assert code is grpc.StatusCode.INVALID_ARGUMENT and "listed twice" in why
            plan = stub.HoverPlan(pb.HoverPlanRequest(c_ids=["cd1", "cd0"]), timeout=10)
            assert [p.c_id for p in plan.points] == ["cd1", "cd0"]
            code, why = _code(
                stub.ReportLostDrone, pb.LostDrone(drone_id="cd9", role="cd", reported_by="cd0")
            )
            assert code is grpc.StatusCode.NOT_FOUND and "cd9" in why
            code, why = _code(
                stub.ReportLostDrone, pb.LostDrone(drone_id="sd0", role="cd", reported_by="cd0")
            )
            assert code is grpc.StatusCode.INVALID_ARGUMENT and why.startswith("role:")
            fire = pb.FireReport(
                sd_id="sd0",
                t_wall_s=time.time(),
                location=pb.LatLon(lat_deg=PARADISE[0], lon_deg=PARADISE[1]),
                conf=float("nan"),
                label="fire",
            )
            assert _code(stub.ReportFire, fire)[0] is grpc.StatusCode.INVALID_ARGUMENT
            fire.conf, fire.outside_by_m = 0.9, float("inf")
            assert _code(stub.ReportFire, fire)[1].startswith("outside_by_m:")
            fire.outside_by_m = 30.0
            assert stub.ReportFire(fire, timeout=10).ok
        assert svc.state.lost_drones == [] and len(svc.state.fire_reports) == 1


class _Silent:
    """A heartbeat transport that reaches no one (the node is only a server here)."""

    def send_beats(self, peers: list[str], beat: object, *, timeout_s: float) -> dict[str, object]:
        return {}

    def send_beat(self, peer_id: str, beat: object, *, timeout_s: float) -> object:
        raise AssertionError("not used")


def test_plaintext_heartbeats_refuse_strangers_and_absurd_terms() -> None:
    node = CoordinatorNode(
        cd_id="cd1",
        members=["cd0", "cd1", "cd2"],
        clock=VirtualClock(),
        transport=_Silent(),  # type: ignore[arg-type]
        load_fn=lambda: 0.0,
    )
    server = make_server(max_workers=2)
    pbg.add_CoordinatorServicer_to_server(FleetHeartbeatServicer(node), server)  # type: ignore[abstract]
    port = bind(server, "127.0.0.1:0")
    server.start()
    try:
        with make_channel(f"127.0.0.1:{port}") as ch:
            stub = pbg.CoordinatorStub(ch)
            huge = pb.HeartbeatRequest(
                sender_id="cd0", term=2**64 - 1, loads=[pb.CdLoad(c_id="cd0", load_m=0.0)]
            )
            code, why = _code(stub.Heartbeat, huge)
            assert code is grpc.StatusCode.PERMISSION_DENIED and why.startswith("term:")
            stranger = pb.HeartbeatRequest(sender_id="mallory", term=2)
            code, why = _code(stub.Heartbeat, stranger)
            assert code is grpc.StatusCode.PERMISSION_DENIED and "mallory" in why
            assert node.term == 1 and node.client_id == "cd0"
            ok = stub.Heartbeat(pb.HeartbeatRequest(sender_id="cd0", term=1), timeout=10)
            assert ok.accepted
    finally:
        server.stop(0)
