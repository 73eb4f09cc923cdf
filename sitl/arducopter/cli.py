"""``aeroresq sitl arducopter``: N real ArduCopter SITL processes, supervised until stopped."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from typing import Any

from missions.cliutil import number, positive_float
from missions.geodesy import parse_latlon
from sitl.arducopter import ArduCopterError, ArduCopterFleet


def _latlon(text: str) -> tuple[float, float]:
    try:
        return parse_latlon(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _param(text: str) -> tuple[str, float]:
    name, _, value = text.partition("=")
    try:
        return name.strip().upper(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}") from None


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "arducopter",
        help="run N real ArduCopter SITL processes (your own arducopter binary)",
        description="Start N ArduCopter SITL processes, each in its own working directory "
        "with its own ports (TCP 5760+10*I for instance I) and MAVn_* stream rates, "
        "supervise them, and stop them by PID and clean up on Ctrl-C or --duration-s. "
        "The binary: --binary, else $ARDUPILOT_SITL, else ../shared/tools/ardupilot/arducopter.",
    )
    p.add_argument(
        "--instances",
        type=number(lo=1, hi=64, integer=True, what="1-64 instances"),
        default=1,
        help="how many (default 1)",
    )
    p.add_argument("--home", type=_latlon, required=True, help="LAT,LON of instance 0")
    p.add_argument(
        "--home-alt-m",
        type=number(lo=-500, hi=9000, what="an altitude AMSL in m"),
        default=100.0,
        help="home altitude AMSL",
    )
    p.add_argument(
        "--spacing-m",
        type=number(lo=0, hi=10000, what="a spacing in m"),
        default=20.0,
        help="instance i sits this far east",
    )
    p.add_argument(
        "--speedup",
        type=number(lo=0.1, hi=100, what="a speedup in [0.1, 100]"),
        default=1.0,
        help="simulated s per wall s (0.1-100)",
    )
    p.add_argument("--binary", default=None, help="the arducopter SITL binary")
    p.add_argument(
        "--sysid-base",
        type=number(lo=1, hi=255, integer=True, what="a system id 1-255"),
        default=1,
        help="system id of instance 0",
    )
    p.add_argument(
        "--first-instance",
        type=number(lo=0, hi=200, integer=True, what="an instance number"),
        default=0,
        help="lowest -I number to try",
    )
    p.add_argument(
        "--param",
        type=_param,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="an extra parameter for every instance (repeatable), e.g. FS_GCS_ENABLE=1",
    )
    p.add_argument(
        "--duration-s", type=positive_float, default=None, help="stop after this wall time"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        fleet = ArduCopterFleet(
            instances=args.instances,
            home=args.home,
            home_alt_m=args.home_alt_m,
            speedup=args.speedup,
            binary=args.binary,
            sysid_base=args.sysid_base,
            params=dict(args.param),
            first_instance=args.first_instance,
            spacing_m=args.spacing_m,
        ).start()
    except ArduCopterError as exc:
        print(f"aeroresq sitl arducopter: {exc}", file=sys.stderr)
        return 2
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    for inst in fleet.instances:
        print(
            f"arducopter {inst.index}: sysid {inst.sysid} {inst.url} pid {inst.pid} "
            f"dir {inst.workdir}",
            file=sys.stderr,
            flush=True,
        )
    end = None if args.duration_s is None else time.monotonic() + args.duration_s
    try:
        while not done.is_set() and (end is None or time.monotonic() < end):
            dead = [i for i in fleet.instances if not i.alive()]
            if dead:
                print(f"aeroresq sitl arducopter: instance {dead[0].index} exited", file=sys.stderr)
                return 1
            done.wait(0.5)
    finally:
        fleet.stop()
    return 0
