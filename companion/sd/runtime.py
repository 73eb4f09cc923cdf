"""Run one or several service drones in one process (``aeroresq companion sd``).

Several SDs may share a process (one thread and one ServiceDrone gRPC server
each), so a 40-SD emulation fits a 2-core machine; every SD still has its own
MAVLink vehicle, frame source, detector call and gRPC channels.

The process waits for a mission (``AssignMission`` from the base station, or
``--mission`` files), flies it through MAVLink and runs the frame loop for
``duration_s`` of fleet time; then it writes each SD's statistics as JSON.
"""

from __future__ import annotations

import contextlib
import json
import logging
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import grpc

from companion.deploy.health import LiveHealth, to_pb
from companion.deploy.links import open_flight
from companion.mavlink.flight import FlightLink, MavlinkFlight, scaled_link
from companion.perception import load_detector, load_service_drone_detector
from companion.perception.base import Detector
from companion.perception.camera import open_camera
from companion.sd import CAMERAS, DETECTORS
from companion.sd.drone import CoordinatorPeer, ServiceDrone, ServiceDroneService
from companion.sd.labelled import LabelledFrames, LabelReplayDetector, load_labelled_folder
from companion.sd.outbox import Outbox
from companion.sd.thermal_frames import ThermalFrames, load_thermal_folder
from missions.clock import Clock, SystemClock
from missions.errors import InputError
from missions.jsontext import loads_bounded
from missions.perimeter import Perimeter
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import FleetTLS, bind, make_server, write_atomic_text

log = logging.getLogger(__name__)


@dataclass
class SdConfig:
    sd_ids: list[str]
    mavlink_urls: dict[str, str]
    coordinators: list[CoordinatorPeer]
    frames_dir: str
    duration_s: float
    base_station: str | None = None
    perimeter: Perimeter | None = None
    detector: str = "replay"
    camera: str = "rgb"  # "thermal": HIT-UAV frames and the thermal person/car model
    frame_interval_s: float = 2.0  # fleet seconds between frames, per SD
    certs_dir: str | None = None
    speedup: float = 1.0
    anchor_wall_s: float | None = None
    listen_host: str = "127.0.0.1"
    port_file: str | None = None
    status_file: str | None = None
    stats_file: str | None = None
    outbox_dir: str | None = None  # one durable outbox file per SD (None: in memory)
    mission_timeout_s: float = 600.0
    p_start: float = 0.8
    p_end: float = 0.2
    seed: int = 0
    car_share: float | None = (
        None  # requests by car (drawn from the rID, sent with it); None: none sent
    )
    # Re-read when it changes: a CD started mid-run (a spare) is sent to from then on.
    coordinators_file: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class CoordinatorsFollower:
    """The coordinators file (:func:`load_coordinators`) as rewritten: :meth:`poll` returns
    the new list when its modification time changed, else None (and None for a file being
    rewritten or gone: read it again next turn)."""

    path: Path
    mtime_ns: int = 0

    def __post_init__(self) -> None:
        with contextlib.suppress(OSError):
            self.mtime_ns = self.path.stat().st_mtime_ns

    def poll(self) -> list[CoordinatorPeer] | None:
        try:
            mtime = self.path.stat().st_mtime_ns
            if mtime == self.mtime_ns:
                return None
            peers = load_coordinators(self.path)
        except (OSError, InputError) as exc:
            log.debug("coordinators file %s: %s", self.path, exc)
            return None
        self.mtime_ns = mtime
        return peers


def _mode_drawer(car_share: float | None) -> Callable[[str], str] | None:
    """The SDs' travel mode of a request: the coordinators' draw from its rID (same share)."""
    if car_share is None:
        return None
    # deferred: loads scipy only when needed
    from companion.escape.modes import request_mode

    share = float(car_share)
    return lambda r_id: request_mode(r_id, car_share=share)


def load_coordinators(path: str | Path) -> list[CoordinatorPeer]:
    """``[{"c_id", "target", "lat_deg", "lon_deg"}, ...]`` from a JSON file."""
    p = Path(path)
    try:
        data = loads_bounded(p.read_text(), where=str(p))
        peers = [
            CoordinatorPeer(
                c_id=str(d["c_id"]),
                target=str(d["target"]),
                lat_deg=float(d["lat_deg"]),
                lon_deg=float(d["lon_deg"]),
            )
            for d in data
        ]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(
            f"{p}: expected a JSON list of {{c_id, target, lat_deg, lon_deg}}: {exc}"
        ) from exc
    for i, c in enumerate(peers):
        if not (-90 <= c.lat_deg <= 90 and -180 <= c.lon_deg <= 180):
            raise InputError(f"{p}[{i}]: position {c.lat_deg}, {c.lon_deg} is not on the globe")
        if not c.c_id or ":" not in c.target:
            raise InputError(f"{p}[{i}]: needs a c_id and a host:port target, got {c}")
    return peers


def make_detector(name: str, *, camera: str = "rgb", folder: str | Path | None = None) -> Detector:
    """``replay`` (the emulation's label replay, no DNN) or a real backend: the person+fire
    models for the RGB camera, the thermal person/car model for the thermal one (weights from
    ``folder``, default the shipped models/)."""
    if camera not in CAMERAS:
        raise InputError(f"unknown camera {camera!r}: choose one of {', '.join(CAMERAS)}")
    if name == "replay":
        return LabelReplayDetector()
    if name in DETECTORS and camera == "thermal":
        return load_detector("thermal", backend=name, threads=1)
    if name in DETECTORS:
        return load_service_drone_detector(
            backend=name, folder=Path(folder) if folder is not None else None
        )
    raise InputError(f"unknown detector {name!r}: choose one of {', '.join(DETECTORS)}")


class ServiceDroneProcess:
    def __init__(
        self,
        cfg: SdConfig,
        *,
        clock: Clock | None = None,
        flights: dict[str, FlightLink] | None = None,
    ) -> None:
        self.cfg = cfg
        self.clock = clock or SystemClock(speedup=cfg.speedup, anchor_wall_s=cfg.anchor_wall_s)
        cameras = cfg.extra.get("cameras") or {}
        thermal = cfg.camera == "thermal"
        # Drones with a real camera need no labelled pool; the emulation's drones do.
        images = (
            (load_thermal_folder if thermal else load_labelled_folder)(cfg.frames_dir)
            if cfg.frames_dir or len(cameras) < len(cfg.sd_ids)
            else []
        )
        detector = make_detector(
            cfg.detector, camera=cfg.camera, folder=cfg.extra.get("models_dir")
        )
        self.flights: dict[str, FlightLink] = dict(flights or {})
        if not self.flights:
            # 1 Hz telemetry is enough to geotag a frame every 2 s at 5 m/s (at most 5 m
            # stale) and keeps 40 links cheap.
            link = scaled_link(speedup=cfg.speedup, stream_rate_hz=1.0, tick_s=0.05)
            for sd_id in cfg.sd_ids:
                if sd_id not in cfg.mavlink_urls:
                    raise InputError(
                        f"no MAVLink URL for {sd_id} (give --mavlink {sd_id}=tcp:HOST:PORT)"
                    )
                opts = cfg.extra.get("link_options", {}).get(sd_id)
                if opts is not None:  # a drone file (companion.deploy): its identity, signing, UART
                    self.flights[sd_id] = open_flight(
                        cfg.mavlink_urls[sd_id], opts, clock=self.clock, link=link
                    )
                    continue
                self.flights[sd_id] = MavlinkFlight(
                    cfg.mavlink_urls[sd_id], clock=self.clock, link=link
                )
        self.drones: dict[str, ServiceDrone] = {}
        self.servers: dict[str, grpc.Server] = {}
        self.ports: dict[str, int] = {}
        self.assigned: dict[str, threading.Event] = {}
        for i, sd_id in enumerate(cfg.sd_ids):
            tls = FleetTLS.load(cfg.certs_dir, sd_id) if cfg.certs_dir else None
            frames: Any
            if sd_id in cameras:
                frames = open_camera(cameras[sd_id], clock=self.clock, source=sd_id)
            else:
                frames = (ThermalFrames if thermal else LabelledFrames)(
                    images=images,
                    clock=self.clock,
                    duration_s=cfg.duration_s,
                    p_start=cfg.p_start,
                    p_end=cfg.p_end,
                    seed=cfg.seed * 1000 + i,
                    source=sd_id,
                )
            drone = ServiceDrone(
                sd_id=sd_id,
                flight=self.flights[sd_id],
                frames=frames,
                detector=detector,
                clock=self.clock,
                coordinators=cfg.coordinators,
                base_station=cfg.base_station,
                perimeter=cfg.perimeter,
                tls=tls,
                outbox=(
                    Outbox(
                        path=Path(cfg.outbox_dir) / f"{sd_id}.outbox.sqlite",
                        sd_id=sd_id,
                        clock=self.clock,
                    )
                    if cfg.outbox_dir
                    else None
                ),
                frame_interval_s=cfg.frame_interval_s,
                travel_mode_of=_mode_drawer(cfg.car_share),
            )
            self.drones[sd_id] = drone
            if cfg.extra.get("health"):  # a drone file: report the doctor's live checks
                live = LiveHealth(
                    drone_id=sd_id, certs_dir=cfg.certs_dir, log_dir=cfg.extra.get("log_dir")
                )
                drone.health_fn = lambda d=drone, h=live: to_pb(h.checks(d), t_wall_s=time.time())
            ev = threading.Event()
            self.assigned[sd_id] = ev
            svc = _AssignWatch(drone, ev)
            server = make_server(max_workers=2)
            pbg.add_ServiceDroneServicer_to_server(svc, server)
            self.ports[sd_id] = bind(server, f"{cfg.listen_host}:0", tls=tls)
            self.servers[sd_id] = server
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.on_tick: Callable[[], None] | None = None  # called once per main-loop turn

    def status(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "t_wall_s": time.time(),
            "t_fleet_s": self.clock.wall(),
            "drones": {},
        }
        for sd_id, d in self.drones.items():
            tel = d.flight.telemetry()
            s = {k: v for k, v in d.stats.__dict__.items() if k not in ("detect_ms", "acked_r_ids")}
            s["assigned"] = self.assigned[sd_id].is_set()
            s["outbox"] = asdict(d.outbox.counts())
            s["position"] = None if tel is None else [tel.lat_deg, tel.lon_deg, tel.alt_m]
            # The autopilot's BATTERY_STATUS (-1: not known): the base station's battery watch.
            s["battery_pct"] = -1.0 if tel is None else float(tel.battery_pct)
            # The mission item being flown (MISSION_CURRENT): the base station re-partitions
            # only what lies ahead of it after an SD loss.
            s["mission_seq"] = None if tel is None or not s["assigned"] else int(tel.mission_seq)
            out["drones"][sd_id] = s
        return out

    def _drone_main(self, sd_id: str) -> None:
        drone = self.drones[sd_id]
        if not self.assigned[sd_id].wait(self.cfg.mission_timeout_s):
            log.error("%s: no mission within %.0f s", sd_id, self.cfg.mission_timeout_s)
            return
        wait = getattr(drone.flight, "wait_airborne", None)
        if wait is not None:
            try:
                wait(self.cfg.mission_timeout_s)
            except Exception as exc:
                log.error("%s: cannot fly: %s", sd_id, exc)
                drone.check_autopilot()  # a failed pack refuses arming: say so before leaving
                return
        drone.run(duration_s=self.cfg.duration_s)

    def stop(self) -> None:
        self._stop.set()
        for d in self.drones.values():
            d.stop()

    def run(self) -> int:
        for s in self.servers.values():
            s.start()
        if self.cfg.port_file:
            write_atomic_text(self.cfg.port_file, json.dumps(self.ports))
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, lambda *_: self.stop())
        for d in self.drones.values():
            if d.outbox.counts().pending:
                # Restarted: what a killed process left unacknowledged goes out first.
                threading.Thread(
                    target=d.flush_outbox, name=f"{d.sd_id}-resend", daemon=True
                ).start()
        for sd_id in self.cfg.sd_ids:
            t = threading.Thread(
                target=self._drone_main, args=(sd_id,), name=f"{sd_id}-frames", daemon=True
            )
            t.start()
            self._threads.append(t)
        follow = (
            CoordinatorsFollower(Path(self.cfg.coordinators_file))
            if self.cfg.coordinators_file
            else None
        )
        while any(t.is_alive() for t in self._threads) and not self._stop.is_set():
            peers = follow.poll() if follow is not None else None
            if peers is not None:
                log.info("coordinators now %s", [c.c_id for c in peers])
                for d in self.drones.values():
                    d.set_coordinators(peers)
            for d in self.drones.values():
                try:
                    d.check_autopilot()  # a failsafe RTL/LAND: stop surveying, tell the base
                except Exception:
                    log.exception("%s: autopilot check failed", d.sd_id)
            if self.cfg.status_file:
                write_atomic_text(self.cfg.status_file, json.dumps(self.status()))
            if self.on_tick is not None:  # e.g. the systemd watchdog (companion.deploy)
                self.on_tick()
            time.sleep(1.0)
        self.stop()
        for t in self._threads:
            t.join(10.0)
        if self.cfg.status_file:
            write_atomic_text(self.cfg.status_file, json.dumps({**self.status(), "stopped": True}))
        if self.cfg.stats_file:
            stats = {}
            for sd_id, d in self.drones.items():
                s = dict(d.stats.__dict__)
                ms = sorted(s.pop("detect_ms"))
                s["detect_ms_p50"] = ms[len(ms) // 2] if ms else None
                s["detector"] = d.detector.name
                s["outbox"] = asdict(d.outbox.counts())
                s["acked_r_ids"] = d.outbox.acked_r_ids()  # across restarts of this SD
                stats[sd_id] = s
            write_atomic_text(self.cfg.stats_file, json.dumps(stats))
        for s in self.servers.values():
            s.stop(grace=1.0)
        for d in self.drones.values():
            d.close()
        for f in self.flights.values():
            f.close()
        return 0


class _AssignWatch(ServiceDroneService):
    """Marks the drone as assigned once a mission was accepted."""

    def __init__(self, drone: ServiceDrone, assigned: threading.Event) -> None:
        super().__init__(drone)
        self._assigned = assigned

    def AssignMission(self, request: Any, context: grpc.ServicerContext) -> Any:
        ack = super().AssignMission(request, context)
        self._assigned.set()
        return ack
