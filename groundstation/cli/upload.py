"""``aeroresq gs upload / fly / watch``: put plans on the fleet, fly them, watch them."""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

from groundstation.upload.uploader import (
    fly_fleet,
    jobs_from_manifest,
    jobs_from_urls,
    report_json,
    upload_fleet,
    urls_from_manifest,
    watch_fleet,
)
from missions.cliutil import finite_float
from missions.errors import AeroResQError
from missions.mavlink import SigningPolicy, load_fleet_key


def _signing(args: argparse.Namespace) -> SigningPolicy | None:
    return SigningPolicy(load_fleet_key(args.key)) if args.key else None


def _add_link_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--to",
        action="append",
        default=[],
        metavar="URL",
        help="vehicle URL (tcp:HOST:PORT, udpin:HOST:PORT, udpout:..., serial:DEV:BAUD); "
        "once per drone",
    )
    p.add_argument(
        "--manifest",
        type=Path,
        default=None,
        help='fleet manifest JSON: {"vehicles": [{"name", "url", "plan"}, ...]}',
    )
    p.add_argument(
        "--key",
        type=Path,
        default=None,
        help="fleet signing key file (64 hex chars or 'passphrase:TEXT'): sign with MAVLink 2",
    )
    p.add_argument("--json", action="store_true", help="print a JSON report instead of text")


def _targets(args: argparse.Namespace) -> list[tuple[str, str]]:
    if args.manifest is not None:
        return urls_from_manifest(args.manifest)
    if not args.to:
        raise AeroResQError("give at least one --to URL, or --manifest FLEET.json")
    return [(f"vehicle-{i}", u) for i, u in enumerate(args.to)]


def _bars() -> tuple[Any, list[Any]]:
    bars: list[Any] = []

    def factory(label: str, total: int) -> Any:
        bar = tqdm(
            total=total,
            desc=label,
            position=len(bars),
            unit="item",
            file=sys.stderr,
            leave=True,
            dynamic_ncols=True,
        )
        bars.append(bar)
        return bar.update

    return factory, bars


def cmd_upload(args: argparse.Namespace) -> int:
    if args.manifest is not None:
        jobs = jobs_from_manifest(args.manifest)
    else:
        if args.plan is None:
            raise AeroResQError("give the plan FILE or DIR (the output of `aeroresq gs plan`)")
        if not args.to:
            raise AeroResQError("give one --to URL per drone, or --manifest FLEET.json")
        jobs = jobs_from_urls(args.plan, args.to)
    factory, bars = _bars()
    reports = asyncio.run(
        upload_fleet(jobs, signing=_signing(args), verify=not args.no_verify, progress=factory)
    )
    for b in bars:
        b.close()
    if args.json:
        print(report_json(reports))
    else:
        for r in reports:
            if r.ok:
                print(
                    f"{r.name} {r.url} [{r.autopilot}]: mission {r.mission_items}, fence {r.fence_items}, "
                    f"rally {r.rally_items} items {'verified' if r.verified else 'sent'} "
                    f"in {r.seconds:.2f} s ({r.retries} resends)"
                )
            else:
                print(f"{r.name} {r.url}: FAILED: {r.error}")
    return 0 if all(r.ok for r in reports) else 1


def cmd_fly(args: argparse.Namespace) -> int:
    def event(name: str, msg: str) -> None:
        print(f"{name}: {msg}", file=sys.stderr)

    reports = asyncio.run(
        fly_fleet(
            _targets(args), alt_m=args.alt_m, signing=_signing(args), wait=args.wait, on_event=event
        )
    )
    if args.json:
        print(report_json(reports))
    else:
        for r in reports:
            state = "mission started" if r.ok else f"FAILED: {r.error}"
            reached = r.detail.get("reached") or []
            extra = (
                f", reached {len(reached)} items, last seq {reached[-1] if reached else None} "
                f"of {r.mission_items - 1}"
                if r.ok and args.wait
                else ""
            )
            print(f"{r.name} {r.url}: {state}{extra}")
    return 0 if all(r.ok for r in reports) else 1


_COLS = [
    ("name", 12),
    ("link", 5),
    ("mode", 9),
    ("armed", 6),
    ("lat_deg", 11),
    ("lon_deg", 12),
    ("rel_alt_m", 8),
    ("ground_speed_mps", 7),
    ("battery_pct", 5),
    ("mission_seq", 4),
    ("last_text", 30),
]


def _table(rows: list[dict[str, Any]]) -> str:
    def cell(v: Any, w: int) -> str:
        if isinstance(v, float):
            v = f"{v:.6f}" if abs(v) > 1 and w >= 11 else f"{v:.1f}"
        s = "" if v is None else str(v)
        return s[:w].ljust(w)

    head = " ".join(c[:w].ljust(w) for c, w in _COLS)
    lines = [head, "-" * len(head)]
    lines += [" ".join(cell(r.get(c), w) for c, w in _COLS) for r in rows]
    return "\n".join(lines)


def cmd_watch(args: argparse.Namespace) -> int:
    tty = sys.stdout.isatty() and not args.json and not args.once

    def render(rows: list[dict[str, Any]]) -> None:
        if args.json:
            print(json.dumps(rows), flush=True)
            return
        if tty:
            sys.stdout.write("\x1b[H\x1b[2J")
        print(_table(rows), flush=True)

    rows = asyncio.run(
        watch_fleet(
            _targets(args),
            render=render,
            once=args.once,
            interval_s=args.interval_s,
            duration_s=args.duration_s,
            signing=_signing(args),
        )
    )
    return 0 if all(r.get("link") == "ok" for r in rows) else 1


def _run(fn: Any) -> Any:
    def wrapped(args: argparse.Namespace) -> int:
        try:
            return int(fn(args))
        except AeroResQError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            return 130

    return wrapped


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "upload",
        help="upload a plan's missions, fences and rally points",
        description="Upload the missions, fences and rally points of a plan "
        "(one .plan per drone) to the fleet in parallel, then read "
        "each back to verify.",
    )
    p.add_argument(
        "plan",
        nargs="?",
        type=Path,
        default=None,
        help="a .plan/.waypoints file or the directory `aeroresq gs plan` wrote",
    )
    _add_link_args(p)
    p.add_argument("--no-verify", action="store_true", help="skip the read-back")
    p.set_defaults(func=_run(cmd_upload))

    f = subparsers.add_parser("fly", help="arm, take off and start the uploaded missions")
    _add_link_args(f)
    f.add_argument(
        "--alt-m",
        type=finite_float,
        default=None,
        help="takeoff altitude (default: the mission's NAV_TAKEOFF altitude, else 30 m)",
    )
    f.add_argument("--wait", action="store_true", help="wait until every drone has landed")
    f.set_defaults(func=_run(cmd_fly))

    w = subparsers.add_parser("watch", help="live fleet telemetry (a refreshing table)")
    _add_link_args(w)
    w.add_argument("--once", action="store_true", help="print one snapshot and exit")
    w.add_argument("--interval-s", type=finite_float, default=1.0, help="refresh period")
    w.add_argument("--duration-s", type=finite_float, default=None, help="stop after this long")
    w.set_defaults(func=_run(cmd_watch))
