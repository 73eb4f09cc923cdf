"""The emulation's launch phase: SITL vehicles, base station, CDs, SDs, the fleet file, missions.

Each step reads the run's :class:`~sitl.emulate.prepare.Prepared` and goes through the run's
wiring (:mod:`sitl.emulate.wiring`) wherever faults change how drones reach each other.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from missions.clock import SystemClock
from sitl.emulate.drone_files import run_args, write_cd_file, write_sd_files
from sitl.emulate.livefeed import start_feed
from sitl.emulate.prepare import Prepared
from sitl.emulate.procs import cli_args, wait_file
from sitl.emulate.wiring import bs_tls

if TYPE_CHECKING:
    from sitl.emulate.run import Emulation

IMAGES_DIR = Path(__file__).with_name("images")
THERMAL_IMAGES_DIR = Path(__file__).with_name("images_thermal")


@dataclass
class LaunchedFleet:
    """The fleet's processes once every one is up."""

    bs_target: str
    coordinators: list[dict[str, Any]]  # c_id, target, lat_deg, lon_deg per CD
    groups: list[list[str]]  # SD ids per companion process sdpN
    sd_ports: dict[str, int]

    @property
    def sd_procs(self) -> list[str]:
        """The SD companion processes' names."""
        return [f"sdp{g}" for g in range(len(self.groups))]

    def sd_process_of(self) -> dict[str, str]:
        """The process hosting each SD."""
        return {sd: f"sdp{g}" for g, ids in enumerate(self.groups) for sd in ids}

    def sd_targets(self) -> dict[str, str]:
        """Each SD's gRPC address."""
        return {sd: f"127.0.0.1:{p}" for sd, p in self.sd_ports.items()}


def drone_common(emu: Emulation) -> dict[str, Any]:
    """The drone-file settings every drone shares (clock, probabilities, walks)."""
    cfg = emu.cfg
    return {
        "speedup": cfg.speedup,
        "anchor_wall_s": emu.clock_anchor,
        "p_start": cfg.p_start,
        "p_end": cfg.p_end,
        "walk_interval_s": cfg.walk_interval_s,
    }


def start_vehicles(
    emu: Emulation, prep: Prepared, clock: SystemClock
) -> tuple[dict[str, str], dict[str, str]]:
    """Start one SITL vehicle per drone (and the telemetry feed); returns SD and CD MAVLink URLs.

    SDs boot at the start of their routes, CDs at their hover points.
    """
    # deferred: loads pymavlink only when needed
    from sitl.vehicle.config import VehicleConfig
    from sitl.vehicle.vehicle_host import SitlFleet

    cfg, sd_ids, cd_ids, plan = emu.cfg, prep.sd_ids, prep.cd_ids, prep.plan
    n_sd = len(sd_ids)
    configs = [
        VehicleConfig(
            sysid=i + 1,
            home=plan.sd_routes[sd][0],
            cruise_speed_mps=cfg.sd_speed_mps,
            seed=cfg.seed,
        )
        for i, sd in enumerate(sd_ids)
    ]
    configs += [
        VehicleConfig(sysid=n_sd + i + 1, home=plan.cd_hover[cd], seed=cfg.seed)
        for i, cd in enumerate(cd_ids)
    ]
    # deferred: loads cryptography, grpc, pymavlink, ... only when needed
    from sitl.emulate.spares import pad_latlon, spare_ids

    spares = spare_ids(n_sd, cfg.spares)
    configs += [  # the spare pool: on the pad at the base, after every planned vehicle
        VehicleConfig(sysid=len(configs) + i + 1, home=pad_latlon(plan), cruise_speed_mps=cfg.sd_speed_mps, seed=cfg.seed)
        for i in range(len(spares))
    ]  # fmt: skip
    configs += [  # the pool's CDs, after its SDs
        VehicleConfig(sysid=len(configs) + i + 1, home=pad_latlon(plan), seed=cfg.seed)
        for i in range(cfg.cd_spares)
    ]
    emu.sitl = SitlFleet(configs=configs, clock=clock, base_port=0).start()
    spec = cfg.extra.get("autopilot")
    real_ids: list[str] = []
    if spec:
        # deferred: loads pymavlink only when needed
        from sitl.vehicle.realfleet import parse_autopilot

        real_ids = parse_autopilot(spec, cd_ids=cd_ids, sd_ids=sd_ids)
    emu.feed = start_feed(
        emu, anchor_wall_s=emu.clock_anchor, ids=[*sd_ids, *cd_ids], real_ids=real_ids
    )
    sd_urls = {sd: emu.sitl.vehicles[i].url for i, sd in enumerate(sd_ids)}
    # The first --serial-sd SDs reach their autopilot through a pty, as over a UART.
    sd_urls.update(emu.serial_links(sd_ids[: cfg.serial_sd], sd_urls))
    cd_urls = {cd: emu.sitl.vehicles[n_sd + i].url for i, cd in enumerate(cd_ids)}
    if spec:  # --autopilot arducopter[:N|:cds|:ids]: real firmware
        # deferred: loads pymavlink only when needed
        from sitl.vehicle.realfleet import start_for_emulation

        emu.real, real_urls = start_for_emulation(
            spec, cd_ids=cd_ids, sd_ids=sd_ids, configs=configs,
            speedup=cfg.speedup, sd_speed_mps=cfg.sd_speed_mps, out=emu.out,
        )  # fmt: skip
        cd_urls.update({d: u for d, u in real_urls.items() if d in cd_urls})
        sd_urls.update({d: u for d, u in real_urls.items() if d in sd_urls})
    return sd_urls, cd_urls


def bs_fallback(emu: Emulation, prep: Prepared) -> Any:
    """The base station's routing when no CD answers, and its witness role (on by default)."""
    if not emu.cfg.extra.get("bs_fallback", True):
        return None
    # deferred: loads grpc, scipy only when needed
    from groundstation.basestation.fallback import FallbackConfig

    return FallbackConfig(
        store_uri=emu.store_uri("bs"),
        groundmap_path=prep.groundmap_path,
        safe_zones_path=prep.safe_zones_path,
        planner=emu.cfg.planner,
        fleet_file=str(emu.out / "fleet.json"),
        heartbeat_interval_s=emu.cfg.heartbeat_interval_s,
        speedup=emu.cfg.speedup,
        anchor_wall_s=emu.clock_anchor,
        events_path=str(emu.out / "events" / "bs.jsonl"),  # read with the CDs' by the report
        status_file=str(emu.out / "status" / "bs.json"),
        extra={"certs_dir": str(prep.certs) if prep.certs else None},
    )


def bs_fallback_args(fb: Any) -> list[str]:
    """``gs serve``'s options for fallback config ``fb`` (none when it is None)."""
    if fb is None:
        return []
    return [
        *("--store", fb.store_uri, "--groundmap", fb.groundmap_path),
        *("--safe-zones", fb.safe_zones_path, "--planner", fb.planner),
        *("--fleet-file", fb.fleet_file, "--heartbeat-interval-s", str(fb.heartbeat_interval_s)),
        *("--speedup", str(fb.speedup), "--anchor-wall-s", repr(fb.anchor_wall_s)),
        *("--events", fb.events_path, "--status-file", fb.status_file),
    ]


def start_base_station(emu: Emulation, prep: Prepared, fallback: Any) -> str:
    """Start the base station (``gs serve``, or in this process with faults); its host:port."""
    cfg = emu.cfg
    log_path = emu.out / "events" / "bs.jsonl"

    def spawn() -> str:
        port_file = emu.out / "status" / "bs.port"
        emu.spawn(
            "bs",
            cli_args(
                *("gs", "serve", "--fire", cfg.fire), *(["--at", cfg.at] if cfg.at else []),
                *("--listen", "127.0.0.1:0", "--port-file", str(port_file), "--log", str(log_path)),
                *(["--certs", str(prep.certs)] if prep.certs else []),
                *bs_fallback_args(fallback),
            ),
        )  # fmt: skip
        return f"127.0.0.1:{wait_file(port_file, [emu.procs['bs']], 60).strip()}"

    return emu.wiring.start_base_station(spawn=spawn, log_path=log_path, fallback=fallback)


def cd_drone_file(
    emu: Emulation,
    prep: Prepared,
    *,
    cd: str,
    mavlink_url: str,
    system_id: int,
    hover: tuple[float, float],
    bs_target: str,
) -> Path:
    """CD ``cd``'s drone file (``OUT/drones/<cd>.toml``), as on a Jetson (companion.deploy)."""
    cfg = emu.cfg
    return write_cd_file(
        emu.out,
        cd=cd,
        mavlink_url=mavlink_url,
        system_id=system_id,
        store_uri=emu.store_uri(cd),
        groundmap=prep.groundmap_path,
        safe_zones=prep.safe_zones_path,
        fire=cfg.fire,
        at=cfg.at,
        planner=cfg.planner,
        car_share=cfg.car_share,
        hover=hover,
        base_station=emu.wiring.route(cd, "bs", bs_target),
        peers_file=str(emu.wiring.fleet_file(emu.out, cd)),
        heartbeat_interval_s=cfg.heartbeat_interval_s,
        certs_dir=str(prep.certs) if prep.certs else None,
        status_dir=emu.out / "status",
        events=str(emu.out / "events" / f"{cd}.jsonl"),
        common=drone_common(emu),
        # a real CD's hover mission came from the base station's uploader (realfleet)
        hover_preloaded=emu.real is not None and cd in emu.real.ids,
    )


def start_cds(
    emu: Emulation, prep: Prepared, *, cd_urls: dict[str, str], bs_target: str
) -> list[dict[str, Any]]:
    """Start one companion process per CD, each from its drone file; returns the coordinators."""
    cd_ids, n_sd = prep.cd_ids, len(prep.sd_ids)
    for cd in cd_ids:
        # Each drone starts from its own drone file, as on a Jetson (companion.deploy).
        cd_file = cd_drone_file(
            emu,
            prep,
            cd=cd,
            mavlink_url=cd_urls[cd],
            system_id=n_sd + cd_ids.index(cd) + 1,
            hover=prep.plan.cd_hover[cd],
            bs_target=bs_target,
        )
        emu.spawn(cd, cli_args(*run_args([cd_file])))
    coordinators = []
    for cd in cd_ids:
        port = wait_file(emu.out / "status" / f"{cd}.port", [emu.procs[cd]], 180).strip()
        lat, lon = prep.plan.cd_hover[cd]
        coordinators.append(
            {"c_id": cd, "target": f"127.0.0.1:{port}", "lat_deg": lat, "lon_deg": lon}
        )
    (emu.out / "coordinators.json").write_text(json.dumps(coordinators))
    return coordinators


# SD processes start this many at a time. Every drone a process (40 interpreters importing
# grpc, numpy and pymavlink at once) held 2 cores at load 40+ for a minute: the launcher's
# SITL thread starved and the SDs' vehicle links were declared lost before the flights began.
SD_SPAWN_WAVE = 4


def start_sds(
    emu: Emulation,
    prep: Prepared,
    *,
    sd_urls: dict[str, str],
    bs_target: str,
    coordinators: list[dict[str, Any]],
) -> tuple[list[list[str]], dict[str, int]]:
    """Start the SD companion processes; returns their SD groups and each SD's gRPC port."""
    cfg, sd_ids = emu.cfg, prep.sd_ids
    groups = emu.wiring.sd_groups(sd_ids, per_process=cfg.sds_per_process)
    sd_ports: dict[str, int] = {}
    starting: list[str] = []
    for g, ids in enumerate(groups):
        name = f"sdp{g}"
        coord_file = emu.wiring.coordinators_file(
            emu.out, name=name, src=ids[0] if len(ids) == 1 else name, coordinators=coordinators
        )
        sd_files = write_sd_files(
            emu.out,
            name=name,
            sd_ids=ids,
            mavlink_urls=sd_urls,
            system_ids={sd: i + 1 for i, sd in enumerate(sd_ids)},
            frames_dir=str(THERMAL_IMAGES_DIR if cfg.camera == "thermal" else IMAGES_DIR),
            camera=cfg.camera,
            frame_interval_s=cfg.frame_interval_s,
            detector=cfg.detector,
            duration_s=cfg.duration_s,
            fire=cfg.fire,
            at=cfg.at,
            base_station=bs_target,
            coordinators_file=str(coord_file),
            certs_dir=str(prep.certs) if prep.certs else None,
            status_dir=emu.out / "status",
            common={**drone_common(emu), "seed": cfg.seed + g},
            state_dir=str(emu.out / "outbox"),
            car_share=cfg.car_share,
        )
        emu.spawn(name, cli_args(*run_args(sd_files)))
        starting.append(name)
        if len(starting) >= SD_SPAWN_WAVE:
            _collect_ports(emu, starting, into=sd_ports)
    _collect_ports(emu, starting, into=sd_ports)
    return groups, sd_ports


def _collect_ports(emu: Emulation, names: list[str], *, into: dict[str, int]) -> None:
    """Wait for the SD processes ``names`` to serve; their SDs' ports go ``into``; empties ``names``."""
    for name in names:
        into.update(
            json.loads(wait_file(emu.out / "status" / f"{name}.port", [emu.procs[name]], 180))
        )
    names.clear()


def launch(emu: Emulation, prep: Prepared, clock: SystemClock) -> LaunchedFleet:
    """Start every process of the fleet, tell the CDs their peers and upload the SDs' missions."""
    # deferred: loads cryptography, grpc only when needed
    from groundstation.basestation.station import assign_missions

    sd_urls, cd_urls = start_vehicles(emu, prep, clock)
    fallback = bs_fallback(emu, prep)
    bs_target = start_base_station(emu, prep, fallback)
    coordinators = start_cds(emu, prep, cd_urls=cd_urls, bs_target=bs_target)
    groups, sd_ports = start_sds(
        emu, prep, sd_urls=sd_urls, bs_target=bs_target, coordinators=coordinators
    )
    fleet = LaunchedFleet(
        bs_target=bs_target, coordinators=coordinators, groups=groups, sd_ports=sd_ports
    )
    # Every CD now learns its peers and the SDs: heartbeats, election, recovery.
    peers: dict[str, Any] = {
        "cds": {c["c_id"]: c["target"] for c in coordinators},
        "sds": fleet.sd_targets(),
    }
    if fallback is not None:  # the base station is the fleet's witness
        peers["witness"] = {"id": "bs", "target": bs_target}
    emu.wiring.write_fleet(emu.out, peers, cd_ids=prep.cd_ids, witness=fallback is not None)
    preloaded: set[str] = set()
    if emu.real is not None:  # real SDs: the base station's uploader gives them their survey
        # deferred: loads pymavlink only when needed
        from sitl.vehicle.realfleet import upload_sd_missions

        preloaded = upload_sd_missions(emu.real, prep.plan.sd_missions)
    assign_missions(
        prep.plan.sd_missions,
        fleet.sd_targets(),
        speed_mps=emu.cfg.sd_speed_mps,
        version="emulate-0",
        tls=bs_tls(prep.certs),
        preloaded=preloaded,
    )
    return fleet
