"""A companion asks its autopilot only for the telemetry its state tracker keeps."""

from __future__ import annotations

import time
from collections import Counter

from companion.mavlink.flight import MavlinkFlight, scaled_link
from missions.clock import SystemClock
from sitl.vehicle.vehicle_host import SitlFleet

SPEEDUP = 10.0
TRACKED = {"GLOBAL_POSITION_INT", "SYS_STATUS", "MISSION_CURRENT", "GPS_RAW_INT", "BATTERY_STATUS"}


def test_the_companion_link_streams_the_tracked_messages_and_no_others() -> None:
    clock = SystemClock(speedup=SPEEDUP)
    with SitlFleet(instances=1, speedup=SPEEDUP, base_port=0) as fleet:
        link = scaled_link(speedup=SPEEDUP, stream_rate_hz=1.0, tick_s=0.05)  # an SD's
        flight = MavlinkFlight(fleet.vehicles[0].url, clock=clock, link=link)
        try:
            time.sleep(0.5)  # 5 fleet s: the stream requests are answered
            with flight._mav.subscribe(None) as sub:
                time.sleep(1.0)  # 10 fleet s of telemetry
                seen = Counter(m.get_type() for m in list(sub._q))
        finally:
            flight.close()
    assert set(seen) >= TRACKED, seen
    # nothing streamed that the companion does not read (ATTITUDE, VFR_HUD, RC_CHANNELS, ...)
    streamed = {t for t, n in seen.items() if n >= 3}
    answers = {"COMMAND_ACK", "STATUSTEXT"}  # to the stream requests themselves
    assert streamed <= TRACKED | {"HEARTBEAT", "HOME_POSITION"} | answers, streamed
