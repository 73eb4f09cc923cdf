"""Fuzzing every fleet service with protobuf messages, over real in-process gRPC servers.

Property: each call ends OK or with a status that names the problem
(INVALID_ARGUMENT, NOT_FOUND, ...) — never UNKNOWN or INTERNAL (a handler's
traceback); requests accepted before are still there afterwards.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import pytest
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import Message
from hypothesis import example, given
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "grpc"))
from grpc_servers import PARADISE, base_station_server, coordinator_server, submit_msg

from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.limits import MAX_MAP_ENTRIES, check_message
from missions.proto.rpc import make_channel

CLEAR = {
    grpc.StatusCode.OK,
    grpc.StatusCode.INVALID_ARGUMENT,
    grpc.StatusCode.NOT_FOUND,
    grpc.StatusCode.FAILED_PRECONDITION,
    grpc.StatusCode.PERMISSION_DENIED,
    grpc.StatusCode.UNAVAILABLE,
    grpc.StatusCode.UNIMPLEMENTED,
    grpc.StatusCode.RESOURCE_EXHAUSTED,
}

_TEXT = st.one_of(
    st.sampled_from(["", "sd0", "cd0", "cd1", "bs", "fire", "smoke", "cd", "sd", " "]),
    st.text(max_size=12),
    st.integers(100, 3000).map(lambda n: "x" * n),
)
_FLOAT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([PARADISE[0], PARADISE[1], 0.0, 0.5, 1.7e9]),
)


def message(desc: Any, depth: int = 0) -> st.SearchStrategy[Message]:
    """Any message of ``desc``'s type: every field maybe set, to values in and out of bounds."""
    cls = getattr(pb, desc.name)
    fields: dict[str, st.SearchStrategy[Any]] = {}
    for fd in desc.fields:
        mt = fd.message_type
        if mt is not None and mt.GetOptions().map_entry:
            fields[fd.name] = st.dictionaries(_TEXT, _FLOAT, max_size=3) | st.integers(30, 40).map(
                lambda n: {f"s{i}": 1.0 for i in range(n)}
            )
            continue
        if mt is not None:
            one: st.SearchStrategy[Any] = message(mt, depth + 1) if depth < 2 else st.just(None)
        elif fd.type in (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT):
            one = _FLOAT
        elif fd.type == FieldDescriptor.TYPE_STRING:
            one = _TEXT
        elif fd.type == FieldDescriptor.TYPE_BOOL:
            one = st.booleans()
        elif fd.type == FieldDescriptor.TYPE_ENUM:
            one = st.integers(0, 5)
        elif fd.type in (FieldDescriptor.TYPE_SINT32, FieldDescriptor.TYPE_INT32):
            one = st.integers(-(2**31), 2**31 - 1)
        elif fd.type == FieldDescriptor.TYPE_UINT32:
            one = st.integers(0, 2**32 - 1)
        else:
            one = st.integers(0, 2**64 - 1)
        if fd.is_repeated:
            fields[fd.name] = st.lists(one, max_size=3)  # oversized lists: the explicit examples
        else:
            fields[fd.name] = one

    @st.composite
    def build(draw: Any) -> Message:
        msg = cls()
        for name in (
            draw(st.sets(st.sampled_from(sorted(fields)), max_size=len(fields))) if fields else []
        ):
            value = draw(fields[name])
            fd = desc.fields_by_name[name]
            try:
                if fd.message_type is not None and fd.message_type.GetOptions().map_entry:
                    getattr(msg, name).update(value)
                elif fd.is_repeated:
                    getattr(msg, name).extend(v for v in value if v is not None)
                elif fd.message_type is not None:
                    if value is not None:
                        getattr(msg, name).CopyFrom(value)
                else:
                    setattr(msg, name, value)
            except (ValueError, TypeError):
                continue  # a value protobuf itself refuses to hold
        return msg

    return build()


def _call(channel: grpc.Channel, service: str, method: str, msg: Message) -> grpc.StatusCode:
    sd = pb.DESCRIPTOR.services_by_name[service].methods_by_name[method]
    out = getattr(pb, sd.output_type.name)
    fn = channel.unary_unary(
        f"/{pb.DESCRIPTOR.package}.{service}/{method}",
        request_serializer=lambda m: m.SerializeToString(),
        response_deserializer=out.FromString,
    )
    try:
        fn(msg, timeout=20)
    except grpc.RpcError as exc:
        assert exc.code() in CLEAR, f"{service}.{method}: {exc.code()}: {exc.details()}"
        return exc.code()
    return grpc.StatusCode.OK


@pytest.fixture(scope="module")
def cd(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[grpc.Channel, Any, str]]:
    with coordinator_server(tmp_path_factory.mktemp("cd"), on_perimeter=lambda r: "ok") as (
        target,
        svc,
        _,
    ):
        ch = make_channel(target)
        first = pbg.CoordinatorStub(ch).SubmitRequest(submit_msg(detection_id="kept"), timeout=10)
        yield ch, svc, first.r_id
        ch.close()


@pytest.fixture(scope="module")
def bs() -> Iterator[tuple[grpc.Channel, Any]]:
    with base_station_server(
        hover_planner=lambda c_ids: {c: PARADISE for c in c_ids},
        known_drones={"cd0": "cd", "cd1": "cd", "sd0": "sd"},
    ) as (target, svc):
        ch = make_channel(target)
        yield ch, svc
        ch.close()


def _fire(**kw: Any) -> pb.FireReport:
    return pb.FireReport(
        sd_id="sd0",
        t_wall_s=1.7e9,
        location=pb.LatLon(lat_deg=PARADISE[0], lon_deg=PARADISE[1]),
        conf=0.9,
        label="fire",
        **kw,
    )


def _stamped(n: int, value: float) -> pb.SubmitRequestRequest:
    # Away from the kept request: a new person, not merged into it as a duplicate.
    where = pb.LatLon(lat_deg=PARADISE[0] + 0.01 + n * 1e-5, lon_deg=PARADISE[1])
    m = submit_msg(detection_id=f"stamped-{n}-{value}", location=where)
    for i in range(n):
        m.stamps.mono_s[f"s{i}"] = value
    return m


COORDINATOR = [
    "SubmitRequest",
    "Heartbeat",
    "Reassign",
    "GetRequest",
    "ListRequests",
    "UpdatePerimeter",
]
BASE_STATION = ["ReportFire", "ReportLostDrone", "HoverPlan", "NoEscapeRoute"]


def _methods(service: str, names: list[str]) -> st.SearchStrategy[tuple[str, Message]]:
    sdesc = pb.DESCRIPTOR.services_by_name[service]
    return st.one_of(
        *[st.tuples(st.just(n), message(sdesc.methods_by_name[n].input_type)) for n in names]
    )


@example(call=("SubmitRequest", submit_msg(conf=float("nan"))))
@example(call=("SubmitRequest", _stamped(1, float("nan"))))
@example(call=("SubmitRequest", _stamped(5000, 1.0)))
@example(call=("UpdatePerimeter", pb.UpdatePerimeterRequest(version_id="v", geojson="[" * 5000)))
@example(call=("ListRequests", pb.ListRequestsRequest(page_size=2**32 - 1, page_token="\x00")))
@example(
    call=(
        "Reassign",
        pb.ReassignRequest(from_c_id="cd1", to_c_id="cd0", r_ids=["nope"], epoch=2**64 - 1),
    )
)
@given(call=_methods("Coordinator", COORDINATOR))
def test_coordinator(cd: tuple[grpc.Channel, Any, str], call: tuple[str, Message]) -> None:
    ch, svc, kept = cd
    method, msg = call
    _call(ch, "Coordinator", method, msg)
    assert svc.cd.store.get(kept) is not None  # nothing accepted before is lost
    for r in svc.cd.store.list():  # nothing out of bounds was taken
        assert all(math.isfinite(v) for v in (r.t_d_s, *r.lambda_d)), r
        assert len(r.stamps) <= 2 * MAX_MAP_ENTRIES and all(
            math.isfinite(v) for v in r.stamps.values()
        )


@example(call=("HoverPlan", pb.HoverPlanRequest(c_ids=[f"cd{i}" for i in range(10_000)])))
@example(call=("HoverPlan", pb.HoverPlanRequest(c_ids=["cd0", "cd0"])))
@example(call=("ReportLostDrone", pb.LostDrone(drone_id="ghost", role="sd", reported_by="cd0")))
@example(call=("ReportFire", _fire(outside_by_m=float("nan"))))
@example(
    call=(
        "ReportLostDrone",
        pb.LostDrone(drone_id="sd0", role="sd", reported_by="cd0", reason="x" * 100_000),
    )
)
@given(call=_methods("BaseStation", BASE_STATION))
def test_base_station(bs: tuple[grpc.Channel, Any], call: tuple[str, Message]) -> None:
    ch, svc = bs
    _call(ch, "BaseStation", *call)
    st_ = svc.state
    for kept in [*st_.fire_reports, *st_.lost_drones, *st_.no_route]:
        assert check_message(kept) is None, kept  # nothing out of bounds was taken
    for r in st_.fire_reports:
        assert 0.0 <= r.conf <= 1.0 and r.label in ("fire", "smoke")
    for lost in st_.lost_drones:
        assert lost.drone_id in ("cd0", "cd1", "sd0")


class RecordingFlight:
    """The SD's flight seam (companion.mavlink.flight.FlightLink) that records what it is told to fly."""

    def __init__(self) -> None:
        self.flown: list[tuple[list[Any], float]] = []

    def fly(self, items: Any, *, speed_mps: float, preloaded: bool = False) -> None:
        self.flown.append((list(items), speed_mps))

    def telemetry(self) -> Any:
        from companion.mavlink.flight import Telemetry

        return Telemetry(lat_deg=PARADISE[0], lon_deg=PARADISE[1], alt_m=40.0, t_wall_s=1.7e9)

    def finished(self) -> bool:
        return False

    def close(self) -> None:
        pass


@pytest.fixture(scope="module")
def sd(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[grpc.Channel, RecordingFlight]]:
    from companion.perception.sources import ImageFolderSource
    from companion.sd.drone import ServiceDrone, ServiceDroneService
    from companion.sd.labelled import LabelReplayDetector
    from missions.clock import VirtualClock
    from missions.proto.rpc import bind, make_server

    flight = RecordingFlight()
    drone = ServiceDrone(
        sd_id="sd0",
        flight=flight,
        frames=ImageFolderSource(tmp_path_factory.mktemp("frames")),
        detector=LabelReplayDetector(),
        clock=VirtualClock(),
        coordinators=[],
    )
    server = make_server(max_workers=2)
    pbg.add_ServiceDroneServicer_to_server(ServiceDroneService(drone), server)
    port = bind(server, "127.0.0.1:0")
    server.start()
    ch = make_channel(f"127.0.0.1:{port}")
    yield ch, flight
    ch.close()
    server.stop(0)


@example(
    call=(
        "AssignMission",
        pb.MissionAssignment(sd_id="sd0", items=[pb.MissionItemMsg(seq=0, z=float("nan"))]),
    )
)
@example(
    call=(
        "AssignMission",
        pb.MissionAssignment(sd_id="sd0", items=[pb.MissionItemMsg(seq=0)], speed_mps=float("inf")),
    )
)
@example(call=("Heartbeat", pb.SdHeartbeatRequest(sender_id="cd0", t_wall_s=float("nan"))))
@given(call=_methods("ServiceDrone", ["Heartbeat", "AssignMission"]))
def test_service_drone(sd: tuple[grpc.Channel, RecordingFlight], call: tuple[str, Message]) -> None:
    ch, flight = sd
    before = len(flight.flown)
    code = _call(ch, "ServiceDrone", *call)
    if call[0] == "AssignMission" and code is grpc.StatusCode.OK:
        items, speed = flight.flown[-1]
        assert len(flight.flown) == before + 1 and 0 < speed <= 30
        assert all(math.isfinite(it.z) for it in items)
    else:
        assert len(flight.flown) == before
