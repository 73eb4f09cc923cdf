"""The Coordinator gRPC service around :class:`~companion.cd.coordinator.Coordinator`.

Bad input is answered with INVALID_ARGUMENT and a message naming the field.
Heartbeats and perimeter updates are delegated to hooks so the fleet layer
(companion/fleet: election, recovery) and the replanner plug in without
changing this service.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence

import grpc

from companion.cd.coordinator import Coordinator, CoordinatorError
from companion.escape.modes import MODES
from companion.store.base import LatLon, Request, RequestStatus
from missions.errors import InputError
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import (
    FleetTLS,
    abort_invalid,
    abort_not_taken,
    abort_status,
    make_channel,
    merged_loads,
    require_all,
    require_latlon,
    require_text,
    require_time,
)

log = logging.getLogger(__name__)

LIST_PAGE_DEFAULT = 500
LIST_PAGE_MAX = 1000
LIST_PAGE_BYTES = 2 * 1024 * 1024  # well under gRPC's 4 MiB message limit

_STATUS_TO_PB = {
    RequestStatus.PENDING: pb.PENDING,
    RequestStatus.ACTIVE: pb.ACTIVE,
    RequestStatus.PROCESSED: pb.PROCESSED,
}
_STATUS_FROM_PB = {v: k for k, v in _STATUS_TO_PB.items()}

# The fleet layer (companion/fleet) answers heartbeats; it may return the reply (the load is filled in).
HeartbeatHook = Callable[[pb.HeartbeatRequest], "pb.HeartbeatReply | None"]
PerimeterHook = Callable[[pb.UpdatePerimeterRequest], str]


def _ll(p: LatLon | None) -> pb.LatLon | None:
    return None if p is None else pb.LatLon(lat_deg=p[0], lon_deg=p[1])


def stamps_to_pb(stamps: dict[str, float]) -> pb.Stamps:
    mono = {k: v for k, v in stamps.items() if "@" not in k}
    wall = {k.split("@", 1)[0]: v for k, v in stamps.items() if k.endswith("@wall")}
    return pb.Stamps(mono_s=mono, wall_s=wall)


def stamps_from_pb(msg: pb.Stamps) -> dict[str, float]:
    out = dict(msg.mono_s)
    out.update({f"{k}@wall": v for k, v in msg.wall_s.items()})
    return out


def request_to_pb(req: Request) -> pb.RequestRecord:
    """The paper's tuple as a RequestRecord."""
    rec = pb.RequestRecord(
        r_id=req.r_id,
        t_d_s=req.t_d_s,
        t_e_s=req.t_e_s or 0.0,
        lambda_d=_ll(req.lambda_d),
        lambda_s=[pb.LatLon(lat_deg=a, lon_deg=b) for a, b in req.lambda_s],
        s_id=req.s_id,
        c_id_e=req.c_id_e,
        c_id_p=req.c_id_p,
        lambda_esc=[pb.LatLon(lat_deg=a, lon_deg=b) for a, b in req.lambda_esc],
        t_f_s=req.t_f_s or 0.0,
        ind=req.ind,
        len_m=req.len_m,
        status=_STATUS_TO_PB[req.status],
        safe_zone_id=req.safe_zone_id or "",
        epoch=req.epoch,
        reroutes=req.reroutes,
        stamps=stamps_to_pb(req.stamps),
        travel_mode=req.travel_mode or "",
    )
    if req.lambda_f is not None:
        rec.lambda_f.CopyFrom(pb.LatLon(lat_deg=req.lambda_f[0], lon_deg=req.lambda_f[1]))
    return rec


def request_from_pb(rec: pb.RequestRecord) -> Request:
    return Request(
        r_id=rec.r_id,
        t_d_s=rec.t_d_s,
        lambda_d=(rec.lambda_d.lat_deg, rec.lambda_d.lon_deg),
        s_id=rec.s_id,
        c_id_e=rec.c_id_e,
        c_id_p=rec.c_id_p,
        status=_STATUS_FROM_PB.get(rec.status, RequestStatus.PENDING),
        t_e_s=rec.t_e_s or None,
        lambda_s=[(p.lat_deg, p.lon_deg) for p in rec.lambda_s],
        lambda_esc=[(p.lat_deg, p.lon_deg) for p in rec.lambda_esc],
        lambda_f=(rec.lambda_f.lat_deg, rec.lambda_f.lon_deg) if rec.HasField("lambda_f") else None,
        t_f_s=rec.t_f_s or None,
        ind=rec.ind,
        len_m=rec.len_m,
        safe_zone_id=rec.safe_zone_id or None,
        epoch=rec.epoch,
        reroutes=rec.reroutes,
        stamps=stamps_from_pb(rec.stamps),
        travel_mode=rec.travel_mode or None,
    )


class CoordinatorService(pbg.CoordinatorServicer):
    """gRPC face of one coordinator drone."""

    def __init__(
        self,
        coordinator: Coordinator,
        *,
        on_heartbeat: HeartbeatHook | None = None,
        on_perimeter: PerimeterHook | None = None,
        on_add_zone: Callable[[pb.AddSafeZoneRequest], str] | None = None,
    ) -> None:
        self.cd = coordinator
        self.on_heartbeat = on_heartbeat
        self.on_perimeter = on_perimeter
        self.on_add_zone = on_add_zone  # the live map's new safe zones (companion.cd.zones)
        self.last_loads: dict[str, pb.CdLoad] = {}  # the heartbeat client's latest load list

    def _own_load(self) -> pb.CdLoad:
        load_m, n = self.cd.load()
        return pb.CdLoad(
            c_id=self.cd.c_id, load_m=load_m, active_requests=n, t_wall_s=self.cd.clock.wall()
        )

    def SubmitRequest(
        self,
        request: pb.SubmitRequestRequest,
        context: grpc.ServicerContext,
    ) -> pb.SubmitRequestReply:
        require_text(context, "s_id", request.s_id)
        require_time(context, "t_d_s", request.t_d_s)
        lat, lon = require_latlon(
            context,
            "location",
            request.location.lat_deg,
            request.location.lon_deg,
            present=request.HasField("location"),
        )
        if not 0.0 <= request.conf <= 1.0:
            abort_invalid(context, "conf", f"{request.conf} is not a confidence in [0, 1]")
        if request.travel_mode not in ("", *MODES):
            abort_invalid(
                context, "travel_mode", f"{request.travel_mode!r} is not foot, car or empty"
            )
        stamps = stamps_from_pb(request.stamps)
        try:
            res = self.cd.submit(
                s_id=request.s_id,
                t_d_s=request.t_d_s,
                lat_deg=lat,
                lon_deg=lon,
                detection_id=request.detection_id,
                stamps=stamps,
                proposed_r_id=request.proposed_r_id,
                attempt=request.attempt,
                travel_mode=request.travel_mode,
            )
        except CoordinatorError as exc:
            # submit raises only before anything is stored (or after undoing its dedup entry)
            abort_not_taken(context, str(exc))
        return pb.SubmitRequestReply(r_id=res.r_id, duplicate=res.duplicate, c_id_e=self.cd.c_id)

    def Heartbeat(
        self, request: pb.HeartbeatRequest, context: grpc.ServicerContext
    ) -> pb.HeartbeatReply:
        override = self.__dict__.get("Heartbeat")
        if override is not None:
            # companion.fleet attached its node (fleet_coordinator_service) after the server
            # registered this bound method: hand the beat to it.
            reply: pb.HeartbeatReply = override(request, context)
            return reply
        require_text(context, "sender_id", request.sender_id)
        for i, load in enumerate(request.loads):
            if not load.c_id:
                abort_invalid(context, f"loads[{i}].c_id", "must not be empty")
            if load.load_m < 0:
                abort_invalid(context, f"loads[{i}].load_m", f"{load.load_m} is negative")
        self.last_loads = merged_loads(self.last_loads, request.loads)
        reply = self.on_heartbeat(request) if self.on_heartbeat is not None else None  # type: ignore[assignment]
        if reply is None:
            reply = pb.HeartbeatReply(
                responder_id=self.cd.c_id,
                seq=request.seq,
                t_wall_s=self.cd.clock.wall(),
                client_id=request.client_id,
                term=request.term,
                accepted=True,
            )
        if not reply.HasField("load"):
            reply.load.CopyFrom(self._own_load())
        return reply

    def Reassign(
        self, request: pb.ReassignRequest, context: grpc.ServicerContext
    ) -> pb.ReassignReply:
        require_text(context, "from_c_id", request.from_c_id)
        if request.to_c_id and request.to_c_id != self.cd.c_id:
            abort_invalid(
                context,
                "to_c_id",
                f"{request.to_c_id!r} is not this coordinator ({self.cd.c_id!r})",
            )
        r_ids = require_all(context, "r_ids", request.r_ids)
        if not r_ids:
            abort_invalid(context, "r_ids", "must list at least one request")
        accepted, unknown = self.cd.take_over(r_ids, epoch=int(request.epoch))
        return pb.ReassignReply(
            accepted_r_ids=accepted, unknown_r_ids=unknown, load=self._own_load()
        )

    def GetRequest(
        self, request: pb.GetRequestRequest, context: grpc.ServicerContext
    ) -> pb.RequestRecord:
        require_text(context, "r_id", request.r_id)
        req = self.cd.get(request.r_id)
        if req is None:
            abort_status(context, grpc.StatusCode.NOT_FOUND, f"r_id: no request {request.r_id!r}")
        return request_to_pb(req)

    def ListRequests(
        self,
        request: pb.ListRequestsRequest,
        context: grpc.ServicerContext,
    ) -> pb.ListRequestsReply:
        statuses: list[RequestStatus] = []
        for i, s in enumerate(request.statuses):
            if s not in _STATUS_FROM_PB:
                abort_invalid(context, f"statuses[{i}]", f"{s} is not PENDING, ACTIVE or PROCESSED")
            statuses.append(_STATUS_FROM_PB[s])
        if request.page_size > LIST_PAGE_MAX:
            abort_invalid(context, "page_size", f"{request.page_size} is more than {LIST_PAGE_MAX}")
        size = request.page_size or LIST_PAGE_DEFAULT
        reqs = self.cd.store.list(c_id_p=request.c_id_p or None, statuses=statuses or None)
        after = request.page_token
        page = sorted((r for r in reqs if r.r_id > after), key=lambda r: r.r_id)
        reply = pb.ListRequestsReply()
        used = 0
        for r in page[:size]:
            rec = request_to_pb(r)
            n = rec.ByteSize()
            if n > LIST_PAGE_BYTES:  # a record stored before intake was bounded: send it slim
                rec.ClearField("stamps")
                n = rec.ByteSize()
            if reply.requests and used + n > LIST_PAGE_BYTES:
                break
            reply.requests.append(rec)
            used += n
        if len(reply.requests) < len(page):
            reply.next_page_token = reply.requests[-1].r_id
        return reply

    def UpdatePerimeter(
        self, request: pb.UpdatePerimeterRequest, context: grpc.ServicerContext
    ) -> pb.Ack:
        require_text(context, "version_id", request.version_id)
        require_text(context, "geojson", request.geojson)
        if self.on_perimeter is None:
            abort_status(
                context,
                grpc.StatusCode.UNIMPLEMENTED,
                "this coordinator has no perimeter handler (replanning)",
            )
        try:
            detail = self.on_perimeter(request)
        except InputError as exc:  # unreadable GeoJSON or geometry: nothing changed
            abort_invalid(context, "geojson", str(exc))
        return pb.Ack(ok=True, detail=detail)

    def AddSafeZone(self, request: pb.AddSafeZoneRequest, context: grpc.ServicerContext) -> pb.Ack:
        require_text(context, "zone_id", request.zone_id)
        require_latlon(
            context,
            "location",
            request.location.lat_deg,
            request.location.lon_deg,
            present=request.HasField("location"),
        )
        if self.on_add_zone is None:
            abort_status(
                context, grpc.StatusCode.UNIMPLEMENTED, "this coordinator takes no new safe zones"
            )
        try:
            detail = self.on_add_zone(request)
        except InputError as exc:  # it exists, or cannot be snapped: nothing changed
            abort_invalid(context, "location" if "exists" not in str(exc) else "zone_id", str(exc))
        return pb.Ack(ok=True, detail=detail)


class GrpcBaseStation:
    """A coordinator's client of the BaseStation service (``NoEscapeRoute``, ``ReportLostDrone``)."""

    def __init__(
        self, target: str, *, c_id: str, tls: FleetTLS | None = None, timeout_s: float = 5.0
    ) -> None:
        self.c_id = c_id
        self.timeout_s = timeout_s
        self._channel = make_channel(target, tls=tls)
        self._stub = pbg.BaseStationStub(self._channel)

    def no_escape_route(self, request: Request, *, tried_zones: Sequence[str], reason: str) -> None:
        self._stub.NoEscapeRoute(
            pb.NoEscapeRouteReport(
                r_id=request.r_id,
                s_id=request.s_id,
                c_id=self.c_id,
                location=_ll(request.lambda_d),
                tried_zones=list(tried_zones),
                reason=reason,
                t_wall_s=time.time(),
            ),
            timeout=self.timeout_s,
        )

    def close(self) -> None:
        self._channel.close()
