"""``aeroresq gs serve``: the base station's BaseStation gRPC service."""

from __future__ import annotations

import argparse
from typing import Any

from groundstation.livemap.app import add_map_args, map_config
from missions.cliutil import add_fire_args, any_int, finite_float, positive_float
from missions.errors import InputError


def _serve(args: argparse.Namespace) -> int:
    # deferred: loads cryptography, grpc, scipy, ... only when needed
    from groundstation.basestation.server import ServeConfig, serve

    # deferred: loads shapely only when needed
    from missions.fires import resolve_perimeter

    perimeter = None
    if args.fire or args.perimeter:
        perimeter = resolve_perimeter(fire=args.fire, perimeter_path=args.perimeter, at=args.at)
    return serve(
        ServeConfig(
            listen=args.listen,
            perimeter=perimeter,
            certs_dir=args.certs,
            name=args.name,
            log_path=args.log,
            port_file=args.port_file,
            seed=args.seed,
            fallback=_fallback(args),
            sd_plan=args.plan,
            map=map_config(args, args.map) if args.map else None,
        )
    )


def _fallback(args: argparse.Namespace) -> Any:
    # deferred: loads grpc, scipy, shapely only when needed
    from groundstation.basestation.fallback import FallbackConfig

    given = [args.store, args.groundmap, args.safe_zones]
    if not any(given):
        return None
    if not all(given):
        raise InputError(
            "routing at the base station needs --store, --groundmap and --safe-zones together"
        )
    return FallbackConfig(
        store_uri=args.store,
        groundmap_path=args.groundmap,
        safe_zones_path=args.safe_zones,
        planner=args.planner,
        fleet_file=args.fleet_file,
        heartbeat_interval_s=args.heartbeat_interval_s,
        speedup=args.speedup,
        anchor_wall_s=args.anchor_wall_s,
        events_path=args.events,
        status_file=args.status_file,
    )


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "serve",
        help="serve BaseStation (fire reports, lost drones, hover plans)",
        description="Serve the BaseStation gRPC service until interrupted.",
    )
    add_fire_args(p)
    p.add_argument("--listen", default="127.0.0.1:50050", help="HOST:PORT (port 0 picks one)")
    p.add_argument("--certs", default=None, help="fleet certificate folder (mTLS)")
    p.add_argument("--name", default="bs", help="this base station's certificate name")
    p.add_argument("--log", default=None, help="JSON-lines record of every report")
    p.add_argument("--port-file", default=None, help="write the bound port here")
    p.add_argument("--seed", type=any_int, default=0, help="seed of the hover-point candidates")
    p.add_argument(
        "--map",
        default=None,
        metavar="HOST:PORT",
        help="also serve the operator's live map (loopback; elsewhere needs --token or --mtls)",
    )

    p.add_argument(
        "--plan",
        default=None,
        metavar="DIR",
        help="the fleet plan (gs plan --out DIR): on each new perimeter version the registry's "
        "live SDs are re-planned over its unsurveyed part and their missions uploaded",
    )
    add_map_args(p)
    g = p.add_argument_group(
        "fallback routing",
        "with these the base station routes and stores requests when no CD answers, and is "
        "the fleet's witness (liveness down to the last CD)",
    )
    g.add_argument("--store", default=None, help="the CDs' request store URI")
    g.add_argument("--groundmap", default=None, help="the CDs' ground-map artifact")
    g.add_argument("--safe-zones", default=None, help="the CDs' safe-zone file")
    g.add_argument("--planner", default="fast", help="escape planner (as the CDs')")
    g.add_argument("--fleet-file", default=None, help="JSON fleet file naming a witness")
    g.add_argument("--heartbeat-interval-s", type=positive_float, default=30.0)
    g.add_argument("--speedup", type=positive_float, default=1.0)
    g.add_argument("--anchor-wall-s", type=finite_float, default=None)
    g.add_argument("--events", default=None, help="JSON-lines events of the fallback pipeline")
    g.add_argument("--status-file", default=None)
    p.set_defaults(func=_serve)
