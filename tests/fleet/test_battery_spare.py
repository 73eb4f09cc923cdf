"""A survey longer than one battery completes: the spare launched, the work moved, nothing lost.

Real parts: our SITL vehicles (batteries drained by the energy model at 10x, a 60 Wh
pack lasting ~5 fleet minutes), the companion's MAVLink flight link for each vehicle,
a real SQLite request store and the failover's ownership move.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Sequence

import pytest

from companion.mavlink.flight import MavlinkFlight, scaled_link
from companion.store import open_store
from companion.store.base import Request, RequestStatus
from groundstation.replan.battery import BatteryWatch, Role, SpareHandoff, SparePool
from groundstation.replan.handoff import HandoffExecutor
from missions.clock import SystemClock
from missions.energy import Airframe
from missions.geodesy import destination_deg, haversine_m
from missions.items import MissionItem
from missions.plan_items import cd_mission_items, sd_mission_items
from sitl.vehicle.vehicle_host import SitlFleet

HOME = (39.7596, -121.6219)
SPEEDUP = 10.0
NAMES = ("sd0", "sd-spare", "cd1", "cd-spare")


class FlightSink:
    """The executor's MissionSink over one companion flight link per drone."""

    def __init__(self, flights: dict[str, MavlinkFlight]) -> None:
        self.flights = flights
        self.uploads: list[tuple[str, int]] = []

    async def upload_and_start(self, drone_id: str, items: Sequence[MissionItem]) -> None:
        f = self.flights[drone_id]
        await asyncio.to_thread(f.fly, list(items), speed_mps=5.0 if drone_id[:2] == "sd" else 10.0)
        await asyncio.to_thread(f.wait_airborne, 60.0)
        self.uploads.append((drone_id, len(items)))


@pytest.mark.slow
def test_survey_longer_than_one_battery_completes_with_the_spare(tmp_path) -> None:
    af = Airframe(battery_wh=60.0)
    clock = SystemClock(speedup=SPEEDUP)
    # One lap of a 200 m circle round the base, out and back: 1.6 km at 5 m/s, over 300 s of
    # flight, while one pack reaches its reserve after 264 s at 5 m/s (the SITL's low-battery
    # failsafe sends it home there). The spare flies the rest on a pack of its own.
    route = [destination_deg(*HOME, bearing_deg=22.5 * k, distance_m=200.0) for k in range(16)]
    hover_pt = destination_deg(*HOME, bearing_deg=0.0, distance_m=400.0)
    store = open_store(f"sqlite:{tmp_path / 'store.sqlite'}")
    for k in range(5):  # the CD's open requests, moved once already (epoch 3)
        store.put(
            Request(
                r_id=f"r{k}",
                t_d_s=1.0,
                lambda_d=(39.76, -121.62),
                s_id="sd0",
                c_id_e="cd1",
                c_id_p="cd1",
                status=RequestStatus.ACTIVE if k % 2 else RequestStatus.PENDING,
                epoch=3,
            )
        )
    with SitlFleet(
        instances=len(NAMES), home=HOME, clock=clock, base_port=0, ekf_settle_s=4.0, airframe=af
    ) as sitl:
        # A loaded host may stall this process for seconds: a long silence is not a lost link here.
        link = scaled_link(speedup=SPEEDUP, stream_rate_hz=2.0, link_timeout_s=600.0)
        flights = {
            n: MavlinkFlight(sitl.vehicles[i].url, clock=clock, link=link)
            for i, n in enumerate(NAMES)
        }
        sink = FlightSink(flights)
        launched: list[str] = []
        ex = HandoffExecutor(
            base_latlon=HOME,
            sink=sink,
            clock=clock,
            launch=lambda d, role: launched.append(d),
            store=store,
            hover={"cd1": hover_pt},
            home=lambda d: flights[d].rtl(),
        )
        track: dict[str, list[tuple[float, float, float]]] = {n: [] for n in NAMES}
        stop = threading.Event()

        def sample() -> None:  # every fleet second, from before the first takeoff
            while not stop.is_set():
                now = clock.monotonic()
                for n, st in zip(NAMES, sitl.states(), strict=True):
                    track[n].append((now, st.lat_deg, st.lon_deg))
                clock.sleep(1.0)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        try:
            asyncio.run(
                sink.upload_and_start(
                    "sd0",
                    sd_mission_items(
                        home_latlon=HOME, route_latlon=route, alt_m=30.0, speed_mps=5.0
                    ),
                )
            )
            asyncio.run(
                sink.upload_and_start(
                    "cd1",
                    cd_mission_items(
                        home_latlon=HOME, hover_latlon=hover_pt, alt_m=40.0, speed_mps=10.0
                    ),
                )
            )
            # The plan's hover budget (hover_endurance_s) makes the CD's handoff due first.
            watch = BatteryWatch(
                airframe=af,
                base=HOME,
                pool=SparePool(ready=["cd-spare", "sd-spare"]),
                margin_s=30.0,
                speed_mps=5.0,
                hover_endurance_s={"cd1": 90.0},
            )
            seqs: dict[str, int] = {}
            batt: list[tuple[str, float, float, int]] = []
            deadline = time.monotonic() + 400.0
            while time.monotonic() < deadline:
                now = clock.monotonic()
                for n in ("sd0", "cd1"):
                    tel = flights[n].telemetry()
                    if tel is None or tel.battery_pct < 0 or n in watch.decided:
                        continue
                    seqs[n] = tel.mission_seq
                    batt.append((n, round(now, 1), tel.battery_pct, tel.mission_seq))
                    watch.observe(
                        n,
                        role=Role.SD if n == "sd0" else Role.CD,
                        t_s=now,
                        battery_pct=tel.battery_pct,
                        position=(tel.lat_deg, tel.lon_deg),
                        on_station=n == "sd0"
                        or haversine_m(tel.lat_deg, tel.lon_deg, *hover_pt) < 30,
                    )
                seq = max(0, seqs.get("sd0", 0) - 3)  # items: home, takeoff, speed, route
                ex.handle(watch.decide(now_s=now, unflown={"sd0": route[seq:]}))
                ex.due(now_s=now)
                if "sd0" in watch.decided and flights["sd-spare"].finished():
                    break
                clock.sleep(2.0)
            stop.set()
            sampler.join(timeout=5)
            assert not ex.errors, (ex.errors, ex.events, batt)
            sd_dec = watch.decided.get("sd0")
            cd_dec = watch.decided.get("cd1")
            assert isinstance(sd_dec, SpareHandoff) and sd_dec.spare == "sd-spare"
            assert isinstance(cd_dec, SpareHandoff) and cd_dec.spare == "cd-spare"
            assert launched == ["cd-spare", "sd-spare"]
            tel = flights["sd-spare"].telemetry()
            assert flights["sd-spare"].finished(), ("the spare did not finish", tel, ex.events)
            # No gap: every survey waypoint was passed by one of the two SDs.
            for wp in route:
                d = min(
                    haversine_m(lat, lon, *wp)
                    for n in ("sd0", "sd-spare")
                    for _, lat, lon in track[n]
                )
                assert d < 25.0, f"waypoint {wp} left unflown ({d:.0f} m)"
            # The old SD went home only once its spare was on the way, and came back near base.
            events = {(e["event"], e["drone"]): e for e in ex.events}
            assert ("home", "sd0") in events and ("spare_flying", "sd-spare") in events
            assert events[("home", "sd0")]["t_s"] >= events[("spare_flying", "sd-spare")]["t_s"]
            lat, lon = track["sd0"][-1][1:]
            assert haversine_m(lat, lon, *HOME) < 50.0
            # The CD's requests: every one open on the spare, under a higher epoch, none lost.
            rows = store.list()
            assert len(rows) == 5 and {r.c_id_p for r in rows} == {"cd-spare"}
            assert all(r.epoch == 4 for r in rows)
            assert events[("spare_on_station", "cd-spare")]["requests_moved"] == 5
            assert ex.hover == {"cd-spare": hover_pt}
            # The spare reached the hover point; the old CD came home.
            assert min(haversine_m(lat, lon, *hover_pt) for _, lat, lon in track["cd-spare"]) < 30.0
            lat, lon = track["cd1"][-1][1:]
            assert haversine_m(lat, lon, *HOME) < 50.0
        finally:
            stop.set()
            for f in flights.values():
                f.close()
            store.close()
