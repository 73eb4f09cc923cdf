"""A mission the base station uploaded over its own link is flown as it is, never uploaded
again by the drone, and never flown when the autopilot holds something else."""

from __future__ import annotations

import asyncio
import time

import pytest

from companion.mavlink.flight import MavlinkFlight, scaled_link
from groundstation.upload.uploader import UploadJob, upload_one
from missions.clock import SystemClock
from missions.geodesy import destination_deg
from missions.mavlink import GCS_CONFIG
from missions.mavlink.errors import MissionVerifyError
from missions.missionfiles import MissionFile
from missions.plan_items import sd_mission_items
from sitl.vehicle import SitlFleet

HOME = (39.7596, -121.6219)
SPEEDUP = 10.0


def _mission(distance_m: float) -> list:  # type: ignore[type-arg]
    route = [destination_deg(*HOME, bearing_deg=b, distance_m=distance_m) for b in (0, 90)]
    return sd_mission_items(home_latlon=HOME, route_latlon=route, alt_m=15.0, speed_mps=5.0)


def _upload(url: str, items: list) -> None:  # type: ignore[type-arg]
    rep = asyncio.run(
        upload_one(UploadJob("sd0", url, MissionFile(items=items)), config=GCS_CONFIG)
    )
    assert rep.ok and rep.verified, rep.error


@pytest.fixture
def vehicle() -> SitlFleet:
    with SitlFleet(instances=1, home=HOME, speedup=SPEEDUP, base_port=0, ekf_settle_s=2.0) as f:
        yield f  # type: ignore[misc]


def _flight(fleet: SitlFleet) -> MavlinkFlight:
    return MavlinkFlight(
        fleet.vehicles[0].url,
        clock=SystemClock(speedup=SPEEDUP),
        link=scaled_link(speedup=SPEEDUP, stream_rate_hz=4.0),
    )


def test_a_preloaded_mission_is_checked_and_flown_not_uploaded_again(vehicle: SitlFleet) -> None:
    items = _mission(60.0)
    _upload(vehicle.vehicles[0].url, items)  # the base station, before the companion connects
    stored = vehicle.vehicles[0].vehicle.missions.plan()  # a new upload would replace this list
    f = _flight(vehicle)
    try:
        f.fly(items, speed_mps=5.0, preloaded=True)
        f.wait_airborne(timeout_s=60)
        assert vehicle.vehicles[0].vehicle.missions.plan() is stored  # nothing uploaded again
        end = time.monotonic() + 60
        while not f.finished() and time.monotonic() < end:
            time.sleep(0.1)
        assert f.finished() and f.error is None
    finally:
        f.close()


def test_a_drone_whose_autopilot_holds_another_mission_does_not_fly(vehicle: SitlFleet) -> None:
    _upload(vehicle.vehicles[0].url, _mission(60.0))
    f = _flight(vehicle)
    try:
        f.fly(_mission(80.0), speed_mps=5.0, preloaded=True)  # not what the autopilot holds
        with pytest.raises(MissionVerifyError):
            f.wait_airborne(timeout_s=60)
        assert not vehicle.vehicles[0].state.armed
    finally:
        f.close()
