"""The service drone (§3, §6.1): fly, take frames, geotag, detect, ask a coordinator for help.

Per frame: take it from the frame source, geotag it with the latest telemetry,
run the detector; on a person in distress write the detection to the durable
outbox (:mod:`companion.sd.outbox`), then send ``SubmitRequest`` (SD id, time,
location) to the nearest coordinator, the next nearest when that one does not
answer, and the base station when none does; it leaves the outbox only on an
acknowledgement, and is retried with backoff until then. On fire outside the
known perimeter, ``ReportFire`` to the base station.

It also serves the ServiceDrone service (CD heartbeats, mission assignments).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import grpc
import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import Point

from companion.mavlink.flight import FlightLink
from companion.mavlink.takeover import AutopilotTakeover
from companion.perception.base import Detector, Frame, FrameSource
from companion.sd.ground import person_spots
from companion.sd.outbox import Outbox, OutboxEntry
from missions.clock import Clock
from missions.geodesy import haversine_m
from missions.items import (
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MissionItem,
)
from missions.perimeter import Perimeter
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.convert import item_from_pb
from missions.proto.rpc import (
    FleetTLS,
    abort_invalid,
    certainly_not_taken,
    make_channel,
    require_text,
)

log = logging.getLogger(__name__)

FRAME_INTERVAL_S = 2.0  # the paper: one frame every 2 s per SD
SD_SPEED_MPS = 5.0  # the paper's SD speed
FIRE_MARGIN_M = (
    150.0  # a fire closer than this to the known perimeter is not news (survey outline offset)
)


@dataclass(frozen=True)
class CoordinatorPeer:
    """A coordinator an SD can send requests to, and where it hovers."""

    c_id: str
    target: str  # host:port
    lat_deg: float
    lon_deg: float


@dataclass
class SdStats:
    frames: int = 0
    no_fix: int = 0
    persons: int = 0
    requests_sent: int = 0
    duplicates: int = 0
    submit_failures: int = 0
    failovers: int = 0
    to_base_station: int = 0  # acknowledged by the base station (no CD answered)
    resends: int = 0  # send rounds after the first
    fires_reported: int = 0
    fires_known: int = 0
    detect_ms: list[float] = field(default_factory=list)
    acked_r_ids: list[str] = field(default_factory=list)  # new requests the CDs confirmed
    # The autopilot took over (companion.mavlink.takeover): kind, mode, text, fleet times.
    takeover: dict[str, Any] | None = None


def stamp(stamps: pb.Stamps, stage: str) -> None:
    stamps.mono_s[stage] = time.monotonic()
    stamps.wall_s[stage] = time.time()


class ServiceDrone:
    """One SD's frame loop.

    Parameters
    ----------
    sd_id : this drone's id (sID).
    flight : what flies it and gives the geotags.
    frames : the camera or the emulation's frame source.
    detector : person/pose and fire detector.
    clock : the fleet clock (frame interval, detection times).
    coordinators : the CDs, with their hover positions.
    base_station : ``host:port`` of the BaseStation service, or None.
    perimeter : the known fire perimeter (fires outside it are reported).
    tls : this drone's fleet certificate, for mTLS.
    outbox : the durable outbox (default: one in memory, which does not survive a restart).
    travel_mode_of : the travel mode ("foot" | "car") of a request from its rID, sent with it;
        None sends none (the coordinator draws it).
    """

    def __init__(
        self,
        *,
        sd_id: str,
        flight: FlightLink,
        frames: FrameSource,
        detector: Detector,
        clock: Clock,
        coordinators: Sequence[CoordinatorPeer],
        base_station: str | None = None,
        perimeter: Perimeter | None = None,
        tls: FleetTLS | None = None,
        frame_interval_s: float = FRAME_INTERVAL_S,
        fire_margin_m: float = FIRE_MARGIN_M,
        submit_timeout_s: float = 5.0,
        outbox: Outbox | None = None,
        travel_mode_of: Callable[[str], str] | None = None,
    ) -> None:
        self.sd_id = sd_id
        self.travel_mode_of = travel_mode_of
        self.flight = flight
        self.frame_source = frames
        self._frames: Iterator[Frame] = iter(frames.frames())
        # Health for the heartbeat (companion.deploy.health), when the drone runs its checks.
        self.health_fn: Callable[[], pb.DroneHealth] | None = None
        self.detector = detector
        self.clock = clock
        self.frame_interval_s = frame_interval_s
        self.fire_margin_m = fire_margin_m
        self.submit_timeout_s = submit_timeout_s
        self.stats = SdStats()
        self._stubs: dict[str, pbg.CoordinatorStub] = {}
        self._stub_targets: dict[str, str] = {}
        self._channels: list[grpc.Channel] = []
        self._tls = tls
        self.coordinators: list[CoordinatorPeer] = []
        self.set_coordinators(coordinators)
        self._bs: pbg.BaseStationStub | None = None
        if base_station:
            ch = make_channel(base_station, tls=tls)
            self._channels.append(ch)
            self._bs = pbg.BaseStationStub(ch)
        self.perimeter = perimeter
        self._enu = perimeter.local_enu() if perimeter is not None else None
        self._perimeter_enu = None
        if perimeter is not None and self._enu is not None:
            enu = self._enu
            self._perimeter_enu = shapely.transform(
                perimeter.geometry, lambda xy: _stack(enu.to_en(xy[:, 1], xy[:, 0]))
            )
        self.outbox = outbox or Outbox(path=":memory:", sd_id=sd_id, clock=clock)
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._reported_fires: list[tuple[float, float]] = []
        self.takeover: AutopilotTakeover | None = None  # set once: the survey stops
        self._leave_reported = False

    def set_coordinators(self, coordinators: Sequence[CoordinatorPeer]) -> None:
        """Send to these CDs from now on (a registry's peer list changes as CDs come and go)."""
        for c in coordinators:
            if c.c_id not in self._stubs or self._stub_targets.get(c.c_id) != c.target:
                ch = make_channel(c.target, tls=self._tls)
                # Connect (and handshake) now, not on the first person seen.
                grpc.channel_ready_future(ch)
                self._channels.append(ch)
                self._stubs[c.c_id] = pbg.CoordinatorStub(ch)
                self._stub_targets[c.c_id] = c.target
        self.coordinators = list(coordinators)

    # ---- per frame --------------------------------------------------------------------------
    def nearest_coordinators(self, lat_deg: float, lon_deg: float) -> list[CoordinatorPeer]:
        return sorted(
            self.coordinators, key=lambda c: haversine_m(lat_deg, lon_deg, c.lat_deg, c.lon_deg)
        )

    def outside_perimeter_m(self, lat_deg: float, lon_deg: float) -> float:
        """How far ``(lat, lon)`` is outside the known perimeter (0 inside; inf if none known)."""
        if self._perimeter_enu is None or self._enu is None:
            return float("inf")
        e, n = self._enu.to_en(lat_deg, lon_deg)
        return float(self._perimeter_enu.distance(Point(float(e), float(n))))

    def process_frame(self, frame: Frame) -> list[pb.SubmitRequestReply]:
        """Geotag, detect, and act on one frame; returns the coordinators' replies."""
        tel = self.flight.telemetry()
        self.stats.frames += 1
        if tel is None:
            self.stats.no_fix += 1
            return []
        frame = replace(frame, lat_deg=tel.lat_deg, lon_deg=tel.lon_deg, alt_m=tel.alt_m)
        stamps = pb.Stamps()
        stamp(stamps, "captured")  # the frame was just taken (sources decode ahead)
        t0 = time.monotonic()
        detections = self.detector.detect(frame)
        self.stats.detect_ms.append((time.monotonic() - t0) * 1000.0)
        stamp(stamps, "detected")
        replies = []
        persons = [d for d in detections if d.in_distress]
        if persons:
            self.stats.persons += 1
            # One request per person on the ground (at the drone where the camera is unknown).
            for spot in person_spots(frame, tel, persons):
                reply = self._submit(
                    replace(frame, lat_deg=spot.lat_deg, lon_deg=spot.lon_deg),
                    conf=spot.conf,
                    stamps=stamps,
                    t_d_s=frame.t_wall_s,
                )
                if reply is not None:
                    replies.append(reply)
        fires = [d for d in detections if d.label in ("fire", "smoke")]
        if fires and self._bs is not None:
            self._maybe_report_fire(tel.lat_deg, tel.lon_deg, max(fires, key=lambda d: d.conf))
        return replies

    def _submit(
        self, frame: Frame, *, conf: float, stamps: pb.Stamps, t_d_s: float
    ) -> pb.SubmitRequestReply | None:
        assert frame.lat_deg is not None and frame.lon_deg is not None
        entry = self.outbox.add(
            t_d_s=t_d_s,
            lat_deg=frame.lat_deg,
            lon_deg=frame.lon_deg,
            conf=conf,
            detector=self.detector.name,
        )
        return self._send(entry, stamps=stamps)

    def flush_outbox(self) -> int:
        """Send every outbox entry whose backoff ran out; returns how many were acknowledged."""
        n = 0
        for entry in self.outbox.due():
            if self._stop.is_set():
                break
            st = pb.Stamps()
            stamp(st, "detected")  # the original stamp died with the process or the round
            n += int(self._send(entry, stamps=st) is not None)
        return n

    def _send(self, entry: OutboxEntry, *, stamps: pb.Stamps) -> pb.SubmitRequestReply | None:
        """One send round: the CDs nearest first, then the base station; backs off if none took it."""
        with self._send_lock:
            attempt = self.outbox.begin_attempt(entry.detection_id)
            if attempt == 0:
                return None  # acknowledged meanwhile
            self.stats.resends += int(attempt > 1)
            msg = pb.SubmitRequestRequest(
                s_id=self.sd_id,
                t_d_s=entry.t_d_s,
                location=pb.LatLon(lat_deg=entry.lat_deg, lon_deg=entry.lon_deg),
                detection_id=entry.detection_id,
                conf=entry.conf,
                detector=entry.detector,
                stamps=stamps,
                proposed_r_id=entry.r_id,
                attempt=attempt,
                travel_mode=self.travel_mode_of(entry.r_id) if self.travel_mode_of else "",
            )
            receivers: list[tuple[str, Any]] = [
                (cd.c_id, self._stubs[cd.c_id])
                for cd in self.nearest_coordinators(entry.lat_deg, entry.lon_deg)
            ]
            if self._bs is not None:
                receivers.append(("base-station", self._bs))
            errors = []
            maybe_taken = False  # whether the receiver before may have stored it unanswered
            for i, (name, stub) in enumerate(receivers):
                if i > 0 and maybe_taken:
                    # A resend (attempt > 1) is checked against the store by its receiver;
                    # after a sure refusal the next one takes it as new, with no store read.
                    msg.attempt = attempt = self.outbox.begin_attempt(entry.detection_id)
                stamp(msg.stamps, "sent")
                try:
                    reply: pb.SubmitRequestReply = stub.SubmitRequest(
                        msg, timeout=self.submit_timeout_s
                    )
                except grpc.RpcError as exc:
                    log.warning("%s: %s did not take the request: %s", self.sd_id, name, exc.code())
                    maybe_taken = not certainly_not_taken(exc)
                    self.stats.submit_failures += 1
                    errors.append(f"{name}: {exc.code()}")
                    continue
                # Our own rID back is this detection's request (a resend found stored), not
                # a merge into another one.
                duplicate = reply.duplicate and reply.r_id != entry.r_id
                self.outbox.acked(
                    entry.detection_id,
                    r_id=reply.r_id,
                    taken_by=reply.c_id_e or name,
                    duplicate=duplicate,
                )
                self.stats.requests_sent += 1
                self.stats.failovers += int(i > 0)
                self.stats.to_base_station += int(name == "base-station")
                self.stats.duplicates += int(duplicate)
                if not duplicate:
                    self.stats.acked_r_ids.append(reply.r_id)
                return reply
            wait_s = self.outbox.failed(entry.detection_id, error="; ".join(errors))
            log.error(
                "%s: nobody took the request at (%.6f, %.6f); kept in the outbox, retry in %.1f s",
                self.sd_id,
                entry.lat_deg,
                entry.lon_deg,
                wait_s,
            )
            return None

    def _maybe_report_fire(self, lat_deg: float, lon_deg: float, det: object) -> None:
        outside_m = self.outside_perimeter_m(lat_deg, lon_deg)
        if outside_m <= self.fire_margin_m:
            self.stats.fires_known += 1
            return
        # One report per spot: the base station merges reports; repeating one adds nothing.
        if any(
            haversine_m(lat_deg, lon_deg, a, b) < self.fire_margin_m
            for a, b in self._reported_fires
        ):
            return
        assert self._bs is not None
        conf = float(getattr(det, "conf", 1.0))
        label = str(getattr(det, "label", "fire"))
        try:
            self._bs.ReportFire(
                pb.FireReport(
                    sd_id=self.sd_id,
                    t_wall_s=self.clock.wall(),
                    location=pb.LatLon(lat_deg=lat_deg, lon_deg=lon_deg),
                    conf=conf,
                    label=label,
                    outside_by_m=min(outside_m, 1e9),
                ),
                timeout=self.submit_timeout_s,
            )
        except grpc.RpcError as exc:
            log.warning("%s: fire report not taken: %s", self.sd_id, exc.code())
            return
        self._reported_fires.append((lat_deg, lon_deg))
        self.stats.fires_reported += 1

    # ---- loop -------------------------------------------------------------------------------
    def run(self, *, duration_s: float) -> SdStats:
        """Take a frame every ``frame_interval_s`` of clock time for ``duration_s`` (or until stopped)."""
        t_end = self.clock.monotonic() + duration_s
        next_t = self.clock.monotonic()
        while not self._stop.is_set():
            now = self.clock.monotonic()
            if now >= t_end:
                break
            if now < next_t:
                self.clock.sleep(min(next_t - now, self.frame_interval_s))
                continue
            next_t += self.frame_interval_s
            if self.takeover is None:
                try:
                    self.process_frame(next(self._frames))
                except StopIteration:
                    break
                except Exception:
                    log.exception("%s: frame failed", self.sd_id)
            try:
                self.flush_outbox()
            except Exception:
                log.exception("%s: outbox flush failed", self.sd_id)
        return self.stats

    # ---- the autopilot takes over ------------------------------------------------------------
    def check_autopilot(self) -> AutopilotTakeover | None:
        """Stop surveying once the autopilot took the drone over, and tell the base station.

        Called every second or so (the process loop). Returns the takeover the first time it
        is seen. The outbox keeps sending (the frame loop flushes it until it is empty), and
        the base station gets ``ReportLostDrone`` for this drone with cause
        ``AUTOPILOT_FAILSAFE``, retried until it answers, so it re-partitions the unflown
        waypoints now instead of after the CDs' heartbeat timeout.
        """
        first = None
        if self.takeover is None:
            probe = getattr(self.flight, "takeover", None)
            t = probe() if probe is not None else None
            if t is None:
                return None
            self.takeover = first = t
            self.stats.takeover = {
                "kind": t.kind.value,
                "mode": t.mode,
                "text": t.text,
                "armed": t.armed,
                "seen_fleet_s": self.clock.wall(),
                "reported_fleet_s": None,
            }
            log.warning("%s: %s; survey stopped, leaving the fleet", self.sd_id, t.describe())
        if not self._leave_reported and self._bs is not None:
            self._leave_reported = self._report_leaving(self.takeover)
        return first

    def _report_leaving(self, t: AutopilotTakeover) -> bool:
        assert self._bs is not None
        try:
            self._bs.ReportLostDrone(
                pb.LostDrone(
                    drone_id=self.sd_id,
                    role="sd",
                    reported_by=self.sd_id,
                    last_seen_wall_s=self.clock.wall(),
                    reason=t.describe(),
                    cause=pb.LOSS_CAUSE_AUTOPILOT_FAILSAFE,
                ),
                timeout=self.submit_timeout_s,
            )
        except grpc.RpcError as exc:
            log.warning(
                "%s: base station did not take the leave report: %s", self.sd_id, exc.code()
            )
            return False
        if self.stats.takeover is not None:
            self.stats.takeover["reported_fleet_s"] = self.clock.wall()
        return True

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        for ch in self._channels:
            ch.close()
        self.outbox.close()
        closer = getattr(self.frame_source, "close", None)
        if closer is not None:  # a camera's capture thread
            closer()


def _stack(en: tuple[NDArray[np.float64], NDArray[np.float64]]) -> NDArray[np.float64]:
    return np.column_stack(en)


class ServiceDroneService(pbg.ServiceDroneServicer):
    """gRPC face of one SD: CD heartbeats and mission assignments from the base station."""

    def __init__(self, drone: ServiceDrone) -> None:
        self.drone = drone

    def Heartbeat(
        self,
        request: pb.SdHeartbeatRequest,
        context: grpc.ServicerContext,
    ) -> pb.SdHeartbeatReply:
        require_text(context, "sender_id", request.sender_id)
        tel = self.drone.flight.telemetry()
        reply = pb.SdHeartbeatReply(
            sd_id=self.drone.sd_id,
            seq=request.seq,
            t_wall_s=self.drone.clock.wall(),
            frames=self.drone.stats.frames,
            requests_sent=self.drone.stats.requests_sent,
            battery_pct=-1.0,
        )
        if tel is not None:
            reply.position.CopyFrom(pb.LatLon(lat_deg=tel.lat_deg, lon_deg=tel.lon_deg))
            reply.alt_m = tel.alt_m
            reply.battery_pct = tel.battery_pct
            reply.mission_seq = tel.mission_seq
        if self.drone.health_fn is not None:
            reply.health.CopyFrom(self.drone.health_fn())
        return reply

    def AssignMission(self, request: pb.MissionAssignment, context: grpc.ServicerContext) -> pb.Ack:
        if request.sd_id != self.drone.sd_id:
            abort_invalid(
                context, "sd_id", f"{request.sd_id!r} is not this drone ({self.drone.sd_id!r})"
            )
        if not request.items:
            abort_invalid(context, "items", "must hold at least one mission item")
        for i, m in enumerate(request.items):
            if m.seq != i:
                abort_invalid(
                    context, f"items[{i}].seq", f"is {m.seq}, expected {i} (items in order from 0)"
                )
        speed = request.speed_mps or SD_SPEED_MPS
        if not 0.0 < speed <= 30.0:
            abort_invalid(context, "speed_mps", f"{speed} is outside (0, 30]")
        items = [item_from_pb(m) for m in request.items]
        rtl = getattr(self.drone.flight, "rtl", None)
        if is_way_home(items) and rtl is not None and self.drone.flight.telemetry() is not None:
            # Nothing to survey, then RTL: an airborne drone goes home now (no new takeoff).
            rtl()
            return pb.Ack(ok=True, detail="returning to launch")
        self.drone.flight.fly(items, speed_mps=speed, preloaded=request.preloaded)
        src = " (uploaded by the base station)" if request.preloaded else ""
        return pb.Ack(ok=True, detail=f"{len(request.items)} items flying at {speed} m/s{src}")


def is_way_home(items: Sequence[MissionItem]) -> bool:
    """A mission with no takeoff and no waypoint that ends in RTL: "come home"."""
    cmds = {it.command for it in items[1:]}
    return (
        bool(items)
        and items[-1].command == MAV_CMD_NAV_RETURN_TO_LAUNCH
        and not cmds & {MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_TAKEOFF}
    )
