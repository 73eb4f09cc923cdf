"""The BaseStation gRPC service: fire reports, lost drones, hover plans, requests without a route.

The base station keeps what it is told (and an optional JSON-lines log of it),
and hands fire reports to a perimeter hook: the merging of drone reports into a
new perimeter version (``groundstation.firemap``) plugs in there.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import grpc
from google.protobuf.json_format import MessageToDict

from groundstation.basestation.registry import PeerRegistry, handle_list_peers, handle_register
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.limits import MAX_FLEET
from missions.proto.rpc import (
    abort_invalid,
    abort_status,
    peer_caller,
    require_latlon,
    require_text,
    require_time,
)

LatLon = tuple[float, float]
HoverPlanner = Callable[[Sequence[str]], dict[str, LatLon]]
FireReportHook = Callable[[pb.FireReport], None]


@dataclass
class BaseStationState:
    """Everything the base station has been told, in arrival order."""

    fire_reports: list[pb.FireReport] = field(default_factory=list)
    lost_drones: list[pb.LostDrone] = field(default_factory=list)
    no_route: list[pb.NoEscapeRouteReport] = field(default_factory=list)
    no_route_resolved: dict[str, str] = field(default_factory=dict)  # r_id -> how
    perimeter_version: str = ""


class BaseStationService(pbg.BaseStationServicer):
    """Serves BaseStation.

    Parameters
    ----------
    hover_planner : c_ids -> hover point per CD (farthest-first over the fire, §4.2).
    on_fire_report : called for each accepted fire report (perimeter updates).
    on_lost_drone : called for each lost-drone report (replanning).
    log_path : JSON-lines record of every report.
    hover_alt_m : altitude of hover points.
    known_drones : drone id -> role ("cd"/"sd") of the fleet (e.g. :func:`fleet_roster` of the
        certificate folder); a lost-drone report or hover plan naming another id is refused.
        None: any id is taken (plaintext emulations without a roster).
    """

    def __init__(
        self,
        *,
        hover_planner: HoverPlanner | None = None,
        on_fire_report: FireReportHook | None = None,
        on_lost_drone: Callable[[pb.LostDrone], None] | None = None,
        log_path: str | Path | None = None,
        hover_alt_m: float = 60.0,
        known_drones: Mapping[str, str] | None = None,
    ) -> None:
        self.state = BaseStationState()
        self.known_drones = dict(known_drones) if known_drones is not None else None
        # The base station's coordinator (groundstation.basestation.fallback), once built.
        self.fallback: Any = None
        # The fire as the base station knows it now (groundstation.basestation.firefollow).
        self.current_perimeter: Any = None
        self.hover_planner = hover_planner
        self.on_fire_report = on_fire_report
        self.on_lost_drone = on_lost_drone
        self.hover_alt_m = hover_alt_m
        # The drone registry (groundstation.basestation.registry): Register / ListPeers.
        self.registry = PeerRegistry(
            known_drones=self.known_drones,
            on_change=self._registry_changed,
        )
        self._lock = threading.Lock()
        self._log: IO[str] | None = None
        if log_path is not None:
            Path(log_path).parent.mkdir(parents=True, exist_ok=True)
            self._log = open(log_path, "a", buffering=1)  # noqa: SIM115 - closed in close()

    def _record(self, kind: str, msg: Any) -> None:
        if self._log is not None:
            self.record(kind, MessageToDict(msg, preserving_proto_field_name=True))

    def record(self, kind: str, data: Mapping[str, Any]) -> None:
        """One JSON line in the log (reports, and what the base station did: ``sd_replan``)."""
        line = json.dumps({"kind": kind, "t_wall_s": time.time(), **data}, separators=(",", ":"))
        with self._lock:
            if self._log is not None:
                self._log.write(line + "\n")

    def _registry_changed(self, kind: str, drone_id: str) -> None:
        # The log keeps who joined and whose entry ran out (a drone that went silent);
        # a flying drone "moves" on every renewal, which the log leaves out.
        if kind in ("joined", "expired"):
            self._record(f"registry_{kind}", pb.Ack(ok=kind == "joined", detail=drone_id))

    def close(self) -> None:
        with self._lock:
            if self._log is not None:
                self._log.close()
                self._log = None

    def ReportFire(self, request: pb.FireReport, context: grpc.ServicerContext) -> pb.Ack:
        require_text(context, "sd_id", request.sd_id)
        require_time(context, "t_wall_s", request.t_wall_s)
        require_latlon(
            context,
            "location",
            request.location.lat_deg,
            request.location.lon_deg,
            present=request.HasField("location"),
        )
        if request.label not in ("fire", "smoke"):
            abort_invalid(context, "label", f"{request.label!r} is not 'fire' or 'smoke'")
        if not 0.0 <= request.conf <= 1.0:
            abort_invalid(context, "conf", f"{request.conf} is not a confidence in [0, 1]")
        with self._lock:
            self.state.fire_reports.append(request)
        self._record("fire_report", request)
        if self.on_fire_report is not None:
            self.on_fire_report(request)
        return pb.Ack(ok=True, detail=f"fire report {len(self.state.fire_reports)} taken")

    def ReportLostDrone(self, request: pb.LostDrone, context: grpc.ServicerContext) -> pb.Ack:
        require_text(context, "drone_id", request.drone_id)
        if request.role not in ("cd", "sd"):
            abort_invalid(context, "role", f"{request.role!r} is not 'cd' or 'sd'")
        require_text(context, "reported_by", request.reported_by)
        caller = peer_caller(context)
        self_report = request.drone_id == request.reported_by
        if (caller is not None and caller.role == "sd" and not self_report) or (
            self_report and request.cause != pb.LOSS_CAUSE_AUTOPILOT_FAILSAFE
        ):
            # A drone reports only its own autopilot's failsafe; losses of others come from CDs.
            abort_status(
                context,
                grpc.StatusCode.PERMISSION_DENIED,
                f"{request.reported_by} may report only itself, and only an autopilot failsafe",
            )
        if self.known_drones is not None:
            role = self.known_drones.get(request.drone_id)
            if role is None:
                abort_status(
                    context,
                    grpc.StatusCode.NOT_FOUND,
                    f"drone_id: {request.drone_id!r} is not a drone of this fleet",
                )
            if role != request.role:
                abort_invalid(
                    context, "role", f"{request.drone_id} is a {role}, not {request.role}"
                )
        with self._lock:
            self.state.lost_drones.append(request)
        self._record("lost_drone", request)
        if self.on_lost_drone is not None:
            self.on_lost_drone(request)
        return pb.Ack(ok=True, detail=f"{request.role} {request.drone_id} marked lost")

    def HoverPlan(
        self,
        request: pb.HoverPlanRequest,
        context: grpc.ServicerContext,
    ) -> pb.HoverPlanReply:
        if not request.c_ids:
            abort_invalid(context, "c_ids", "must list at least one coordinator")
        if len(request.c_ids) > MAX_FLEET:
            abort_invalid(
                context, "c_ids", f"{len(request.c_ids)} coordinators, more than {MAX_FLEET}"
            )
        seen: set[str] = set()
        for i, c in enumerate(request.c_ids):
            if not c.strip():
                abort_invalid(context, f"c_ids[{i}]", "must not be empty")
            if c in seen:
                abort_invalid(context, f"c_ids[{i}]", f"{c!r} is listed twice")
            seen.add(c)
            if self.known_drones is not None and self.known_drones.get(c) != "cd":
                abort_invalid(context, f"c_ids[{i}]", f"{c!r} is not a coordinator of this fleet")
        if self.hover_planner is None:
            abort_status(
                context, grpc.StatusCode.UNAVAILABLE, "this base station has no fire to plan over"
            )
        try:
            points = self.hover_planner(list(request.c_ids))
        except (ValueError, KeyError) as exc:
            abort_status(
                context,
                grpc.StatusCode.FAILED_PRECONDITION,
                f"no hover plan for {len(request.c_ids)} coordinators: {exc}",
            )
        reply = pb.HoverPlanReply(perimeter_version=self.state.perimeter_version)
        for c_id in request.c_ids:
            lat, lon = points[c_id]
            reply.points.add(
                c_id=c_id, position=pb.LatLon(lat_deg=lat, lon_deg=lon), alt_m=self.hover_alt_m
            )
        self._record("hover_plan", reply)
        return reply

    def NoEscapeRoute(
        self,
        request: pb.NoEscapeRouteReport,
        context: grpc.ServicerContext,
    ) -> pb.Ack:
        require_text(context, "r_id", request.r_id)
        require_text(context, "c_id", request.c_id)
        if self.known_drones is not None and self.known_drones.get(request.c_id) != "cd":
            abort_invalid(context, "c_id", f"{request.c_id!r} is not a coordinator of this fleet")
        require_latlon(
            context,
            "location",
            request.location.lat_deg,
            request.location.lon_deg,
            present=request.HasField("location"),
        )
        self.add_no_route(request)
        return pb.Ack(
            ok=True,
            detail=f"request {request.r_id} is on the operator's list; retried on each new fire",
        )

    def add_no_route(self, report: pb.NoEscapeRouteReport) -> None:
        with self._lock:
            self.state.no_route.append(report)
            self.state.no_route_resolved.pop(report.r_id, None)
        self._record("no_escape_route", report)

    def operator_list(self) -> list[pb.NoEscapeRouteReport]:
        """Requests with no way out, newest report per request, not resolved since."""
        with self._lock:
            latest = {r.r_id: r for r in self.state.no_route}
            return [r for k, r in latest.items() if k not in self.state.no_route_resolved]

    def resolve_no_route(self, r_id: str, *, how: str) -> None:
        with self._lock:
            self.state.no_route_resolved[r_id] = how
        self._record("no_route_resolved", pb.Ack(ok=True, detail=f"{r_id}: {how}"))

    @staticmethod
    def clock_wall() -> float:
        return time.time()

    def SubmitRequest(
        self, request: pb.SubmitRequestRequest, context: grpc.ServicerContext
    ) -> pb.SubmitRequestReply:
        """No CD answered the SD: the base station's own coordinator routes and stores it."""
        if self.fallback is None:
            abort_status(
                context,
                grpc.StatusCode.UNAVAILABLE,
                "this base station has no ground map and store to route with (gs serve --store)",
            )
        reply: pb.SubmitRequestReply = self.fallback.SubmitRequest(request, context)
        self._record("fallback_request", reply)
        return reply

    def Register(
        self, request: pb.RegisterRequest, context: grpc.ServicerContext
    ) -> pb.RegisterReply:
        return handle_register(self.registry, request, context)

    def ListPeers(self, request: pb.ListPeersRequest, context: grpc.ServicerContext) -> pb.PeerList:
        return handle_list_peers(self.registry, request, context)
