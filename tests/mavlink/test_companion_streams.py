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


def test_an_idle_link_wakes_when_work_is_due_not_every_tick() -> None:
    clock = SystemClock(speedup=1.0)
    with SitlFleet(instances=1, speedup=1.0, base_port=0) as fleet:
        link = scaled_link(speedup=1.0, stream_rate_hz=1.0, tick_s=0.05)  # an SD's
        flight = MavlinkFlight(fleet.vehicles[0].url, clock=clock, link=link)
        mav = flight._mav
        rounds: list[float] = []
        check = mav._check_liveness

        def counted(now: float) -> None:  # the ticker runs this once per wake-up
            rounds.append(now)
            check(now)

        try:
            time.sleep(1.0)
            mav._check_liveness = counted  # type: ignore[method-assign]
            tx0 = mav.tx_messages
            time.sleep(2.0)
            sent = mav.tx_messages - tx0
        finally:
            flight.close()
    # HEARTBEAT at 1 Hz and a 0.5 s ceiling: ~4 wake-ups in 2 s, where a 50 ms tick made 40
    assert 2 <= len(rounds) <= 8, rounds
    assert sent >= 2  # our HEARTBEATs still go out every second
    assert mav.lost is None
