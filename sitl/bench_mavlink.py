"""``aeroresq bench mavlink``: mission upload time and telemetry throughput against our SITL.

The SITL (``sitl.vehicle.SitlFleet``) runs in its own process, as a real
autopilot would, so its simulation loop does not share our interpreter lock
and the figures are the link's, not the GIL's.

1. Upload a 1,000-item mission over loopback TCP, clean and with packet loss
   (both directions, the SITL's loss model); read it back; ``--repeat`` runs.
   Target: ≤ 2 s clean.
2. Telemetry: 50 vehicles streaming at 10 Hz, all 50 links on one asyncio
   loop in this process. ``--streams tracked`` (default) asks each vehicle
   for the five messages the state tracker uses (position, system status,
   GPS, battery, mission current) by SET_MESSAGE_INTERVAL; ``--streams all``
   also asks for every stream group, as MAVProxy does (about 17 message
   types per vehicle, which a loaded 2-core machine cannot simulate for 50
   vehicles in one SITL process). Reported: messages/s
   handled, position rate per vehicle against the requested rate, and the
   lag growth between the vehicle's ``time_boot_ms`` and our receive time
   (a backlog shows as lag that grows over the run). Target: no backlog.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import multiprocessing as mp
import os
import resource
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from missions.cliutil import any_int, finite_float
from missions.items import MissionItem
from missions.mavlink import LinkConfig, Vehicle
from missions.plan_items import home_item
from sitl.vehicle import SitlFleet

HOME = (39.7596, -121.6219)


def _serve_fleet(kwargs: dict[str, Any], conn: Any) -> None:
    """Child process: run a SitlFleet, send its URLs, wait for "stop"."""
    with SitlFleet(**kwargs) as fleet:
        conn.send([v.url for v in fleet.vehicles])
        conn.recv()


class FleetProcess:
    """A SitlFleet in a child process (``with FleetProcess(instances=...) as urls``)."""

    def __init__(self, **kwargs: Any) -> None:
        self.kwargs = {"base_port": 0, "home": HOME, **kwargs}
        ctx = mp.get_context("spawn")
        self._parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve_fleet, args=(self.kwargs, child), daemon=True)

    def __enter__(self) -> list[str]:
        self._proc.start()
        if not self._parent.poll(60):
            self._proc.kill()
            raise RuntimeError("the SITL process did not start within 60 s")
        urls: list[str] = self._parent.recv()
        return urls

    def __exit__(self, *exc: object) -> None:
        with contextlib.suppress(BrokenPipeError, OSError):
            self._parent.send("stop")
        self._proc.join(10)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(5)


def mission(n: int) -> list[MissionItem]:
    """Home and ``n - 1`` waypoints on a lawn-mower grid near Paradise, CA."""
    items = [home_item(lat_deg=HOME[0], lon_deg=HOME[1], alt_m=100.0)]
    for i in range(1, n):
        row, col = divmod(i, 40)
        items.append(
            MissionItem.waypoint(
                seq=i,
                lat_deg=HOME[0] + row * 2e-4,
                lon_deg=HOME[1] + (col if row % 2 == 0 else 39 - col) * 2e-4,
                alt_m=30.0,
            )
        )
    return items


async def _upload_runs(url: str, items: Sequence[MissionItem], repeat: int) -> list[dict[str, Any]]:
    v = await Vehicle.connect(url, config=LinkConfig(link_timeout_s=30.0, stream_rate_hz=0))
    runs = []
    try:
        for _ in range(repeat):
            curve: list[tuple[float, int]] = []
            t0 = time.perf_counter()

            def on_progress(
                d: int, _n: int, curve: list[tuple[float, int]] = curve, t0: float = t0
            ) -> None:
                curve.append((time.perf_counter() - t0, d))

            await v.upload_mission(items, progress=on_progress)
            t_up = time.perf_counter() - t0
            up_resends = v.missions.retries
            t1 = time.perf_counter()
            got = await v.missions.download()
            t_down = time.perf_counter() - t1
            runs.append(
                {
                    "upload_s": t_up,
                    "upload_resends": up_resends,
                    "download_s": t_down,
                    "download_resends": v.missions.retries,
                    "items_read_back": len(got),
                    "curve": curve,
                }
            )
    finally:
        await v.close()
    return runs


def bench_upload(*, items: int, loss_pct: float, repeat: int) -> dict[str, Any]:
    m = mission(items)
    with FleetProcess(instances=1, speedup=1.0, loss_pct=loss_pct, seed=7) as urls:
        runs = asyncio.run(_upload_runs(urls[0], m, repeat))
    ups = [r["upload_s"] for r in runs]
    return {
        "items": items,
        "loss_pct": loss_pct,
        "runs": runs,
        "upload_s_median": statistics.median(ups),
        "upload_s_max": max(ups),
        "download_s_median": statistics.median(r["download_s"] for r in runs),
        "all_read_back": all(r["items_read_back"] == items for r in runs),
    }


async def _telemetry(
    urls: Sequence[str], rate_hz: float, duration_s: float, all_streams: bool
) -> dict[str, Any]:
    cfg = LinkConfig(stream_rate_hz=rate_hz, link_timeout_s=10.0, all_streams=all_streams)
    vehicles = await asyncio.gather(*(Vehicle.connect(u, config=cfg) for u in urls))
    lags: list[list[tuple[float, float]]] = [[] for _ in vehicles]

    async def follow(i: int, v: Vehicle) -> None:
        with v.link.subscribe({"GLOBAL_POSITION_INT"}) as sub:
            while True:
                m = await sub.next()
                lags[i].append((time.perf_counter(), m.time_boot_ms / 1000.0))

    await asyncio.sleep(2.0)  # let the stream requests take effect
    rx0 = [v.link.rx_messages for v in vehicles]
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.perf_counter()
    tasks = [asyncio.create_task(follow(i, v)) for i, v in enumerate(vehicles)]
    await asyncio.sleep(duration_s)
    t1 = time.perf_counter()
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    rx1 = [v.link.rx_messages for v in vehicles]
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    lost = sum(1 for v in vehicles if v.link.lost is not None)
    for v in vehicles:
        await v.close()
    wall = t1 - t0
    msgs = sum(b - a for a, b in zip(rx0, rx1, strict=True))
    pos_hz = [len(lag) / wall for lag in lags]
    growth_ms = []
    for lag in lags:
        if len(lag) < 10:
            continue
        # Lag = receive time - send time (vehicle boot clock), up to a constant offset.
        d = [t_rx - t_tx for t_rx, t_tx in lag]
        k = max(1, len(d) // 5)
        growth_ms.append((statistics.median(d[-k:]) - statistics.median(d[:k])) * 1000.0)
    cpu_s = (cpu1.ru_utime + cpu1.ru_stime) - (cpu0.ru_utime + cpu0.ru_stime)
    return {
        "vehicles": len(urls),
        "rate_hz": rate_hz,
        "duration_s": round(wall, 2),
        "streams": "all" if all_streams else "tracked",
        "messages_per_s": round(msgs / wall, 1),
        "messages_per_s_per_vehicle": round(msgs / wall / len(urls), 1),
        "position_hz_mean": round(statistics.mean(pos_hz), 2),
        "position_hz_min": round(min(pos_hz), 2),
        "lag_growth_ms_median": round(statistics.median(growth_ms), 2) if growth_ms else None,
        "lag_growth_ms_max": round(max(growth_ms), 2) if growth_ms else None,
        "links_lost": lost,
        "cpu_pct_of_one_core": round(100.0 * cpu_s / wall, 1),
        "cpu_us_per_message": round(1e6 * cpu_s / msgs, 1) if msgs else None,
        "load_avg_1min": round(os.getloadavg()[0], 2),
        "cpu_count": os.cpu_count(),
    }


def bench_telemetry(
    *, vehicles: int, rate_hz: float, duration_s: float, all_streams: bool = True
) -> dict[str, Any]:
    with FleetProcess(instances=vehicles, speedup=1.0, spacing_m=20.0) as urls:
        return asyncio.run(_telemetry(urls, rate_hz, duration_s, all_streams))


def _plot(path: Path, results: Sequence[dict[str, Any]]) -> None:
    # deferred: loads PIL, matplotlib only when needed
    import matplotlib

    matplotlib.use("Agg")
    # deferred: loads PIL, matplotlib only when needed
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for r in results:
        for k, run in enumerate(r["runs"]):
            if not run["curve"]:
                continue
            ts, ds = zip(*run["curve"], strict=True)
            ax.plot(
                ts,
                ds,
                color="C0" if r["loss_pct"] == 0 else "C3",
                alpha=0.8,
                label=f"{r['loss_pct']:.0f} % loss" if k == 0 else None,
            )
    ax.set_xlabel("time since MISSION_COUNT (s)")
    ax.set_ylabel("items acknowledged by the vehicle")
    ax.set_title(f"{results[0]['items']}-item mission upload to the SITL over loopback TCP")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def cmd_bench(args: argparse.Namespace) -> int:
    results = []
    for loss in (0.0, args.loss_pct):
        print(
            f"upload: {args.items} items, {loss:.0f} % loss, {args.repeat} runs ...",
            file=sys.stderr,
        )
        results.append(bench_upload(items=args.items, loss_pct=loss, repeat=args.repeat))
    print(
        f"telemetry: {args.vehicles} vehicles at {args.rate_hz:g} Hz for {args.duration_s:g} s ...",
        file=sys.stderr,
    )
    tele = bench_telemetry(
        vehicles=args.vehicles,
        rate_hz=args.rate_hz,
        duration_s=args.duration_s,
        all_streams=args.streams == "all",
    )
    if args.plot:
        _plot(args.plot, results)
    if args.json:
        out = {
            "upload": [
                {k: v for k, v in r.items() if k != "runs"}
                | {"runs": [{k: v for k, v in run.items() if k != "curve"} for run in r["runs"]]}
                for r in results
            ],
            "telemetry": tele,
        }
        print(json.dumps(out, indent=2))
        return 0
    print("mission upload (SITL in its own process, loopback TCP)")
    print(
        f"{'items':>6} {'loss %':>6} {'upload p50 s':>12} {'max s':>7} {'resends':>8} "
        f"{'download p50 s':>14} {'read back':>9}"
    )
    for r in results:
        resends = statistics.median(run["upload_resends"] for run in r["runs"])
        print(
            f"{r['items']:>6} {r['loss_pct']:>6.0f} {r['upload_s_median']:>12.3f} {r['upload_s_max']:>7.3f} "
            f"{resends:>8.0f} {r['download_s_median']:>14.3f} {'all' if r['all_read_back'] else 'NO':>9}"
        )
    clean = results[0]["upload_s_median"]
    print(
        f"target: {args.items} items in <= 2 s on a clean link: {'met' if clean <= 2.0 else 'MISSED'} "
        f"({clean:.3f} s)"
    )
    t = tele
    print(
        f"\ntelemetry: {t['vehicles']} vehicles x {t['rate_hz']:g} Hz requested ({t['streams']} streams), "
        "one asyncio loop"
    )
    print(
        f"  messages handled      {t['messages_per_s']:>9.1f} /s  ({t['messages_per_s_per_vehicle']} per vehicle)"
    )
    print(
        f"  position rate         {t['position_hz_mean']:>9.2f} Hz mean, {t['position_hz_min']} Hz min"
    )
    print(
        f"  lag growth over run   {t['lag_growth_ms_median']} ms median, {t['lag_growth_ms_max']} ms max"
    )
    print(
        f"  CPU                   {t['cpu_pct_of_one_core']:>9.1f} % of one core, "
        f"{t['cpu_us_per_message']} µs per message; links lost: {t['links_lost']}"
    )
    if t["cpu_us_per_message"]:
        print(
            f"  capacity (one core)   {1e6 / t['cpu_us_per_message']:>9.0f} messages/s at that cost"
        )
    print(
        f"  machine               load average {t['load_avg_1min']} on {t['cpu_count']} cores "
        "(a load above the core count starves the loop: read the rates with that in mind)"
    )
    backlog = (t["lag_growth_ms_max"] or 0.0) > 100.0 or t["position_hz_min"] < 0.8 * t["rate_hz"]
    print(
        f"target: no backlog at {t['vehicles']} x {t['rate_hz']:g} Hz: {'MISSED' if backlog else 'met'}"
    )
    if args.plot:
        print(f"plot: {args.plot}")
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "mavlink", help="mission upload time and telemetry throughput vs our SITL"
    )
    p.add_argument("--items", type=any_int, default=1000, help="mission size")
    p.add_argument(
        "--loss-pct", type=finite_float, default=20.0, help="packet loss of the lossy run"
    )
    p.add_argument("--repeat", type=any_int, default=3, help="uploads per link condition")
    p.add_argument("--vehicles", type=any_int, default=50)
    p.add_argument(
        "--rate-hz", type=finite_float, default=10.0, help="telemetry rate requested per vehicle"
    )
    p.add_argument(
        "--duration-s", type=finite_float, default=10.0, help="telemetry measurement window"
    )
    p.add_argument(
        "--streams",
        choices=("all", "tracked"),
        default="tracked",
        help="all stream groups (as MAVProxy asks) or only the messages the link tracks",
    )
    p.add_argument("--plot", type=Path, default=None, help="write upload progress curves (PNG)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench)
