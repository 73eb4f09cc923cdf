"""In-process fleet servers for the RPC tests: a real coordinator on SQLite and a base station."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import grpc

from companion.cd.coordinator import Coordinator
from companion.cd.service import CoordinatorService
from companion.escape.route import NoEscapeRoute
from companion.store.sqlite import SQLiteRequestStore
from groundstation.basestation.service import BaseStationService
from missions.clock import VirtualClock
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import FleetTLS, bind, make_channel, make_server

PARADISE = (39.76, -121.62)


class NeverRoutes:
    """A planner that finds no route: each request is stored PENDING in one write."""

    name = "never"

    def route(self, lat_deg: float, lon_deg: float) -> Any:
        raise NoEscapeRoute((lat_deg, lon_deg), [], "not started")


@contextmanager
def coordinator_server(
    tmp: Path,
    *,
    tls: FleetTLS | None = None,
    on_perimeter: Any = None,
    service_cls: type[CoordinatorService] = CoordinatorService,
    **server_kw: Any,
) -> Iterator[tuple[str, CoordinatorService, grpc.Server]]:
    """A CD (``cd0``) whose SubmitRequest writes a real SQLite store; yields host:port."""
    store = SQLiteRequestStore(tmp / "cd0.sqlite")
    cd = Coordinator(c_id="cd0", planner=NeverRoutes(), store=store, clock=VirtualClock())
    svc = service_cls(cd, on_perimeter=on_perimeter)
    server = make_server(**server_kw)
    pbg.add_CoordinatorServicer_to_server(svc, server)
    port = bind(server, "127.0.0.1:0", tls=tls)
    server.start()
    try:
        yield f"127.0.0.1:{port}", svc, server
    finally:
        server.stop(0)
        store.close()


@contextmanager
def base_station_server(
    *, tls: FleetTLS | None = None, **svc_kw: Any
) -> Iterator[tuple[str, BaseStationService]]:
    svc = BaseStationService(**svc_kw)
    server = make_server(max_workers=2)
    pbg.add_BaseStationServicer_to_server(svc, server)
    port = bind(server, "127.0.0.1:0", tls=tls)
    server.start()
    try:
        yield f"127.0.0.1:{port}", svc
    finally:
        server.stop(0)
        svc.close()


def coordinator_stub(target: str, tls: FleetTLS | None = None) -> Any:
    return pbg.CoordinatorStub(make_channel(target, tls=tls))


def submit_msg(
    s_id: str = "sd0", *, detection_id: str = "d1", **kw: Any
) -> pb.SubmitRequestRequest:
    fields: dict[str, Any] = {
        "t_d_s": 1_700_000_000.0,
        "location": pb.LatLon(lat_deg=PARADISE[0], lon_deg=PARADISE[1]),
        "conf": 0.8,
        "detector": "label-replay",
    }
    msg = pb.SubmitRequestRequest(s_id=s_id, detection_id=detection_id, **{**fields, **kw})
    msg.stamps.mono_s["detected"] = 1.0
    return msg
