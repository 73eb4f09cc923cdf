"""The same scripted session against our SITL and real ArduCopter, compared.

``python -m sitl.vehicle.differential [--speedup K] [--binary PATH]`` connects to each,
asks for streams at 4 Hz, uploads a 3-waypoint square (right after boot), arms in GUIDED,
takes off, flies AUTO, and breaches a circular fence (FENCE_ACTION RTL), and prints one
Markdown table: message types and rates, protocol answers, arming delay, climb and cruise
speed, acceptance radius, mission time. Times are simulated seconds (wall x speedup).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import time
from collections.abc import Callable
from typing import Any

from missions.geodesy import destination_deg, haversine_m
from missions.items import MissionItem
from missions.mavlink import LinkConfig, MissionUploadError, Vehicle
from missions.mavlink.mission_protocol import MissionProtocol
from missions.plan_items import sd_mission_items
from sitl.arducopter import ArduCopterFleet
from sitl.vehicle import SitlFleet

HOME = (39.7596, -121.6219)


async def session(url: str, speedup: float) -> dict[str, Any]:
    """Run the script against ``url``; returns the measurements."""
    out: dict[str, Any] = {}
    cfg = LinkConfig(connect_timeout_s=30.0, heartbeat_period_s=0.5 / speedup, stream_rate_hz=4)
    t0 = time.monotonic()

    def sim_s() -> float:
        return (time.monotonic() - t0) * speedup

    v = await Vehicle.connect(url, config=cfg)
    try:
        route = [destination_deg(*HOME, bearing_deg=b, distance_m=100.0) for b in (0, 90, 180)]
        items = sd_mission_items(home_latlon=HOME, route_latlon=route, alt_m=20.0, speed_mps=8.0)
        await v.upload_mission(items, verify=True)
        out["upload right after boot"] = (
            f"{v.missions.not_ready_waits} NO_SPACE retries, then ACCEPTED"
            if v.missions.not_ready_waits
            else "ACCEPTED at once"
        )
        try:
            await MissionProtocol(v.link).upload([items[0], MissionItem(seq=1, command=31337)])
            out["unknown command 31337"] = "ACCEPTED"
        except MissionUploadError as exc:
            out["unknown command 31337"] = exc.result
        await v.upload_mission(items, verify=True)
        got = await v.missions.download()
        out["read-back takeoff param4 (sent 0)"] = got[1].param4
        out["read-back item 0"] = "home" if got[0].x else "0,0 (no home yet)"
        n0 = dict(v.state.messages)
        await asyncio.sleep(5.0 / speedup)
        dt = 5.0
        rates = {k: (c - n0.get(k, 0)) / dt for k, c in v.state.messages.items()}
        out["message rates (Hz, sim)"] = ", ".join(
            f"{k} {r:.1f}" for k, r in sorted(rates.items()) if r >= 0.5
        )
        t_arm0 = sim_s()
        await v.takeoff(alt_m=20.0, arm_timeout_s=120.0, wait=False)
        out["arming delay after connect (sim s)"] = round(sim_s(), 1)
        climb = await _max_during(
            v, lambda s: -s.position.vd_mps, lambda s: s.position.rel_alt_m >= 19.0, 120
        )
        out["climb speed (m/s)"] = round(climb, 2)
        del t_arm0
        await v.start_mission()
        t_auto = sim_s()
        wps = [it for it in items if it.command == 16 and it.seq > 0]
        radii: list[float] = []
        speed = 0.0
        seen = 0
        n_last = len(items) - 1
        t_end = time.monotonic() + 300
        while time.monotonic() < t_end and n_last not in v.state.reached:
            await asyncio.sleep(0.02)
            p = v.state.position
            if p is not None:
                speed = max(speed, math.hypot(p.vn_mps, p.ve_mps))
            for seq in v.state.reached[seen:]:
                it = next((w for w in wps if w.seq == seq), None)
                if it is not None and p is not None:
                    radii.append(haversine_m(p.lat_deg, p.lon_deg, it.lat_deg, it.lon_deg))
            seen = len(v.state.reached)
        out["cruise speed (m/s, WPNAV_SPEED / DO_CHANGE_SPEED 8)"] = round(speed, 2)
        out["distance at MISSION_ITEM_REACHED (m)"] = ", ".join(f"{r:.1f}" for r in radii)
        out["time AUTO -> RTL item reached (sim s)"] = round(sim_s() - t_auto, 1)
        await v.wait_landed(timeout_s=300)
        out["after the mission"] = f"landed, disarmed in {v.state.mode}"
        # fence: out 120 m in GUIDED, then enable an 80 m circle (FENCE_ACTION RTL)
        key = "fence breach (FENCE_ENABLE 1 outside an 80 m circle)"
        try:
            await v.set_param("FENCE_RADIUS", 80)
            await v.set_param("FENCE_ACTION", 1)
        except Exception as exc:
            out[key] = f"no FENCE_* parameters ({type(exc).__name__})"
            return out
        await v.takeoff(alt_m=10.0, arm_timeout_s=60.0)
        lat, lon = destination_deg(*HOME, bearing_deg=180, distance_m=120)
        await v.goto(lat_deg=lat, lon_deg=lon, alt_m=10.0)
        await v.wait_for(
            lambda s: (
                s.position is not None
                and haversine_m(s.position.lat_deg, s.position.lon_deg, lat, lon) < 5
            ),
            timeout_s=60,
            what="outside the fence",
        )
        await v.set_param("FENCE_ENABLE", 1)
        try:
            await v.wait_for(lambda s: s.mode in ("RTL", "LAND"), timeout_s=10, what="fence")
            out[key] = f"{v.state.mode}, returning_on_its_own {v.state.returning_on_its_own}"
        except Exception as exc:
            out[key] = f"no action ({type(exc).__name__})"
            await v.rtl()
        await v.wait_landed(timeout_s=300)
        await v.set_param("FENCE_ENABLE", 0)
    finally:
        await v.close()
    return out


async def _max_during(
    v: Vehicle, f: Callable[[Any], float], until: Callable[[Any], bool], timeout_s: float
) -> float:
    best = 0.0
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        s = v.state
        if s.position is not None:
            best = max(best, f(s))
            if until(s):
                break
        await asyncio.sleep(0.02)
    return best


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.vehicle.differential")
    p.add_argument("--speedup", type=float, default=10.0)
    p.add_argument("--binary", default=None)
    a = p.parse_args(argv)
    with SitlFleet(instances=1, home=HOME, speedup=a.speedup, base_port=0) as ours:
        r_ours = asyncio.run(session(ours.vehicles[0].url, a.speedup))
    with ArduCopterFleet(instances=1, home=HOME, speedup=a.speedup, binary=a.binary) as real:
        r_real = asyncio.run(session(real.instances[0].url, a.speedup))
    print("| | our SITL | ArduCopter V4.7.0-dev SITL |\n|---|---|---|")
    for k in r_real:
        print(f"| {k} | {r_ours.get(k, '')} | {r_real[k]} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
