"""``aeroresq bench arducopter``: how many real ArduCopter SITL processes this host carries.

For each instance count K and speedup S it starts K instances (:class:`ArduCopterFleet`), one
companion-like link each (2 Hz streams, as many links as instances, on one asyncio loop here),
and measures two windows of ``--window-s`` wall seconds:

- **idle**: booted, disarmed on the ground;
- **flying**: armed, taken off and in AUTO on a looping 4-waypoint square at 5 m/s.

Per instance it reads CPU time from ``/proc/PID/stat`` (% of one core) and the simulated time it
achieved (``time_boot_ms`` of its ATTITUDE messages over the window), so ``speed`` is the
speedup really reached: a process that cannot keep up with ``--speedup`` S falls below S.
"keeps" is true when every instance reached at least 95 % of S. The load average is printed
with the figures: on a shared host they say what this host carried at that load.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

from missions.cliutil import number
from missions.geodesy import destination_deg
from missions.items import (
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MissionItem,
    deg_to_e7,
)
from missions.mavlink import LinkConfig, Vehicle
from missions.mavlink.envelope import DO_JUMP
from missions.plan_items import home_item, speed_item, takeoff_item
from sitl.arducopter.launcher import ArduCopterError, ArduCopterFleet, find_binary

HOME = (39.7596, -121.6219)
KEEP_FRACTION = 0.95


@dataclass(frozen=True)
class Row:
    """One window of one (instances, speedup) run."""

    instances: int
    speedup: float
    phase: str
    cpu_pct_mean: float  # % of one core, per instance
    cpu_pct_max: float
    speed_mean: float  # simulated s per wall s achieved
    speed_min: float
    keeps: bool
    load_avg_1m: float


def loop_mission(home: tuple[float, float], *, side_m: float = 150.0) -> list[MissionItem]:
    """Home, takeoff 20 m, 5 m/s, a square, and a DO_JUMP back to its first corner forever."""
    corners = [home]
    for b in (0, 90, 180):
        corners.append(destination_deg(*corners[-1], bearing_deg=b, distance_m=side_m))
    items = [
        home_item(lat_deg=home[0], lon_deg=home[1]),
        takeoff_item(seq=1, lat_deg=home[0], lon_deg=home[1], alt_m=20.0),
        speed_item(seq=2, speed_mps=5.0),
    ]
    first = len(items)
    for p in [*corners[1:], home]:
        items.append(
            MissionItem(
                seq=len(items),
                command=MAV_CMD_NAV_WAYPOINT,
                frame=MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                x=deg_to_e7(p[0]),
                y=deg_to_e7(p[1]),
                z=20.0,
            )
        )
    items.append(MissionItem(seq=len(items), command=DO_JUMP, frame=2, param1=first, param2=-1))
    return items


class _SimClock:
    """The latest ``time_boot_ms`` a vehicle sent, and when (host monotonic)."""

    def __init__(self, v: Vehicle) -> None:
        self.v = v
        self.boot_ms = 0
        self.task = asyncio.ensure_future(self._run())

    async def _run(self) -> None:
        with self.v.link.subscribe({"ATTITUDE"}) as sub:
            while True:
                m = await sub.next(60.0)
                self.boot_ms = max(self.boot_ms, int(m.time_boot_ms))


async def _window(fleet: Any, clocks: list[_SimClock], window_s: float) -> tuple[list[float], ...]:
    c0, s0, t0 = fleet.cpu_seconds(), [c.boot_ms for c in clocks], time.monotonic()
    await asyncio.sleep(window_s)
    c1, s1, t1 = fleet.cpu_seconds(), [c.boot_ms for c in clocks], time.monotonic()
    dt = t1 - t0
    cpu = [100.0 * (b - a) / dt for a, b in zip(c0, c1, strict=True)]
    speed = [(b - a) / 1000.0 / dt for a, b in zip(s0, s1, strict=True)]
    return cpu, speed


def _row(k: int, s: float, phase: str, cpu: list[float], speed: list[float]) -> Row:
    return Row(
        instances=k,
        speedup=s,
        phase=phase,
        cpu_pct_mean=round(sum(cpu) / len(cpu), 1),
        cpu_pct_max=round(max(cpu), 1),
        speed_mean=round(sum(speed) / len(speed), 2),
        speed_min=round(min(speed), 2),
        keeps=min(speed) >= KEEP_FRACTION * s,
        load_avg_1m=round(os.getloadavg()[0], 2),
    )


async def _run_one(
    k: int, s: float, *, window_s: float, binary: str | None, fly: bool
) -> list[Row]:
    fleet = ArduCopterFleet(
        instances=k, home=HOME, speedup=s, binary=binary, first_instance=120, spacing_m=400.0
    ).start()
    vs: list[Vehicle] = []
    try:
        cfg = LinkConfig(
            connect_timeout_s=120.0, heartbeat_period_s=0.5 / s, stream_rate_hz=2.0,
            link_timeout_s=60.0,
        )  # fmt: skip
        vs = list(
            await asyncio.gather(*(Vehicle.connect(i.url, config=cfg) for i in fleet.instances))
        )
        clocks = [_SimClock(v) for v in vs]
        await asyncio.sleep(max(1.0, 3.0 / s))  # past the first streams
        rows = [_row(k, s, "idle", *await _window(fleet, clocks, window_s))]
        if fly:

            async def airborne(v: Vehicle, inst: Any) -> None:
                await v.upload_mission(loop_mission(inst.home))
                await v.takeoff(alt_m=20.0, arm_timeout_s=600.0, timeout_s=600.0)
                await v.start_mission()

            await asyncio.gather(
                *(airborne(v, i) for v, i in zip(vs, fleet.instances, strict=True))
            )
            rows.append(_row(k, s, "flying", *await _window(fleet, clocks, window_s)))
        for c in clocks:
            c.task.cancel()
        return rows
    finally:
        for v in vs:
            await v.close()
        fleet.stop()


def carried(rows: list[Row], *, cores: int) -> dict[str, Any]:
    """Per speedup: the most instances measured keeping it while flying, and how many the
    host's cores would carry (100 % per core, nothing else running) at the flying CPU cost."""
    out: dict[str, Any] = {}
    for s in sorted({r.speedup for r in rows}):
        fl = [r for r in rows if r.speedup == s and r.phase == "flying"] or [
            r for r in rows if r.speedup == s
        ]
        kept = [r.instances for r in fl if r.keeps]
        # CPU per simulated second per wall second: a starved instance (behind its
        # speedup) used less CPU because it simulated less, not because it needs less.
        per_x = max(r.cpu_pct_mean / r.speed_mean for r in fl if r.speed_mean > 0)
        out[f"{s:g}"] = {
            "most_measured_keeping_up": max(kept) if kept else 0,
            "cpu_pct_per_instance_at_1x": round(per_x, 2),
            "cores_estimate": int(100 * cores // (per_x * s)) if per_x > 0 else None,
        }
    return out


def _listed(one: Callable[[str], Any]) -> Callable[[str], list[Any]]:
    """``A,B,...``, each checked by ``one`` (a :func:`missions.cliutil.number`)."""
    return lambda text: [one(x) for x in text.split(",")]


def _bench(args: argparse.Namespace) -> int:
    try:
        find_binary(args.binary)
    except ArduCopterError as exc:
        print(f"aeroresq bench arducopter: {exc}", file=sys.stderr)
        return 2
    rows: list[Row] = []
    runs = [(k, s) for s in args.speedup for k in args.instances]
    print(f"load average before: {os.getloadavg()}", file=sys.stderr, flush=True)
    for n, (k, s) in enumerate(runs, 1):
        print(
            f"[{n}/{len(runs)}] {k} instance(s) at speedup {s:g} ...", file=sys.stderr, flush=True
        )
        try:
            got = asyncio.run(
                _run_one(k, s, window_s=args.window_s, binary=args.binary, fly=not args.idle_only)
            )
        except Exception as exc:  # one failed run is a row of its own, not the end
            print(f"  failed: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
            continue
        for r in got:
            rows.append(r)
            print(
                f"  {r.phase:6s} CPU {r.cpu_pct_mean:5.1f} % (max {r.cpu_pct_max:5.1f}) per instance, "
                f"speed {r.speed_mean:5.2f} (min {r.speed_min:5.2f}) of {s:g}: "
                f"{'keeps up' if r.keeps else 'FALLS BEHIND'}  load {r.load_avg_1m}",
                file=sys.stderr,
                flush=True,
            )
    print("| K | S | phase | CPU % / instance (max) | speed reached (min) | keeps up | load 1m |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r.instances} | {r.speedup:g} | {r.phase} | {r.cpu_pct_mean} ({r.cpu_pct_max}) | "
            f"{r.speed_mean} ({r.speed_min}) | {'yes' if r.keeps else 'no'} | {r.load_avg_1m} |"
        )
    summary = {
        "bench": "arducopter",
        "cores": os.cpu_count(),
        "window_s": args.window_s,
        "rows": [asdict(r) for r in rows],
        "carried": carried(rows, cores=os.cpu_count() or 1),
    }
    print(json.dumps(summary))
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "arducopter",
        help="real ArduCopter SITL: CPU per instance and speedup reached, idle and flying",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    p.add_argument(
        "--instances",
        type=_listed(number(lo=1, hi=64, integer=True, what="an instance count")),
        default=[1, 4, 8],
        help="K,K,... (default 1,4,8)",
    )
    p.add_argument(
        "--speedup",
        type=_listed(number(lo=0.1, hi=100, what="a speedup")),
        default=[1.0, 2.0, 5.0, 10.0],
        help="S,S,... (default 1,2,5,10)",
    )
    p.add_argument(
        "--window-s",
        type=number(lo=1, hi=300, what="a window in wall s"),
        default=8.0,
        help="wall seconds measured per phase (default 8)",
    )
    p.add_argument("--idle-only", action="store_true", help="skip the flying window")
    p.add_argument("--binary", default=None, help="the arducopter SITL binary")
    p.set_defaults(func=_bench)
