"""``aeroresq gs map --replay OUT | --follow OUT``: the live map of a finished or running emulation."""

from __future__ import annotations

import argparse
import signal
import threading
from typing import Any

from groundstation.livemap.app import add_map_args, announce, map_config, start_follow, start_replay
from missions.cliutil import positive_float
from missions.errors import InputError


def _map(args: argparse.Namespace) -> int:
    if bool(args.replay) == bool(args.follow):
        raise InputError(
            "give one of --replay OUT (a finished run) or --follow OUT (a running one)"
        )
    cfg = map_config(args, args.map, port_file=args.port_file)
    if args.replay:
        server, feed = start_replay(args.replay, cfg, speed=args.speed, groundmap=args.groundmap)
    else:
        server, feed = start_follow(args.follow, cfg, groundmap=args.groundmap)
    announce(server)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    stop.wait()
    feed.stop()
    server.stop()
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "map",
        help="the operator's live map of an emulation (--follow: running, --replay: finished)",
        description="Serve the live map (fire, fleet, evacuees, failures) replaying an "
        "emulation's out folder from its event logs, with play/pause/speed.",
    )
    p.add_argument(
        "--replay", default=None, metavar="OUT", help="a finished `aeroresq emulate --out` folder"
    )
    p.add_argument(
        "--follow", default=None, metavar="OUT", help="the out folder of an emulation still running"
    )
    p.add_argument(
        "--map", default="127.0.0.1:8080", help="HOST:PORT to serve on (default loopback)"
    )
    p.add_argument(
        "--speed", type=positive_float, default=10.0, help="fleet seconds per second of replay"
    )
    p.add_argument(
        "--groundmap", default=None, help="ground-map artifact of the roads (default: the fire's)"
    )
    p.add_argument("--port-file", default=None, help="write the bound port here")
    add_map_args(p)
    p.set_defaults(func=_map)
