"""``aeroresq companion run | doctor | install-service --config drone.toml``."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from companion.deploy.config import load_config
from companion.deploy.doctor import print_report, run_checks
from companion.deploy.hosting import hosted_together
from companion.deploy.sdnotify import Watchdog
from missions.cliutil import positive_float
from missions.errors import AeroResQError


def _setup_logging(log_dir: str | None, name: str) -> None:
    # stderr goes to journald under systemd; the log folder keeps a copy on the drone.
    handlers: list[logging.Handler] = [logging.StreamHandler(sys.stderr)]
    if log_dir:
        Path(log_dir).mkdir(parents=True, exist_ok=True)
        handlers.append(logging.FileHandler(Path(log_dir) / f"{name}.log"))
    logging.basicConfig(
        level=logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        handlers=handlers,
    )


def cmd_run(args: argparse.Namespace) -> int:
    # deferred: loads cryptography, grpc only when needed
    from companion.deploy.joining import cd_registration, sd_registrations

    try:
        configs = [load_config(p) for p in args.config]
        roles = {c.role for c in configs}
        if roles == {"cd"} and len(configs) > 1:
            print("error: one coordinator per process: give one --config for a CD", file=sys.stderr)
            return 2
        _setup_logging(configs[0].log_dir, "+".join(c.id for c in configs))
        watchdog = Watchdog()
        proc: Any
        if roles == {"cd"}:
            # deferred: loads cryptography, grpc, scipy, ... only when needed
            from companion.cd.runtime import CoordinatorProcess

            proc = CoordinatorProcess(configs[0].to_cd_config())
            reg = cd_registration(configs[0], proc)
            registrations = [] if reg is None else [reg]
        else:
            # deferred: loads PIL, cryptography, grpc, ... only when needed
            from companion.sd.runtime import ServiceDroneProcess

            proc = ServiceDroneProcess(hosted_together(configs))
            registrations = sd_registrations(configs, proc)
        proc.on_tick = watchdog.tick
        for r in registrations:  # the base station's registry: address, health, peers
            r.start()
        try:
            return int(proc.run())
        finally:
            for r in registrations:
                r.stop()
            watchdog.stopping()
    except AeroResQError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def cmd_check(args: argparse.Namespace) -> int:
    """Validate only: print the drone each file describes, or every bad field."""
    rc = 0
    for p in args.config:
        try:
            c = load_config(p)
            print(f"{p}: ok: {c.role} {c.id} on {c.mavlink.url if c.mavlink else 'no autopilot'}")
        except AeroResQError as exc:
            print(f"error: {exc}", file=sys.stderr)
            rc = 2
    return rc


def cmd_doctor(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config)
    except AeroResQError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    checks = run_checks(cfg, timeout_s=args.timeout_s, skip=set(args.skip or ()))
    print_report(checks, json_out=args.json)
    return 0 if all(c.ok for c in checks) else 1


def cmd_install_service(args: argparse.Namespace) -> int:
    # deferred: loads pymavlink, shapely only when needed
    from companion.deploy.service import install_unit

    try:
        cfgs = [load_config(p) for p in args.config]
        path = install_unit(
            cfgs,
            out_dir=Path(args.out),
            exec_prefix=args.exec,
            user=args.user,
            watchdog_s=args.watchdog_s,
        )
    except AeroResQError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    print(
        f"enable it with: sudo systemctl daemon-reload && sudo systemctl enable --now {path.name}"
    )
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "run",
        help="start a drone from its config file(s)",
        description="Start an SD or CD from a drone TOML file. Several SD files: one process hosts them all.",
    )
    p.add_argument(
        "--config", action="append", required=True, help="drone TOML (repeat for several SDs)"
    )
    p.set_defaults(func=cmd_run)
    c = subparsers.add_parser("check-config", help="validate drone config files")
    c.add_argument("--config", action="append", required=True)
    c.set_defaults(func=cmd_check)
    d = subparsers.add_parser(
        "doctor",
        help="health checks of a drone: autopilot, GPS, camera, model, stores, certs, peers, disk",
    )
    d.add_argument("--config", required=True)
    d.add_argument(
        "--timeout-s", type=positive_float, default=10.0, help="per-check wait (autopilot, camera)"
    )
    d.add_argument(
        "--skip", action="append", help="a check to leave out (autopilot, gps, camera, model, ...)"
    )
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=cmd_doctor)
    s = subparsers.add_parser(
        "install-service", help="write a systemd unit that runs and restarts the drone"
    )
    s.add_argument("--config", action="append", required=True)
    s.add_argument("--out", default="/etc/systemd/system", help="unit folder")
    s.add_argument(
        "--exec", default=None, help="the aeroresq executable (default: this interpreter's)"
    )
    s.add_argument("--user", default=None, help="run as this user (default: root)")
    s.add_argument("--watchdog-s", type=positive_float, default=30.0, help="WatchdogSec")
    s.set_defaults(func=cmd_install_service)
