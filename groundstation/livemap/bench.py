"""``aeroresq bench livemap``: is the page smooth at 500 drones and 10,000 evacuees?

A synthetic picture around Paradise (``--drones`` drones flying, ``--evacuees`` people,
most of them ACTIVE with a route of ``--route-points`` points, owned by 8 CDs) is pushed
to a headless Chromium by the real server: every drone moves each tick and
``--moving`` of the evacuees walk, so every push message carries all drones and that
share of evacuees. In the page, ``requestAnimationFrame`` stamps every frame while the
pushes arrive; the bench prints the frame intervals (p50/p95/p99/max, frames per
second), the page's own draw time per frame, the update latency (the server's send time
of a push, ``t_wall_ms``, to the first animation frame after the page drew it: same host,
same clock) and the size of one push message. Pushes come every ``--period-s`` (1 Hz).
A frame interval of 16.7 ms is 60 fps; above 50 ms a user sees stutter.
"""

from __future__ import annotations

import argparse
import json
import math
import threading
import time
from typing import Any

import numpy as np

from groundstation.livemap.browser import headless_chromium
from groundstation.livemap.server import LiveMapServer, MapConfig, bundle_missing
from groundstation.livemap.state import LiveState, SafeZoneView
from missions.cliutil import number, positive_float, positive_int
from missions.errors import MissingDataError

CENTRE = (39.76, -121.60)  # Paradise, CA


def synthetic_state(
    *, n_drones: int, n_evacuees: int, route_points: int, seed: int = 0
) -> tuple[LiveState, np.random.Generator]:
    rng = np.random.default_rng(seed)
    st = LiveState(title=f"bench: {n_drones} drones, {n_evacuees} evacuees")
    lat0, lon0 = CENTRE
    with st.lock():
        for i in range(n_drones):
            role = "cd" if i % 10 == 0 else "sd"
            d = st.drone(f"{role}{i}", role=role)
            d.lat, d.lon = lat0 + rng.normal(0, 0.04), lon0 + rng.normal(0, 0.05)
            d.heading_deg, d.alt_m, d.mode = float(rng.uniform(0, 360)), 40.0, "AUTO"
            if role == "cd":
                d.hover = (d.lat, d.lon)
    states = ["ACTIVE"] * 6 + ["PENDING", "NO_ROUTE"] + ["PROCESSED"] * 2
    zones = [(39.70, -121.70), (39.72, -121.50), (39.82, -121.58), (39.75, -121.45)]
    st.set_safe_zones([SafeZoneView(id=f"sz{i}", lat=a, lon=b) for i, (a, b) in enumerate(zones)])
    for i in range(n_evacuees):
        lat, lon = lat0 + rng.normal(0, 0.03), lon0 + rng.normal(0, 0.04)
        state = states[i % len(states)]
        za, zb = zones[i % len(zones)]
        route = []
        if state == "ACTIVE":
            g = np.linspace(0, 1, route_points)
            jitter = rng.normal(0, 0.002, (route_points, 2))
            route = [
                (lat + (za - lat) * t + j[0], lon + (zb - lon) * t + j[1])
                for t, j in zip(g, jitter, strict=True)
            ]
        st.upsert_evacuee(
            f"r{i}",
            lat=lat,
            lon=lon,
            route=route,
            state=state,
            c_id=f"cd{(i % 8) * 10}",
            safe_zone_id=f"sz{i % len(zones)}",
        )
    return st, rng


def _pusher(
    st: LiveState,
    rng: np.random.Generator,
    *,
    moving: float,
    stop: threading.Event,
    period_s: float,
) -> None:
    ids = list(st.evacuees)
    k = max(1, int(len(ids) * moving))
    t = 0.0
    while not stop.wait(period_s):
        t += period_s
        with st.lock():
            for d in st.drones.values():
                h = math.radians(d.heading_deg)
                d.lat += 0.0002 * math.cos(h)
                d.lon += 0.0002 * math.sin(h)
                d.heading_deg = (d.heading_deg + 3.0) % 360
                d.t_s = t
            st.rev += 1
        for j in rng.choice(len(ids), size=k, replace=False):
            e = st.evacuees[ids[int(j)]]
            st.upsert_evacuee(e.r_id, lat=e.lat + 1e-5, lon=e.lon + 1e-5)
        st.set_time(t)


def pct(a: list[float], q: float) -> float:
    return round(float(np.percentile(np.asarray(a), q)), 2) if a else float("nan")


def run_bench(
    *,
    n_drones: int,
    n_evacuees: int,
    route_points: int,
    moving: float,
    seconds: float,
    period_s: float = 1.0,
) -> dict[str, Any]:
    why = bundle_missing()
    if why:
        raise MissingDataError(why)
    st, rng = synthetic_state(n_drones=n_drones, n_evacuees=n_evacuees, route_points=route_points)
    server = LiveMapServer(st, MapConfig(listen="127.0.0.1:0", tick_s=period_s)).start()
    stop = threading.Event()
    push = threading.Thread(
        target=_pusher,
        args=(st, rng),
        kwargs={"moving": moving, "stop": stop, "period_s": period_s},
        daemon=True,
    )
    driver = headless_chromium()
    try:
        t0 = time.monotonic()
        driver.get(f"http://127.0.0.1:{server.port}/")
        while not driver.execute_script("return !!(window.livemap && window.livemap.state.ready)"):
            if time.monotonic() - t0 > 120:
                raise MissingDataError("the page did not load its state within 120 s")
            time.sleep(0.2)
        load_s = time.monotonic() - t0
        push.start()
        time.sleep(2.0 * period_s + 1.0)  # the first push messages
        driver.execute_script("window.livemap.startRecording()")
        time.sleep(seconds)
        rec = driver.execute_script("return window.livemap.stopRecording()")
        # the same while the operator pans: every frame moves the map and redraws everything
        driver.execute_script(
            "window.__pan = true; const m = window.livemap.map; let k = 0;"
            "(function step() { if (!window.__pan) return; k++;"
            " m.panBy([(k % 200) < 100 ? 4 : -4, 0], {animate: false});"
            " requestAnimationFrame(step); })(); window.livemap.startRecording();"
        )
        time.sleep(seconds)
        pan = driver.execute_script("window.__pan = false; return window.livemap.stopRecording()")
        counts = driver.execute_script("return window.livemap.counts()")
    finally:
        stop.set()
        driver.quit()
        server.stop()
    frames = rec["frames"]
    dt = list(np.diff(frames)) if len(frames) > 1 else []
    pdt = list(np.diff(pan["frames"])) if len(pan["frames"]) > 1 else []
    msg = st.delta(since_rev=st.rev - 1, since_seq=len(st.events), since_meta=st.meta_rev)
    return {
        "bench": "livemap",
        "drones": n_drones,
        "evacuees": n_evacuees,
        "route_points": route_points,
        "moving_share": moving,
        "page_load_s": round(load_s, 2),
        "seconds": seconds,
        "frames": len(frames),
        "fps": round(len(frames) / seconds, 1),
        "frame_interval_ms": {
            "p50": pct(dt, 50),
            "p95": pct(dt, 95),
            "p99": pct(dt, 99),
            "max": pct(dt, 100),
        },
        "draw_ms": {
            "p50": pct(rec["draw_ms"], 50),
            "p99": pct(rec["draw_ms"], 99),
            "n": len(rec["draw_ms"]),
        },
        # server sent the push -> the first frame after the page drew it (same host clock)
        "update_latency_ms": {
            "p50": pct(rec["latency_ms"], 50),
            "p95": pct(rec["latency_ms"], 95),
            "max": pct(rec["latency_ms"], 100),
            "n": len(rec["latency_ms"]),
        },
        # the page's part: message received -> the first frame after it was drawn
        "page_latency_ms": {"p50": pct(rec["page_ms"], 50), "p95": pct(rec["page_ms"], 95)},
        "period_s": period_s,
        "routes_drawn": rec["routes_drawn"],
        "panning": {
            "fps": round(len(pan["frames"]) / seconds, 1),
            "frame_interval_ms": {"p50": pct(pdt, 50), "p95": pct(pdt, 95), "p99": pct(pdt, 99)},
            "draw_ms": {"p50": pct(pan["draw_ms"], 50), "p99": pct(pan["draw_ms"], 99)},
            "update_latency_ms": {
                "p50": pct(pan["latency_ms"], 50),
                "p95": pct(pan["latency_ms"], 95),
            },
        },
        "push_updates_seen": rec["updates"],
        "push_message_kb": round(len(json.dumps(msg)) / 1024, 1),
        "page_counts": {k: counts[k] for k in ("drones", "evacuees", "routes")},
    }


def _bench(args: argparse.Namespace) -> int:
    res = run_bench(
        n_drones=args.drones,
        n_evacuees=args.evacuees,
        route_points=args.route_points,
        moving=args.moving,
        seconds=args.seconds,
        period_s=args.period_s,
    )
    fi = res["frame_interval_ms"]
    print(
        f"{res['drones']} drones, {res['evacuees']} evacuees: {res['fps']} fps, frame interval "
        f"p50 {fi['p50']} / p95 {fi['p95']} / p99 {fi['p99']} / max {fi['max']} ms, draw p50 "
        f"{res['draw_ms']['p50']} ms, update latency p50 {res['update_latency_ms']['p50']} / p95 "
        f"{res['update_latency_ms']['p95']} ms, {res['push_updates_seen']} pushes of "
        f"{res['push_message_kb']} kB; "
        f"panning: {res['panning']['fps']} fps, frame p50 {res['panning']['frame_interval_ms']['p50']} / "
        f"p95 {res['panning']['frame_interval_ms']['p95']} ms, draw p50 {res['panning']['draw_ms']['p50']} ms"
    )
    print(json.dumps(res))
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "livemap",
        help="live map smoothness in headless Chromium (500 drones, 10,000 evacuees)",
        description="Push a synthetic picture to the live map in headless Chromium and print "
        "requestAnimationFrame frame intervals and the page's draw time.",
    )
    p.add_argument("--drones", type=positive_int, default=500)
    p.add_argument("--evacuees", type=positive_int, default=10000)
    p.add_argument("--route-points", type=positive_int, default=30, help="points per ACTIVE route")
    p.add_argument(
        "--moving",
        type=number(lo=0, hi=1, what="a share in [0, 1]"),
        default=0.1,
        help="share of evacuees moving per push",
    )
    p.add_argument("--seconds", type=positive_float, default=15.0, help="recording time")
    p.add_argument(
        "--period-s", type=positive_float, default=1.0, help="push period (1 Hz: the fleet's)"
    )
    p.set_defaults(func=_bench)
