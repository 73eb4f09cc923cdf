"""``aeroresq sitl vehicle`` (serve simulated ArduCopters) and ``aeroresq sitl fault`` (inject faults)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from missions.cliutil import any_int, finite_float, number
from missions.errors import InputError
from missions.geodesy import parse_latlon
from sitl.fault_spec import FaultError, FaultSpec


def _hostport(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    try:
        p = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"port {port!r} is not a number in {text!r}") from None
    if not 0 < p < 65536:
        raise argparse.ArgumentTypeError(f"port {p} is outside 1..65535 in {text!r}")
    return host, p


def _home(text: str) -> tuple[float, float, float | None]:
    parts = text.split(",")
    try:
        if len(parts) == 3:
            lat, lon = parse_latlon(",".join(parts[:2]))
            return lat, lon, float(parts[2])
        lat, lon = parse_latlon(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return lat, lon, None


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "vehicle",
        help="serve N simulated ArduCopters (TCP 5760+10*i, one client at a time each)",
        description="Serve N ArduCopter-compatible vehicles in one process. Vehicle i has system id "
        "SYSID_BASE+i and TCP port BASE_PORT+10*i. The simulation starts at once "
        "(ArduPilot SITL waits for the first client on serial 0).",
    )
    p.add_argument("--instances", type=any_int, default=1, help="number of vehicles (default 1)")
    p.add_argument("--home", type=_home, required=True, help="LAT,LON[,ALT_AMSL_M] of vehicle 0")
    p.add_argument(
        "--spacing-m", type=finite_float, default=0.0, help="place vehicle i this far east of home"
    )
    p.add_argument(
        "--speedup",
        type=number(lo=0, hi=1000, lo_open=True, what="a speedup"),
        default=1.0,
        help="simulated seconds per wall second",
    )
    p.add_argument(
        "--loss", type=finite_float, default=0.0, metavar="PCT", help="packet loss %% (both ways)"
    )
    p.add_argument(
        "--latency-ms",
        type=finite_float,
        default=0.0,
        metavar="MS",
        help="one-way latency (sim ms)",
    )
    p.add_argument(
        "--udp-out",
        type=_hostport,
        default=None,
        metavar="HOST:PORT",
        help="also stream every vehicle to this UDP address (and take input back)",
    )
    p.add_argument(
        "--base-port", type=any_int, default=5760, help="TCP port of vehicle 0 (0: any free ports)"
    )
    p.add_argument("--sysid-base", type=any_int, default=1, help="system id of vehicle 0")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (0.0.0.0 for all)")
    p.add_argument(
        "--control-port",
        type=any_int,
        default=None,
        metavar="P",
        help="serve the line-JSON fault/state control channel on this TCP port",
    )
    p.add_argument(
        "--ekf-settle-s",
        type=finite_float,
        default=30.0,
        help="simulated seconds until arming is allowed (real ArduCopter: ~30)",
    )
    p.add_argument(
        "--stream-hz",
        type=finite_float,
        default=0.0,
        help="default MAV1_* stream rates (0 as on ArduCopter 4.8: ask for streams)",
    )
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="schedule a fault, e.g. kill:0@240 or link:1@300+60 (repeatable)",
    )
    p.add_argument(
        "--sign",
        type=Path,
        default=None,
        metavar="KEYFILE",
        help="MAVLink 2 signing with this fleet key file (64 hex chars or 'passphrase:TEXT'): "
        "sign every frame, drop unsigned or wrongly signed input",
    )
    p.add_argument(
        "--duration-s", type=finite_float, default=None, help="exit after this much wall time"
    )
    p.set_defaults(func=run_vehicle)

    f = subparsers.add_parser(
        "fault",
        help="inject a fault into a running `sitl vehicle` via its control port",
        description="Inject a fault now (or query state) through a running "
        "`aeroresq sitl vehicle --control-port P`.",
    )
    f.add_argument("--control", type=_hostport, required=True, metavar="HOST:PORT")
    f.add_argument(
        "--vehicle", type=any_int, required=True, metavar="I", help="vehicle index (0-based)"
    )
    f.add_argument(
        "--kind", default=None, help="kill, battery, gps, link, loss, latency (omit with --state)"
    )
    f.add_argument("--pct", type=finite_float, default=None, help="loss percent (kind loss)")
    f.add_argument("--ms", type=finite_float, default=None, help="latency ms (kind latency)")
    f.add_argument(
        "--remaining-pct",
        type=finite_float,
        default=None,
        help="charge left after a battery failure",
    )
    f.add_argument(
        "--duration-s",
        type=finite_float,
        default=None,
        help="clear the fault after this long (sim s)",
    )
    f.add_argument("--clear", action="store_true", help="end the fault KIND instead of starting it")
    f.add_argument("--state", action="store_true", help="print the vehicle's state as JSON")
    f.set_defaults(func=run_fault)


def run_vehicle(args: argparse.Namespace) -> int:
    # deferred: loads pymavlink, shapely only when needed
    from missions.mavlink import load_fleet_key

    # deferred: loads pymavlink, shapely only when needed
    from sitl.vehicle import SitlError, SitlFleet

    lat, lon, alt = args.home
    try:
        if not (args.speedup > 0 and args.speedup <= 1000):
            raise InputError(f"--speedup must be in (0, 1000], got {args.speedup}")
        if args.instances < 1:
            raise InputError(f"--instances must be at least 1, got {args.instances}")
        key = load_fleet_key(args.sign) if args.sign is not None else None
        specs = [FaultSpec.parse(s) for s in args.fault]
        fleet = SitlFleet(
            instances=args.instances,
            home=(lat, lon),
            speedup=args.speedup,
            base_port=args.base_port,
            loss_pct=args.loss,
            latency_ms=args.latency_ms,
            udp_out=args.udp_out,
            control_port=args.control_port,
            sysid_base=args.sysid_base,
            host=args.host,
            spacing_m=args.spacing_m,
            home_alt_m=100.0 if alt is None else alt,
            ekf_settle_s=args.ekf_settle_s,
            stream_hz=args.stream_hz,
            signing_key=key,
        )
        fleet.start()
        for s in specs:
            fleet.schedule(s)
    except (SitlError, FaultError, InputError) as exc:
        print(f"aeroresq sitl vehicle: {exc}", file=sys.stderr)
        return 2
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    for sv in fleet.vehicles:
        print(f"vehicle {sv.index}: sysid {sv.sysid} {sv.url}", file=sys.stderr)
    if fleet.udp_out is not None:
        print(f"udp out: {fleet.udp_out[0]}:{fleet.udp_out[1]}", file=sys.stderr)
    if fleet.control_port is not None:
        print(f"control: {fleet.host}:{fleet.control_port}", file=sys.stderr)
    sys.stderr.flush()
    end = None if args.duration_s is None else time.monotonic() + args.duration_s
    try:
        while not done.is_set():
            if end is not None and time.monotonic() >= end:
                break
            if fleet.error is not None:
                print(f"aeroresq sitl vehicle: loop failed: {fleet.error!r}", file=sys.stderr)
                return 1
            done.wait(0.2)
    finally:
        fleet.stop()
    return 0


def run_fault(args: argparse.Namespace) -> int:
    # deferred: loads pymavlink, shapely only when needed
    from sitl.vehicle import SitlError, control_call

    if args.state:
        req: dict[str, Any] = {"op": "state", "vehicle": args.vehicle}
    elif args.kind is None:
        print("aeroresq sitl fault: give --kind KIND or --state", file=sys.stderr)
        return 2
    elif args.clear:
        req = {"op": "clear", "vehicle": args.vehicle, "kind": args.kind}
    else:
        req = {"op": "inject", "vehicle": args.vehicle, "kind": args.kind}
        for k in ("pct", "ms", "remaining_pct", "duration_s"):
            v = getattr(args, k)
            if v is not None:
                req[k] = v
    try:
        reply = control_call(args.control, req)
    except (OSError, SitlError) as exc:
        print(
            f"aeroresq sitl fault: cannot reach {args.control[0]}:{args.control[1]}: {exc}",
            file=sys.stderr,
        )
        return 1
    if not reply.get("ok"):
        print(f"aeroresq sitl fault: {reply.get('error')}", file=sys.stderr)
        return 2
    if args.state:
        print(json.dumps(reply["state"], indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m sitl.vehicle_cli vehicle|fault ...``: the same commands without the whole CLI's imports."""
    parser = argparse.ArgumentParser(prog="python -m sitl.vehicle_cli")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    rc: int = args.func(args)
    return rc


if __name__ == "__main__":
    sys.exit(main())
