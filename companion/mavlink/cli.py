"""``aeroresq companion link --to URL``: probe a vehicle the way the companion sees it."""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path
from typing import Any

from companion.mavlink.link import connect_companion
from missions.cliutil import finite_float
from missions.errors import AeroResQError
from missions.mavlink import SigningPolicy, load_fleet_key


async def _probe(url: str, signing: SigningPolicy | None, settle_s: float) -> dict[str, Any]:
    v = await connect_companion(url, signing=signing)
    try:
        await v.link.sleep(settle_s)
        snap = v.state.snapshot()
        snap.update(
            {
                "url": url,
                "mission_int": v.state.supports_mission_int,
                "flight_sw_version": hex(v.state.flight_sw_version),
                "rx_messages": v.link.rx_messages,
                "rx_bad": v.link.rx_bad,
                "message_types": len(v.state.messages),
            }
        )
        return snap
    finally:
        await v.close()


def cmd_link(args: argparse.Namespace) -> int:
    try:
        signing = SigningPolicy(load_fleet_key(args.key)) if args.key else None
        snap = asyncio.run(_probe(args.to, signing, args.settle_s))
    except AeroResQError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(snap, indent=2))
    else:
        for k, v in snap.items():
            print(f"{k:>18}: {v}")
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "link", help="connect to a vehicle as its companion and print what it reports"
    )
    p.add_argument(
        "--to", required=True, metavar="URL", help="tcp:HOST:PORT, udpin:..., serial:DEV:BAUD"
    )
    p.add_argument("--key", type=Path, default=None, help="fleet signing key file")
    p.add_argument(
        "--settle-s", type=finite_float, default=2.0, help="listen this long before printing"
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_link)
