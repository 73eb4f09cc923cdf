"""``aeroresq gs certs init``: the fleet CA and a certificate per drone (mTLS)."""

from __future__ import annotations

import argparse
from typing import Any

from missions.cliutil import add_group, number


def _init(args: argparse.Namespace) -> int:
    # deferred: loads cryptography only when needed
    from groundstation.certs import check_members, init_fleet

    names = [n.strip() for n in args.drones.split(",") if n.strip()]
    if args.base_station and args.base_station not in names:
        names.append(f"bs:{args.base_station}")
    files = init_fleet(args.out, names, days=args.days)
    shown = ", ".join(f"{n} ({r})" for r, n in check_members(names))
    print(f"fleet CA and {len(names)} certificate(s) in {args.out}: {shown}")
    print(
        f"{len(files)} files; keep {args.out}/ca.key offline once every drone has its certificate"
    )
    return 0


def register(subparsers: Any) -> None:
    sub = add_group(subparsers, "certs", "fleet certificates for mutual TLS")
    p = sub.add_parser(
        "init",
        help="create a fleet CA and per-drone certificates",
        description="Create a fleet CA and a certificate + key for every drone.",
    )
    p.add_argument(
        "--out", required=True, help="folder to write ca.pem and NAME.pem / NAME.key into"
    )
    p.add_argument(
        "--drones",
        required=True,
        help="comma-separated drone names, e.g. cd0,cd1,sd0,sd1; the role (cd/sd) is the "
        "name's prefix or given as ROLE:NAME (cd:alpha); it is written into the certificate",
    )
    p.add_argument(
        "--base-station", default="bs", help="name of the base station's certificate ('' for none)"
    )
    p.add_argument(
        "--days",
        type=number(lo=1, hi=3650, integer=True, what="a validity in days"),
        default=365,
        help="validity in days",
    )
    p.set_defaults(func=_init)
