"""Which cruise speed a copter flies: ``WPNAV_SPEED`` against ``DO_CHANGE_SPEED``.

``python -m sitl.vehicle.speed_rules [--speedup K] [--binary PATH]`` runs one scripted flight
against our SITL and against real ArduCopter and prints, per phase, the ground speed flown
(median over a window, after the copter settled) next to the speed the rule predicts:

1. ``WPNAV_SPEED`` 6 m/s; a ``DO_CHANGE_SPEED`` 2 command in GUIDED, then AUTO on a mission
   whose ``DO_CHANGE_SPEED`` item asks 3: the item wins (the command was lost with the mode);
2. a ``DO_CHANGE_SPEED`` 4.5 command in AUTO: honoured at once;
3. GUIDED (``DO_REPOSITION``) from there: ``WPNAV_SPEED``;
4. a ``DO_CHANGE_SPEED`` 2 command in GUIDED: honoured;
5. back to AUTO (resuming the mission past its speed item): ``WPNAV_SPEED``.

So a speed survives only until the next mode change; our code commands it after entering a
mode (``companion.mavlink.flight``, ``Vehicle.goto``), and the emulation sets ``WPNAV_SPEED``
to each drone's mission speed so GUIDED, RTL and a resumed AUTO keep it.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import statistics
from dataclasses import dataclass

from missions.geodesy import destination_deg
from missions.items import (
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MissionItem,
    deg_to_e7,
)
from missions.mavlink import LinkConfig, Vehicle
from missions.plan_items import home_item, rtl_item, speed_item, takeoff_item

HOME = (39.7596, -121.6219)
WPNAV_MPS = 6.0


@dataclass(frozen=True)
class Phase:
    """One phase of the script: what was done, the speed the rule predicts, the one flown."""

    what: str
    expected_mps: float
    flown_mps: float


def _mission(alt_m: float) -> list[MissionItem]:
    a = destination_deg(*HOME, bearing_deg=0, distance_m=600)
    b = destination_deg(*a, bearing_deg=90, distance_m=600)

    def wp(seq: int, p: tuple[float, float]) -> MissionItem:
        return MissionItem(
            seq=seq,
            command=MAV_CMD_NAV_WAYPOINT,
            frame=MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            x=deg_to_e7(p[0]),
            y=deg_to_e7(p[1]),
            z=alt_m,
        )

    return [
        home_item(lat_deg=HOME[0], lon_deg=HOME[1]),
        takeoff_item(seq=1, lat_deg=HOME[0], lon_deg=HOME[1], alt_m=alt_m),
        speed_item(seq=2, speed_mps=3.0),
        wp(3, a),
        wp(4, b),
        rtl_item(seq=5),
    ]


async def _median_speed(v: Vehicle, *, settle_s: float, window_s: float) -> float:
    """Median ground speed over ``window_s`` s after ``settle_s`` s (accelerating), both on
    the vehicle's own clock (``GLOBAL_POSITION_INT.time_boot_ms``): a SITL that falls behind
    its speedup on a loaded host is still sampled over the same simulated time."""
    got: list[float] = []
    t0_ms: int | None = None
    with v.link.subscribe({"GLOBAL_POSITION_INT"}) as sub:
        while True:
            m = await sub.next(30.0)
            t_ms = int(m.time_boot_ms)
            t0_ms = t_ms if t0_ms is None else t0_ms
            if t_ms - t0_ms >= 1000 * (settle_s + window_s):
                break
            if t_ms - t0_ms >= 1000 * settle_s:
                got.append(math.hypot(m.vx, m.vy) / 100.0)
    return round(statistics.median(got), 2) if got else float("nan")


async def speed_rules(
    url: str, *, speedup: float, settle_s: float = 6.0, window_s: float = 8.0
) -> list[Phase]:
    """Fly the script on ``url`` (a fresh vehicle at :data:`HOME`); returns the phases."""
    cfg = LinkConfig(connect_timeout_s=60.0, heartbeat_period_s=0.5 / speedup, stream_rate_hz=10)
    v = await Vehicle.connect(url, config=cfg)
    out: list[Phase] = []

    async def phase(what: str, expected: float) -> None:
        flown = await _median_speed(v, settle_s=settle_s, window_s=window_s)
        out.append(Phase(what, expected, flown))

    try:
        await v.set_param("WPNAV_SPEED", WPNAV_MPS * 100)
        await v.upload_mission(_mission(20.0), verify=True)
        await v.takeoff(alt_m=20.0, arm_timeout_s=300.0, timeout_s=120.0)
        await v.change_speed(speed_mps=2.0)
        await v.start_mission()
        await phase("AUTO, mission DO_CHANGE_SPEED 3 (command 2 sent before, in GUIDED)", 3.0)
        await v.change_speed(speed_mps=4.5)
        await phase("DO_CHANGE_SPEED 4.5 command in AUTO", 4.5)
        here = v.state.position
        assert here is not None
        ahead = destination_deg(here.lat_deg, here.lon_deg, bearing_deg=270, distance_m=400)
        await v.goto(lat_deg=ahead[0], lon_deg=ahead[1], alt_m=20.0)
        await phase("GUIDED (DO_REPOSITION) from AUTO", WPNAV_MPS)
        await v.change_speed(speed_mps=2.0)
        await phase("DO_CHANGE_SPEED 2 command in GUIDED", 2.0)
        await v.set_mode("AUTO")
        await phase("AUTO again (resumed past the speed item)", WPNAV_MPS)
        await v.set_mode("LAND")
    finally:
        await v.close()
    return out


def main(argv: list[str] | None = None) -> int:
    # deferred: the CLI alone starts SITLs; the tests import the script without them
    from sitl.arducopter import ArduCopterFleet
    from sitl.vehicle import SitlFleet

    p = argparse.ArgumentParser(prog="python -m sitl.vehicle.speed_rules")
    p.add_argument("--speedup", type=float, default=5.0)
    p.add_argument("--binary", default=None)
    a = p.parse_args(argv)
    with SitlFleet(instances=1, home=HOME, speedup=a.speedup, base_port=0) as ours:
        r_ours = asyncio.run(speed_rules(ours.vehicles[0].url, speedup=a.speedup))
    with ArduCopterFleet(instances=1, home=HOME, speedup=a.speedup, binary=a.binary) as real:
        r_real = asyncio.run(speed_rules(real.instances[0].url, speedup=a.speedup))
    print("| phase | rule (m/s) | our SITL (m/s) | ArduCopter (m/s) |\n|---|---|---|---|")
    for o, r in zip(r_ours, r_real, strict=True):
        print(f"| {r.what} | {r.expected_mps:g} | {o.flown_mps:g} | {r.flown_mps:g} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
