"""A real ArduCopter battery failsafe makes the SD companion leave the fleet and the base
station re-partition its waypoints at once (marker ``real_sitl``).

Real ArduCopter SITL (V4.7, ``sitl.arducopter``) at 10x with the failsafe parameters of
``tests/mavlink/test_real_sitl.py``: ``SIM_BATT_VOLTAGE`` drops below ``BATT_LOW_VOLT`` for
``BATT_LOW_TIMER``, ArduCopter says "Battery 1 is low" and RTLs on its own. The companion's
flight link and ``ServiceDrone`` see it; the real BaseStation service and loss responder
act on the drone's own report.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from replan_helpers import Recorder

from companion.mavlink.flight import MavlinkFlight, scaled_link
from companion.mavlink.takeover import TakeoverKind
from companion.sd.drone import ServiceDrone
from companion.sd.labelled import LabelledFrames, LabelReplayDetector, load_labelled_folder
from groundstation.basestation.service import BaseStationService
from groundstation.replan import LossResponder, SdReplan, survey_waypoints
from missions.clock import SystemClock
from missions.fires import load_fire
from missions.geodesy import destination_deg
from missions.plan_items import sd_mission_items
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import bind, make_server
from sitl.arducopter import ArduCopterError, ArduCopterFleet

pytestmark = [pytest.mark.real_sitl, pytest.mark.slow]
HOME = (39.7596, -121.6219)
IMAGES = Path(__file__).resolve().parents[2] / "sitl/emulate/images"
SPEEDUP = 10.0
PARAMS = {"BATT_LOW_VOLT": 11.0, "BATT_LOW_TIMER": 3, "BATT_FS_LOW_ACT": 2, "RTL_ALT": 1500}


@pytest.fixture
def arducopter() -> Iterator[ArduCopterFleet]:
    try:
        fleet = ArduCopterFleet(instances=1, home=HOME, speedup=SPEEDUP, params=PARAMS)
    except ArduCopterError as exc:
        pytest.skip(str(exc))
    with fleet:
        yield fleet


def route(radius_m: float) -> list[tuple[float, float]]:
    return [destination_deg(*HOME, bearing_deg=b, distance_m=radius_m) for b in range(0, 360, 45)]


def test_a_real_battery_failsafe_rtl_is_reported_and_replanned_at_once(
    arducopter: ArduCopterFleet, tmp_path: Path
) -> None:
    clock = SystemClock(speedup=SPEEDUP)
    items = sd_mission_items(home_latlon=HOME, route_latlon=route(120.0), alt_m=15.0, speed_mps=8.0)
    other = sd_mission_items(home_latlon=HOME, route_latlon=route(250.0), alt_m=15.0, speed_mps=8.0)
    flight = MavlinkFlight(
        arducopter.instances[0].url,
        clock=clock,
        link=scaled_link(speedup=SPEEDUP, stream_rate_hz=4.0, link_timeout_s=600.0),
    )
    rec = Recorder()

    def sd_state() -> dict[str, tuple[tuple[float, float] | None, int | None]]:
        tel = flight.telemetry()
        pos = None if tel is None else (tel.lat_deg, tel.lon_deg)
        return {"sd0": (pos, None if tel is None else tel.mission_seq), "sd1": (HOME, 0)}

    responder = LossResponder(
        missions={"sd0": list(items), "sd1": list(other)},
        hover={},
        perimeter=load_fire("paradise", at="08:30"),
        base_latlon=HOME,
        sd_state=sd_state,
        sink=rec,
        mover=rec,
        clock=clock,
    )
    srv: grpc.Server = make_server(max_workers=4)
    pbg.add_BaseStationServicer_to_server(BaseStationService(on_lost_drone=responder), srv)  # type: ignore[no-untyped-call]
    target = f"127.0.0.1:{bind(srv, '127.0.0.1:0')}"
    srv.start()
    sd = ServiceDrone(
        sd_id="sd0",
        flight=flight,
        frames=LabelledFrames(images=load_labelled_folder(IMAGES), clock=clock, duration_s=60.0),
        detector=LabelReplayDetector(),
        clock=clock,
        coordinators=[],
        base_station=target,
    )
    try:
        flight.fly(items, speed_mps=8.0)
        flight.wait_airborne(timeout_s=120.0)
        clock.sleep(10.0)  # on the survey: nothing to report
        assert sd.check_autopilot() is None
        flight._call(flight.vehicle.set_param("SIM_BATT_VOLTAGE", 10.5))
        t_low = clock.monotonic()
        seen = None
        deadline = time.monotonic() + 30.0
        while seen is None and time.monotonic() < deadline:
            seen = sd.check_autopilot()
            time.sleep(0.05)
        assert seen is not None, flight.vehicle.link.state.snapshot()
        assert seen.kind is TakeoverKind.FAILSAFE and seen.mode == "RTL"
        assert seen.text is not None and "battery" in seen.text.lower()
        responder.wait_idle()
        assert responder.errors == []
        cause = responder.causes["sd0"]
        assert cause["cause"] == "autopilot failsafe" and "RTL" in cause["reason"]
        # BATT_LOW_TIMER (3 s) and ArduCopter's own check, then our 1 Hz-ish look: seconds.
        assert cause["reported_s"] - t_low < 15.0
        res = next(r for r in responder.results if isinstance(r, SdReplan))
        assert res.lost == ["sd0"] and res.uploaded == ["sd1"]
        got = set(survey_waypoints(rec.missions["sd1"])[0])
        assert set(res.before["sd0"]) <= got and res.before["sd0"]
        print(
            f"real ArduCopter: battery RTL reported {cause['reported_s'] - t_low:.1f} fleet s after the drop"
        )
    finally:
        sd.close()
        srv.stop(0)
        responder.close()
        flight.close()
