"""Run the base station's BaseStation service as a process (``aeroresq gs serve``)."""

from __future__ import annotations

import json
import logging
import signal
import threading
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.basestation.fallback import FallbackConfig, build_fallback
from groundstation.basestation.firefollow import attach_fire_follower, targets_from_fleet_file
from groundstation.basestation.sdfollow import SdFollower, attach_sd_follower, load_sd_plan
from groundstation.basestation.service import BaseStationService
from groundstation.certs import fleet_roster
from groundstation.livemap.basestation import attach_map
from missions.clock import SystemClock
from missions.errors import InputError
from missions.perimeter import Perimeter
from missions.placement import farthest_first, sample_candidates
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import FleetTLS, bind, make_server, write_atomic_text

log = logging.getLogger(__name__)

LatLon = tuple[float, float]


def hover_points(
    perimeter: Perimeter, c_ids: Sequence[str], *, seed: int = 0, n_candidates: int = 500
) -> dict[str, LatLon]:
    """§4.2: random candidates inside the fire, then farthest-first, one per coordinator."""
    cand = sample_candidates(perimeter.geometry, n=n_candidates, rng=np.random.default_rng(seed))
    idx = farthest_first(cand, k=len(c_ids))
    return {c: (float(cand[i][0]), float(cand[i][1])) for c, i in zip(c_ids, idx, strict=True)}


@dataclass
class ServeConfig:
    listen: str = "127.0.0.1:0"
    perimeter: Perimeter | None = None
    certs_dir: str | None = None
    name: str = "bs"
    log_path: str | None = None
    port_file: str | None = None
    seed: int = 0
    fallback: FallbackConfig | None = None  # route and store when no CD answers (and witness)
    sd_plan: str | None = None  # gs plan's folder: re-plan its SDs on each perimeter version
    map: Any = None  # groundstation.livemap.server.MapConfig: also serve the live map


def serve(cfg: ServeConfig, *, stop: threading.Event | None = None) -> int:
    """Serve until SIGTERM/SIGINT (or ``stop``)."""
    perimeter = cfg.perimeter
    if cfg.sd_plan is not None and perimeter is None:
        raise InputError("re-planning the SDs (--plan) needs the fire: --fire or --perimeter")
    follower: SdFollower | None = None
    svc = BaseStationService(
        log_path=cfg.log_path,
        # Under mTLS the certificate folder is the fleet's roster: reports of other ids are refused.
        known_drones=fleet_roster(cfg.certs_dir) if cfg.certs_dir else None,
    )
    if perimeter is not None:
        # Hover plans over the fire as it is now: drone reports move it (firefollow).
        svc.hover_planner = lambda c_ids: hover_points(
            svc.current_perimeter or perimeter, c_ids, seed=cfg.seed
        )
        svc.state.perimeter_version = perimeter.version_id
        follower = _follow_fire(svc, cfg, perimeter)
        if follower is not None:  # a lost SD's stretch is re-partitioned over the live SDs
            svc.on_lost_drone = follower.lost_drone
    try:
        return _serve(svc, cfg, perimeter, stop=stop)
    finally:
        if follower is not None:
            follower.close()


def _serve(
    svc: BaseStationService,
    cfg: ServeConfig,
    perimeter: Perimeter | None,
    *,
    stop: threading.Event | None,
) -> int:
    if cfg.fallback is not None:
        return _serve_with_fallback(svc, cfg, stop=stop)
    tls = FleetTLS.load(cfg.certs_dir, cfg.name) if cfg.certs_dir else None
    server = make_server(max_workers=8)
    pbg.add_BaseStationServicer_to_server(svc, server)
    port = bind(server, cfg.listen, tls=tls)
    server.start()
    live = None
    if cfg.map is not None:
        live = attach_map(svc, cfg.map, perimeter=perimeter)
    if cfg.port_file:
        write_atomic_text(cfg.port_file, f"{port}\n")
    print(json.dumps({"serving": "BaseStation", "port": port, "mtls": tls is not None}), flush=True)
    ev = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: ev.set())
    ev.wait()
    server.stop(grace=2.0).wait(5.0)
    if live is not None:
        live.stop()
    svc.close()
    return 0


def _serve_with_fallback(
    svc: BaseStationService, cfg: ServeConfig, *, stop: threading.Event | None
) -> int:
    """BaseStation and the base station's Coordinator (fallback intake, witness) on one port."""
    assert cfg.fallback is not None
    proc = build_fallback(
        svc,
        name=cfg.name,
        listen=cfg.listen,
        cfg=cfg.fallback,
        perimeter=cfg.perimeter,
        certs_dir=cfg.certs_dir,
    )
    proc.cfg = replace(proc.cfg, port_file=cfg.port_file)  # written once the server is up
    print(
        json.dumps(
            {"serving": "BaseStation+Coordinator", "port": proc.port, "mtls": proc.tls is not None}
        ),
        flush=True,
    )
    if stop is not None:

        def _stopper() -> None:
            stop.wait()
            proc.stop()

        threading.Thread(target=_stopper, daemon=True).start()
    try:
        return proc.run()
    finally:
        svc.close()


def _follow_fire(
    svc: BaseStationService, cfg: ServeConfig, perimeter: Perimeter
) -> SdFollower | None:
    """Fire reports -> versions -> every CD (the fleet file's) and the base station's own;
    with ``--plan`` the live SDs are re-planned over each version too (:mod:`.sdfollow`)."""
    fb = cfg.fallback
    clock = SystemClock(
        speedup=fb.speedup if fb else 1.0, anchor_wall_s=fb.anchor_wall_s if fb else None
    )
    fleet_file = fb.fleet_file if fb else None

    def targets() -> dict[str, str]:
        mine = _own_target(cfg) if fb else None  # its own coordinator retries no-route requests
        own = {cfg.name: mine} if mine else {}
        return targets_from_fleet_file(fleet_file, own=own) if fleet_file else own

    tls = FleetTLS.load(cfg.certs_dir, cfg.name) if cfg.certs_dir else None
    sds = None
    if cfg.sd_plan is not None:
        plan = load_sd_plan(cfg.sd_plan)
        if plan.perimeter_version and plan.perimeter_version != perimeter.version_id:
            log.warning(
                "the plan in %s was made on %s, the fire given is %s: re-plans start from it",
                cfg.sd_plan,
                plan.perimeter_version,
                perimeter.version_id,
            )
        sds = attach_sd_follower(
            registry=svc.registry,
            plan=plan,
            perimeter=perimeter,
            sender_id=cfg.name,
            clock=clock,
            record=svc.record,
            tls=tls,
            seed=cfg.seed,
        )
    attach_fire_follower(
        svc,
        start=perimeter,
        targets=targets,
        clock=clock,
        tls=tls,
        also=sds.perimeter_changed if sds is not None else None,
    )
    return sds


def _own_target(cfg: ServeConfig) -> str | None:
    """This base station's address, once its port file is written."""
    if cfg.port_file and Path(cfg.port_file).exists():
        port = Path(cfg.port_file).read_text().strip()
        return f"127.0.0.1:{port}" if port else None
    port = cfg.listen.rpartition(":")[2]
    return cfg.listen if port not in ("", "0") else None
