"""A drone started from its file joins the base station's registry, and may follow it.

:func:`cd_registration` and :func:`sd_registrations` wire a running process to
:class:`~companion.deploy.registration.Registration`: its address, position and live
health go to the base station every heartbeat interval. With ``peers = "registry"``:

* an SD takes its coordinators from the registry's CDs (each renewal; a CD that joins
  later is sent to from then on, one whose entry expired is not);
* a CD writes the registry's fleet (``{"cds": ..., "sds": ...}``) to its peers file once
  the registry has settled (``SETTLE_INTERVALS`` renewals after start, so CDs powered on
  together find each other) and joins the fleet from it (``companion.fleet``); SDs that
  register later are beaten from then on. A CD that registers after the fleet formed
  takes SD requests, but the others' heartbeat view is the one they formed with.
"""

from __future__ import annotations

import functools
import json
import logging
import threading
import time
from typing import Any

from companion.deploy.config import DroneConfig
from companion.deploy.health import CdLiveHealth, to_pb
from companion.deploy.registration import Peer, Registration
from missions.proto.rpc import FleetTLS, write_atomic_text

log = logging.getLogger(__name__)

SETTLE_INTERVALS = 2.0
# SDs send to the nearest CD first; one that reports no position is tried last.
_NO_POSITION = (90.0, 0.0)


def _address(cfg: DroneConfig, port: int) -> str:
    """HOST:PORT peers reach it at: the bound port, on ``advertise`` or the listen host."""
    host = cfg.advertise or cfg.listen.rpartition(":")[0]
    return f"{host}:{port}"  # 0.0.0.0: the base station puts in the address it sees


def _tls(cfg: DroneConfig, drone_id: str) -> FleetTLS | None:
    return FleetTLS.load(cfg.certs_dir, drone_id) if cfg.certs_dir else None


def _telemetry_position(flight: Any) -> tuple[float, float] | None:
    tel = flight.telemetry() if flight is not None else None
    return None if tel is None else (float(tel.lat_deg), float(tel.lon_deg))


# ---------------------------------------------------------------------- coordinator
class RegistryFleetFile:
    """A CD's peers file, written from the registry's list (and SDs added to its fleet)."""

    def __init__(self, *, path: str, drone_id: str, proc: Any, settle_wall_s: float) -> None:
        self.path, self.drone_id, self.proc = path, drone_id, proc
        self._settled_at = time.monotonic() + settle_wall_s
        self._written: str | None = None
        self._late_cds: set[str] = set()
        self._lock = threading.Lock()

    def on_peers(self, peers: list[Peer]) -> None:
        if time.monotonic() < self._settled_at:
            return
        cds = {p.drone_id: p.address for p in peers if p.role == "cd"}
        cds.setdefault(self.drone_id, "")  # itself, even before its own entry comes back
        sds = {p.drone_id: p.address for p in peers if p.role == "sd"}
        with self._lock:
            member = self.proc.member
            if self._written is None:
                text = json.dumps({"cds": cds, "sds": sds}, indent=1, sort_keys=True)
                write_atomic_text(self.path, text + "\n")
                self._written = text
                log.info(
                    "%s: fleet from the registry: CDs %s, SDs %s",
                    self.drone_id,
                    sorted(cds),
                    sorted(sds),
                )
                return
            if member is None:
                return  # joining from the file just written
            new = member.watch_sds(sds)
            if new:
                log.info("%s: beating SDs that joined later: %s", self.drone_id, new)
            late = set(cds) - set(member.node.configured) - self._late_cds
            if late:
                self._late_cds |= late
                log.warning(
                    "%s: CDs %s registered after the fleet formed: they take SD requests but "
                    "are not in this fleet's heartbeat view",
                    self.drone_id,
                    sorted(late),
                )


def cd_registration(cfg: DroneConfig, proc: Any) -> Registration | None:
    """The registration of a :class:`companion.cd.runtime.CoordinatorProcess` (None: none)."""
    if not (cfg.base_station and cfg.register):
        return None

    assert cfg.store_uri
    interval = cfg.register_interval_wall_s
    live = CdLiveHealth(
        drone_id=cfg.id,
        store_uri=cfg.store_uri,
        certs_dir=cfg.certs_dir,
        log_dir=cfg.log_dir,
        # A fleet minute, but a fresh store session at most every 10 s of wall time.
        slow_every_s=min(60.0, max(interval, 60.0 / cfg.speedup, 10.0)),
    )
    fleet = (
        RegistryFleetFile(
            path=cfg.registry_fleet_file,
            drone_id=cfg.id,
            proc=proc,
            settle_wall_s=SETTLE_INTERVALS * interval,
        )
        if cfg.peers_mode == "registry"
        else None
    )
    hover = cfg.hover
    return Registration(
        target=cfg.base_station,
        drone_id=cfg.id,
        role="cd",
        address=_address(cfg, proc.port),
        interval_wall_s=interval,
        tls=_tls(cfg, cfg.id),
        health_fn=lambda: to_pb(live.checks(proc), t_wall_s=time.time()),
        position_fn=lambda: hover if hover is not None else _telemetry_position(proc.flight),
        on_peers=None if fleet is None else fleet.on_peers,
    )


# ---------------------------------------------------------------------- service drones
def coordinators_from(peers: list[Peer]) -> list[Any]:
    """The registry's CDs as an SD's :class:`companion.sd.drone.CoordinatorPeer` list."""
    # deferred: loads pymavlink, shapely only when needed
    from companion.sd.drone import CoordinatorPeer

    return [
        CoordinatorPeer(p.drone_id, p.address, *(p.position or _NO_POSITION))
        for p in peers
        if p.role == "cd"
    ]


def sd_registrations(configs: list[DroneConfig], proc: Any) -> list[Registration]:
    """One registration per SD of a :class:`companion.sd.runtime.ServiceDroneProcess`."""
    out: list[Registration] = []
    by_id = {c.id: c for c in configs}
    first = configs[0]
    follow = first.peers_mode == "registry"

    def set_coordinators(peers: list[Peer]) -> None:
        coords = coordinators_from(peers)
        for d in proc.drones.values():
            d.set_coordinators(coords)

    for sd_id, drone in proc.drones.items():
        cfg = by_id[sd_id]
        if not (cfg.base_station and cfg.register):
            continue
        health = drone.health_fn
        out.append(
            Registration(
                target=cfg.base_station,
                drone_id=sd_id,
                role="sd",
                address=_address(cfg, proc.ports[sd_id]),
                interval_wall_s=cfg.register_interval_wall_s,
                tls=_tls(cfg, sd_id),
                health_fn=health,
                position_fn=functools.partial(_telemetry_position, drone.flight),
                # The SDs of one process share their coordinators: the first one follows.
                on_peers=set_coordinators if follow and not out else None,
            )
        )
    return out
