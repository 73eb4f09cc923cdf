"""The base station as the coordinator of last resort (§3.3): route, store, hand back.

When no CD answers an SD, the SD's outbox sends the detection to the base station
(``BaseStation.SubmitRequest``). The base station then runs the coordinator's own
pipeline (:class:`companion.cd.coordinator.Coordinator`: the same planner on the same
ground map, the same one write into the same replicated store) under its own id,
and it is the fleet's witness (:mod:`companion.fleet.witness`): a voter that keeps
the fleet live down to one CD and takes the last CD's requests when it dies.

What it owns goes back to the CDs by the failover's own ownership move
(``recover_lost_cd``): when it holds the fleet alone, to the first CD that answers;
otherwise on every heartbeat interval while it hears the CDs' client
(:meth:`companion.fleet.recovery.RecoveryService.sweep`).

Requests without a way out (``NoEscapeRoute`` from any CD, or from this pipeline)
are on the operator's list (:meth:`BaseStationService.operator_list`) and are
retried on every new perimeter version (``UpdatePerimeter`` pushed here as to a CD):
one that routes now is taken over here, routed and handed back like the rest.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

from companion.escape.route import NoEscapeRoute, OutsideGroundMap
from companion.store.base import Request, RequestStatus, StoreError
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg

if TYPE_CHECKING:
    from companion.cd.runtime import CoordinatorProcess
    from groundstation.basestation.service import BaseStationService
    from missions.perimeter import Perimeter

log = logging.getLogger(__name__)


@dataclass
class FallbackConfig:
    """What the base station needs to route: the CDs' store, ground map and safe zones."""

    store_uri: str
    groundmap_path: str
    safe_zones_path: str
    planner: str = "fast"
    fleet_file: str | None = None  # with "witness": the base station joins as witness
    heartbeat_interval_s: float = 30.0
    speedup: float = 1.0
    anchor_wall_s: float | None = None
    events_path: str | None = None
    status_file: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)


class _OperatorNotifier:
    """The base station's own pipeline reports requests without a route to its own list."""

    def __init__(self, svc: BaseStationService, c_id: str) -> None:
        self.svc = svc
        self.c_id = c_id

    def no_escape_route(self, request: Request, *, tried_zones: Sequence[str], reason: str) -> None:
        self.svc.add_no_route(
            pb.NoEscapeRouteReport(
                r_id=request.r_id,
                s_id=request.s_id,
                c_id=self.c_id,
                location=pb.LatLon(lat_deg=request.lambda_d[0], lon_deg=request.lambda_d[1]),
                tried_zones=list(tried_zones),
                reason=reason,
                t_wall_s=self.svc.clock_wall(),
            )
        )


def build_fallback(
    svc: BaseStationService,
    *,
    name: str,
    listen: str,
    cfg: FallbackConfig,
    perimeter: Perimeter | None,
    certs_dir: str | None,
) -> CoordinatorProcess:
    """The base station's coordinator process, serving BaseStation and Coordinator on one port."""
    # deferred: loads cryptography only when needed
    from companion.cd.runtime import CdConfig, CoordinatorProcess

    proc = CoordinatorProcess(
        CdConfig(
            c_id=name,
            store_uri=cfg.store_uri,
            groundmap_path=cfg.groundmap_path,
            safe_zones_path=cfg.safe_zones_path,
            perimeter=perimeter,
            listen=listen,
            planner=cfg.planner,
            certs_dir=certs_dir,
            speedup=cfg.speedup,
            anchor_wall_s=cfg.anchor_wall_s,
            events_path=cfg.events_path,
            status_file=cfg.status_file,
            fleet_file=cfg.fleet_file,
            heartbeat_interval_s=cfg.heartbeat_interval_s,
        )
    )
    proc.cd.base_station = _OperatorNotifier(svc, name)
    # Its fleet member reports the losses it declares (the last CD) to its own BaseStation
    # service, like a CD client does: the loss responder and the report hear of them.
    proc.cfg = replace(proc.cfg, base_station=f"127.0.0.1:{proc.port}")
    pbg.add_BaseStationServicer_to_server(svc, proc.server)
    svc.fallback = proc.service
    reroute = proc.service.on_perimeter

    def on_perimeter(request: Any) -> str:
        detail = reroute(request) if reroute is not None else ""
        retried = retry_no_route(svc, proc)
        return f"{detail}; no-route retried: {retried}"

    proc.service.on_perimeter = on_perimeter
    return proc


def retry_no_route(svc: BaseStationService, proc: CoordinatorProcess) -> dict[str, int]:
    """Plan every request on the operator's list again on the current fire; route the ones
    that have a way out now here (taken over from their owner by an epoch above theirs)."""
    routed = still = 0
    for report in svc.operator_list():
        lat, lon = report.location.lat_deg, report.location.lon_deg
        try:
            proc.cd.planner.route(lat, lon)
        except (NoEscapeRoute, OutsideGroundMap):
            still += 1
            continue
        try:
            req = proc.cd.store.get(report.r_id)
            if req is None or req.status is not RequestStatus.PENDING:
                svc.resolve_no_route(report.r_id, how="no longer pending")
                continue
            proc.cd.take_over([report.r_id], epoch=req.epoch + 1)
        except StoreError as exc:
            log.warning("no-route retry of %s failed: %s", report.r_id, exc)
            still += 1
            continue
        svc.resolve_no_route(report.r_id, how=f"routed by {proc.cd.c_id}")
        routed += 1
    return {"routed": routed, "still_no_route": still}
