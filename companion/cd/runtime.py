"""Run one coordinator drone as a process: planner, store, pipeline, gRPC server.

Used by ``aeroresq companion cd`` and by the emulation. The process writes
its bound port to a file (so a launcher can use port 0) and a small JSON
status file every second (for a launcher's progress line).
"""

from __future__ import annotations

import json
import logging
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.cd.coordinator import Coordinator
from companion.cd.dedup import DEDUP_RADIUS_M, DEDUP_WINDOW_S, Deduplicator
from companion.cd.events import EventLog
from companion.cd.reroute import Rerouter
from companion.cd.service import CoordinatorService, GrpcBaseStation
from companion.cd.walk import WALK_INTERVAL_S, GuidedWalk
from companion.cd.zonelog import ZoneMemory
from companion.cd.zones import zone_handler
from companion.escape import load_groundmap, load_safe_zones, make_planner
from companion.escape.congestion import TrafficLoad
from companion.escape.modal import ModalPlanner
from companion.escape.modes import request_mode
from companion.escape.route import EscapePlanner, SafeZone
from companion.fleet.election import Role
from companion.fleet.heartbeat import HeartbeatConfig
from companion.fleet.runtime import FleetFileFollower, FleetMember
from companion.store.base import RequestStore, ZoneChangeLog
from companion.store.buffered import BufferedStore
from missions.clock import Clock, SystemClock
from missions.errors import MissingDataError
from missions.perimeter import Perimeter
from missions.plan_items import CD_SPEED_MPS, cd_mission_items
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import FleetTLS, bind, make_server, write_atomic_text

log = logging.getLogger(__name__)


@dataclass
class CdConfig:
    """Everything a coordinator process needs (the CLI's flags)."""

    c_id: str
    store_uri: str
    groundmap_path: str
    safe_zones_path: str
    perimeter: Perimeter | None = None
    listen: str = "127.0.0.1:0"
    planner: str = "fast"
    alpha: float = 1.0
    beta: float = 1.0
    car_share: float = 0.0  # requests by car (drawn from the rID), the rest on foot
    base_station: str | None = None
    certs_dir: str | None = None
    speedup: float = 1.0
    anchor_wall_s: float | None = None
    route_workers: int = 1
    dedup_radius_m: float = DEDUP_RADIUS_M
    dedup_window_s: float = DEDUP_WINDOW_S
    walk_interval_s: float = WALK_INTERVAL_S
    events_path: str | None = None
    port_file: str | None = None
    status_file: str | None = None
    fleet_file: str | None = None  # JSON {"cds": {id: target}, "sds": {id: target}}: join the fleet
    heartbeat_interval_s: float = 30.0
    mavlink_url: str | None = None  # this CD's autopilot: fly to the hover point
    hover_latlon: tuple[float, float] | None = None
    hover_alt_m: float = 60.0
    # the base station uploaded the hover mission over its own link: read back, not re-sent
    hover_preloaded: bool = False
    extra: dict[str, Any] = field(default_factory=dict)


def open_request_store(uri: str, *, fenced: bool = True) -> RequestStore:
    """``companion.store.open_store`` (the backends), with a clear error where it is missing.

    ``fenced=False``: a session that only reads (no background fence re-reads on IoTDB)."""
    try:
        # deferred: the backends pull in the IoTDB client; a broken install gets the error below
        from companion.store import open_store
    except ImportError as exc:
        raise MissingDataError(
            f"no store backends in this install (companion.store.open_store): {exc}"
        ) from exc
    # A CD's own puts reuse a read of its owner log up to 1 s old (IoTDB): one query per
    # second instead of one per batch; a move reaches it at most that much later.
    store: RequestStore = open_store(uri, iotdb_fence_max_age_s=1.0 if fenced else 0.0)
    return store


def build_planner(cfg: CdConfig) -> tuple[Any, list[SafeZone]]:
    gm = load_groundmap(cfg.groundmap_path)
    zones = load_safe_zones(cfg.safe_zones_path)
    planner = make_planner(
        cfg.planner, gm, zones, alpha=cfg.alpha, beta=cfg.beta, perimeter=cfg.perimeter
    )
    if cfg.car_share <= 0:
        return planner, zones

    traffic = TrafficLoad(gm)
    car = make_planner(
        cfg.planner,
        gm,
        zones,
        alpha=cfg.alpha,
        beta=cfg.beta,
        perimeter=cfg.perimeter,
        mode="car",
        traffic=traffic,
    )
    return ModalPlanner(planner, car, traffic=traffic), zones


class CoordinatorProcess:
    """A coordinator with its gRPC server; ``run()`` blocks until SIGTERM/SIGINT or ``stop()``."""

    def __init__(
        self,
        cfg: CdConfig,
        *,
        clock: Clock | None = None,
        planner: EscapePlanner | None = None,
        safe_zones: Sequence[SafeZone] | None = None,
        store: RequestStore | None = None,
        tracker_store: RequestStore | None = None,
        check_store: RequestStore | None = None,
    ) -> None:
        self.cfg = cfg
        self.clock = clock or SystemClock(speedup=cfg.speedup, anchor_wall_s=cfg.anchor_wall_s)
        if planner is None:
            planner, zones = build_planner(cfg)
            safe_zones = zones
        if hasattr(planner, "traffic") and hasattr(planner, "clock"):
            planner.clock = self.clock.wall  # the traffic window runs on the fleet's clock
        if store is None:
            # Two sessions (writer, tracker), each buffered: a store outage loses nothing.
            store = BufferedStore(open_request_store(cfg.store_uri), clock=self.clock)
            tracker_store = BufferedStore(open_request_store(cfg.store_uri), clock=self.clock)
            if cfg.store_uri.startswith("iotdb:"):
                # Resend checks read on a third session: on a loaded cluster one read takes
                # a second, and on the writer's session every batch behind it would wait.
                check_store = open_request_store(cfg.store_uri, fenced=False)
        self.store = store
        self.tracker_store = tracker_store if tracker_store is not None else store
        self.check_store = check_store if check_store is not None else self.store
        self.tls = FleetTLS.load(cfg.certs_dir, cfg.c_id) if cfg.certs_dir else None
        self.bs = (
            GrpcBaseStation(cfg.base_station, c_id=cfg.c_id, tls=self.tls)
            if cfg.base_station
            else None
        )
        self.events = EventLog(cfg.events_path)
        self.cd = Coordinator(
            c_id=cfg.c_id,
            planner=planner,
            store=self.store,
            tracker_store=self.tracker_store,
            check_store=self.check_store,
            clock=self.clock,
            safe_zones=safe_zones or (),
            base_station=self.bs,
            position_source=GuidedWalk(interval_s=cfg.walk_interval_s),
            route_workers=cfg.route_workers,
            dedup=Deduplicator(radius_m=cfg.dedup_radius_m, window_s=cfg.dedup_window_s),
            walk_interval_s=cfg.walk_interval_s,
            events=self.events,
            mode_of=lambda r_id: request_mode(r_id, car_share=cfg.car_share),
        )
        # New fire versions (UpdatePerimeter) rebuild the planner and reroute ACTIVE requests.
        self.rerouter = Rerouter(self.cd)
        # The operator's zone changes are kept in the store and applied again on a restart.
        self.zones = (
            ZoneMemory(self.store, rerouter=self.rerouter, events=self.events)
            if isinstance(self.store, ZoneChangeLog)
            else None
        )
        on_perimeter: Callable[[Any], str] = self.rerouter.on_update_perimeter
        on_add_zone: Callable[[Any], str] = zone_handler(self.rerouter)
        if self.zones is not None:
            on_perimeter = self.zones.on_perimeter(on_perimeter)
            on_add_zone = self.zones.on_add_zone(on_add_zone)
        self.service = CoordinatorService(
            self.cd, on_perimeter=on_perimeter, on_add_zone=on_add_zone
        )
        # SubmitRequest handlers block on the route and the store write; with 8 workers a slow store
        # left none for Heartbeat, and peers declared a live CD lost. Idle threads cost nothing.
        self.server = make_server(max_workers=32)
        pbg.add_CoordinatorServicer_to_server(self.service, self.server)
        self.port = bind(self.server, cfg.listen, tls=self.tls)
        self._stop = threading.Event()
        self.member: Any = None  # companion.fleet.runtime.FleetMember once joined
        self.flight: Any = None  # its own autopilot link, once flying (live health reads it)
        self.left: Any = None  # companion.fleet.failsafe.FleetLeave once its autopilot took over
        self._follower: FleetFileFollower | None = None
        self.takeover: dict[str, Any] | None = None  # what the autopilot did, once it took over
        self._refusing: str | None = None
        self.on_tick: Callable[[], None] | None = None  # called once per main-loop turn

    def status(self) -> dict[str, Any]:
        load_m, n_active = self.cd.load()
        return {
            "c_id": self.cfg.c_id,
            "port": self.port,
            "t_wall_s": time.time(),
            "t_fleet_s": self.clock.wall(),
            "load_m": load_m,
            "active": n_active,
            "pending_q": self.cd.pending.qsize(),
            "active_q": self.cd.active.qsize(),
            "idle": self.cd.idle(),
            **self.cd.stats.__dict__,
            "buffered": self._buffered(),
            "fleet_role": None if self.member is None else str(self.member.node.role.value),
            "heartbeat_client": None if self.member is None else self.member.node.client_id,
            "fleet_view": None if self.member is None else list(self.member.node.members),
            "fleet_term": None if self.member is None else self.member.node.term,
            "fleet_errors": [] if self.member is None else self.member.runner.errors[-5:],
            "recoveries": self._recoveries(),
            "left_fleet": None if self.left is None else self.left.summary(),
            "takeover": self.takeover,
        }

    def _recoveries(self) -> list[dict[str, Any]]:
        """What this CD moved as heartbeat client (the emulation's ``failures`` read it)."""
        if self.member is None:
            return []
        done = [
            rec.reassignment for rec in self.member.recovery.records if rec.reassignment is not None
        ]
        if self.left is not None and self.left.moved is not None:
            done.append(self.left.moved)  # its own requests, moved as it left (the client)
        return [
            {**r.summary(), "r_ids": sorted(x for ids in r.moved.values() for x in ids)}
            for r in [*done, *self.member.recovery.sweeps]
        ]

    def _status_with_flight(self, flight: Any) -> dict[str, Any]:
        st = self.status()
        tel = flight.telemetry() if flight is not None else None
        st["position"] = None if tel is None else [tel.lat_deg, tel.lon_deg, tel.alt_m]
        # The base station's battery watch reads it (sitl.emulate.spares: CD handoffs).
        st["battery_pct"] = -1.0 if tel is None else tel.battery_pct
        err = getattr(flight, "error", None)  # e.g. a preloaded mission that differs: not flown
        st["flight_error"] = None if err is None else f"{type(err).__name__}: {err}"
        return st

    def stop(self) -> None:
        self._stop.set()

    def _buffered_sessions(self) -> list[BufferedStore]:
        return [
            s
            for s in {
                id(self.store): self.store,
                id(self.tracker_store): self.tracker_store,
            }.values()
            if isinstance(s, BufferedStore)
        ]

    def _buffered(self) -> int:
        """Writes waiting in the BufferedStore sessions (the store is or was unreachable)."""
        return sum(s.pending for s in self._buffered_sessions())

    def flush_buffered(self) -> int:
        """Replay buffered writes once (at the sessions' own retry pace); returns how many still wait.

        A BufferedStore replays only when it is next used; once the SDs are done the writer
        session is not, so without this its backlog would wait for the shutdown drain.
        """
        left = 0
        for s in self._buffered_sessions():
            if s.pending:
                try:
                    left += s.flush()
                except Exception as exc:  # keep serving; the status shows what still waits
                    log.warning("%s: flushing buffered store writes failed: %s", self.cfg.c_id, exc)
                    left += s.pending
        return left

    def _fly_to_hover(self) -> Any:
        """Take off and loiter at the hover point (§4.2) through the CD's own MAVLink vehicle.

        ``hover_preloaded``: the autopilot already holds the hover mission (the base station
        uploaded it); it is read back and compared, and a different one is not flown.
        """
        # deferred: loads pymavlink only when needed
        from companion.mavlink.flight import MavlinkFlight, scaled_link

        assert self.cfg.mavlink_url and self.cfg.hover_latlon
        # 1 Hz of the tracked messages only: what the ALL request at 0.2 Hz gave (rounded up to
        # 1 Hz per group), minus the groups nobody reads
        link = scaled_link(speedup=self.cfg.speedup, stream_rate_hz=1.0, tick_s=0.1)
        opts = self.cfg.extra.get("link_options")
        flight: Any
        if opts is not None:  # a drone file (companion.deploy): its identity, signing, UART
            # deferred: loads pymavlink only when needed
            from companion.deploy.links import open_flight

            flight = open_flight(self.cfg.mavlink_url, opts, clock=self.clock, link=link)
        else:
            flight = MavlinkFlight(self.cfg.mavlink_url, clock=self.clock, link=link)
        flight.fly(
            cd_mission_items(
                home_latlon=self.cfg.hover_latlon,
                hover_latlon=self.cfg.hover_latlon,
                alt_m=self.cfg.hover_alt_m,
                speed_mps=CD_SPEED_MPS,
            ),
            speed_mps=CD_SPEED_MPS,
            preloaded=self.cfg.hover_preloaded,
        )
        return flight

    def _follow_hover_plan(self, flight: Any, known: tuple[str, ...]) -> tuple[str, ...]:
        """When the fleet shrinks (a CD lost), ask the base station for the survivors' hover
        points (§4.2) and fly to this CD's new one (GUIDED reposition over its own MAVLink)."""
        members = tuple(self.member.node.members)
        if not known or members == known or self.cfg.c_id not in members:
            return members
        try:
            assert self.bs is not None
            reply = self.bs._stub.HoverPlan(pb.HoverPlanRequest(c_ids=list(members)), timeout=10.0)
            point = next(p for p in reply.points if p.c_id == self.cfg.c_id)
            flight.goto(
                lat_deg=point.position.lat_deg,
                lon_deg=point.position.lon_deg,
                alt_m=point.alt_m or self.cfg.hover_alt_m,
            )
            self.events.write(
                "hover_moved",
                c_id=self.cfg.c_id,
                members=list(members),
                lat=point.position.lat_deg,
                lon=point.position.lon_deg,
            )
        except Exception as exc:  # keep serving requests; the next shrink asks again
            log.warning(
                "%s: no new hover point after the fleet shrank to %s: %s",
                self.cfg.c_id,
                members,
                exc,
            )
            self.events.write("hover_move_failed", c_id=self.cfg.c_id, error=str(exc))
        return members

    def _join_fleet(self) -> None:
        """Heartbeats, election and recovery (companion.fleet) once the launcher names the peers."""
        assert self.cfg.fleet_file
        path = Path(self.cfg.fleet_file)
        while not path.exists():
            if self._stop.wait(0.2):
                return
        follower_mtime_ns = path.stat().st_mtime_ns
        fleet = json.loads(path.read_text())
        member = FleetMember.build(
            cd_id=self.cfg.c_id,
            peers=fleet["cds"],
            sd_targets=fleet.get("sds") or {},
            store=self.tracker_store,
            clock=self.clock,
            load_fn=lambda: self.cd.load()[0],
            tls=self.tls,
            base_station=self.cfg.base_station,
            config=HeartbeatConfig(interval_s=self.cfg.heartbeat_interval_s),
            witness=(w["id"], w["target"]) if (w := fleet.get("witness")) else None,
            joining=bool(fleet.get("joining")),  # a spare started mid-run
        )
        member.attach(self.service)

        self.cd.refuse_reason = lambda: (
            self._refusing
            or ("the fleet declared it lost" if member.node.role is Role.EVICTED else None)
        )
        self.member = member.start()
        # The file as read above: a later rewrite (a spare's SD added) is followed.
        self._follower = FleetFileFollower(path=path, member=member, mtime_ns=follower_mtime_ns)
        log.info(
            "%s joined the fleet: %d CDs, %d SDs",
            self.cfg.c_id,
            len(fleet["cds"]),
            len(fleet.get("sds") or {}),
        )

    def _follow_fleet_file(self) -> list[str]:
        """Beat the SDs a rewritten fleet file adds (a spare started mid-run); returns them."""
        if self._follower is None:
            return []
        new: list[str] = self._follower.poll()
        if new:
            self.events.write("fleet_joined", c_id=self.cfg.c_id, drones=new)
        return new

    def _check_autopilot(self, flight: Any) -> None:
        """The autopilot took over (failsafe RTL/LAND): hand the requests over and leave."""
        probe = getattr(flight, "takeover", None)
        t = probe() if probe is not None and self.left is None else None
        if t is None:
            return
        # deferred: the fleet layer is loaded by _join_fleet, only in a fleet
        from companion.fleet.failsafe import FleetLeave, leave_fleet

        reason = t.describe()
        self.takeover = {"kind": t.kind.value, "mode": t.mode, "text": t.text, "armed": t.armed}
        self.events.write(
            "autopilot_takeover", c_id=self.cfg.c_id, takeover=t.kind.value, reason=reason
        )

        def refuse(why: str) -> None:
            self._refusing = why
            if self.cd.refuse_reason is None:
                self.cd.refuse_reason = lambda: self._refusing

        if self.member is None:  # not in a fleet (yet): only stop taking requests
            refuse(reason)
            self.left = FleetLeave(
                cd_id=self.cfg.c_id,
                reason=reason,
                was_client=False,
                t_s=self.clock.monotonic(),
                moved=None,
                reported=False,
            )
            return
        self.left = leave_fleet(
            self.member,
            reason=reason,
            clock=self.clock,
            base_station=self.bs._stub if self.bs is not None else None,
            refuse=refuse,
        )
        self.events.write("left_fleet", **self.left.summary())

    def run(self) -> int:
        flight = self._fly_to_hover() if self.cfg.mavlink_url and self.cfg.hover_latlon else None
        self.flight = flight
        joiner = None
        if self.cfg.fleet_file:
            joiner = threading.Thread(
                target=self._join_fleet, name=f"{self.cfg.c_id}-fleet", daemon=True
            )
            joiner.start()
        if self.zones is not None:  # before serving: new requests see the operator's zones
            p = self.cfg.perimeter
            self.zones.restore(
                started_version_wall_s=p.time_utc.timestamp() if p and p.time_utc else None
            )
        self.cd.start()
        self.server.start()
        if self.cfg.port_file:
            write_atomic_text(self.cfg.port_file, f"{self.port}\n")
        log.info("%s serving Coordinator on port %d", self.cfg.c_id, self.port)
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, lambda *_: self._stop.set())
        members: tuple[str, ...] = ()
        while not self._stop.wait(1.0):
            if self.on_tick is not None:  # e.g. the systemd watchdog (companion.deploy)
                self.on_tick()
            self.flush_buffered()
            self._follow_fleet_file()
            if flight is not None:
                self._check_autopilot(flight)
            if flight is not None and self.member is not None and self.cfg.base_station:
                members = self._follow_hover_plan(flight, members)
            if self.cfg.status_file:
                write_atomic_text(
                    self.cfg.status_file, json.dumps(self._status_with_flight(flight))
                )
        if joiner is not None:
            joiner.join(5.0)
        if self.member is not None:
            self.member.stop()
        self.server.stop(grace=2.0).wait(5.0)
        self.cd.stop()
        if self.cfg.status_file:
            write_atomic_text(self.cfg.status_file, json.dumps({**self.status(), "stopped": True}))
        self.events.close()
        sessions = [self.store, self.tracker_store, self.check_store]
        for s in {id(x): x for x in sessions}.values():
            if isinstance(s, BufferedStore):
                # Writes buffered during an outage get a last chance; what still fails is logged.
                s.close(drain_s=25.0 * max(1.0, self.cfg.speedup))  # 25 s of wall time
            else:
                s.close()
        if self.bs is not None:
            self.bs.close()
        if flight is not None:
            flight.close()
        return 0
