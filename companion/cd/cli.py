"""``aeroresq companion cd``: run a coordinator drone (pipeline + Coordinator gRPC service)."""

from __future__ import annotations

import argparse
from typing import Any

from missions.cliutil import add_fire_args, any_int, finite_float, number
from missions.geodesy import parse_latlon


def _run(args: argparse.Namespace) -> int:
    # deferred: loads cryptography, grpc, scipy, ... only when needed
    from companion.cd.runtime import CdConfig, CoordinatorProcess
    from missions.fires import resolve_perimeter, safe_zones_path

    perimeter = resolve_perimeter(fire=args.fire, perimeter_path=args.perimeter, at=args.at)
    zones = args.safe_zones or str(safe_zones_path(args.fire))
    cfg = CdConfig(
        c_id=args.id,
        store_uri=args.store,
        groundmap_path=args.groundmap,
        safe_zones_path=zones,
        perimeter=perimeter,
        listen=args.listen,
        planner=args.planner,
        alpha=args.alpha,
        beta=args.beta,
        car_share=args.car_share,
        base_station=args.base_station,
        certs_dir=args.certs,
        speedup=args.speedup,
        anchor_wall_s=args.anchor_wall_s,
        route_workers=args.route_workers,
        dedup_radius_m=args.dedup_radius_m,
        dedup_window_s=args.dedup_window_s,
        walk_interval_s=args.walk_interval_s,
        events_path=args.events,
        port_file=args.port_file,
        status_file=args.status_file,
        mavlink_url=args.mavlink,
        hover_latlon=parse_latlon(args.hover) if args.hover else None,
        hover_preloaded=args.hover_preloaded,
        fleet_file=args.fleet_file,
        heartbeat_interval_s=args.heartbeat_interval_s,
    )
    return CoordinatorProcess(cfg).run()


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "cd",
        help="run a coordinator drone",
        description="Run a coordinator drone: route requests, store them, track evacuees.",
    )
    p.add_argument("--id", required=True, help="coordinator id, e.g. cd0")
    p.add_argument("--store", required=True, help="sqlite:PATH or iotdb:HOST:PORT[,HOST:PORT...]")
    p.add_argument(
        "--groundmap", required=True, help="ground-map artifact (aeroresq gs groundmap build)"
    )
    add_fire_args(p)
    p.add_argument(
        "--safe-zones", default=None, help="safe-zone GeoJSON (default: the fire's committed one)"
    )
    p.add_argument(
        "--listen", default="127.0.0.1:0", help="HOST:PORT to serve on (port 0 picks one)"
    )
    p.add_argument("--port-file", default=None, help="write the bound port here")
    p.add_argument("--status-file", default=None, help="write a JSON status here every second")
    p.add_argument("--events", default=None, help="JSON-lines event log (for reports)")
    p.add_argument("--planner", default="fast", choices=["fast", "paper"], help="escape planner")
    p.add_argument("--alpha", type=finite_float, default=1.0, help="cost per second of travel time")
    p.add_argument(
        "--car-share",
        type=number(lo=0, hi=1, what="a share in [0, 1]"),
        default=0.0,
        help="share of requests travelling by car, drawn from each rID (default 0: all on foot)",
    )
    p.add_argument(
        "--beta", type=finite_float, default=1.0, help="seconds of cost per metre climbed"
    )
    p.add_argument("--base-station", default=None, help="HOST:PORT of the BaseStation service")
    p.add_argument(
        "--certs", default=None, help="fleet certificate folder (mTLS); plaintext without"
    )
    p.add_argument("--speedup", type=finite_float, default=1.0, help="clock speedup (emulation)")
    p.add_argument(
        "--anchor-wall-s", type=finite_float, default=None, help="shared clock anchor (emulation)"
    )
    p.add_argument("--route-workers", type=any_int, default=1, help="route worker threads")
    p.add_argument(
        "--dedup-radius-m", type=finite_float, default=5.0, help="same person within this distance"
    )
    p.add_argument("--dedup-window-s", type=finite_float, default=120.0, help="... and this time")
    p.add_argument(
        "--walk-interval-s", type=finite_float, default=10.0, help="tracker update interval"
    )
    p.add_argument(
        "--fleet-file",
        default=None,
        help='JSON {"cds": {id: HOST:PORT}, "sds": {...}}: join heartbeats/recovery when it appears',
    )
    p.add_argument(
        "--heartbeat-interval-s", type=finite_float, default=30.0, help="heartbeat period (fleet s)"
    )
    p.add_argument(
        "--mavlink", default=None, help="this CD's autopilot (tcp:HOST:PORT): fly to --hover"
    )
    p.add_argument(
        "--hover", default=None, help="LAT,LON hover point (from the base station's plan)"
    )
    p.add_argument(
        "--hover-preloaded",
        action="store_true",
        help="the base station already uploaded the hover mission: read it back and check "
        "it instead of uploading it again (a different one is not flown)",
    )
    p.set_defaults(func=_run)
