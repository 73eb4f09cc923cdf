"""``emulate --autopilot arducopter:...``: which drones go on real firmware, and a SMALL fleet
whose real SD gets its survey from the base station's uploader and flies it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from real_emulation import run_real_emulation

from missions.errors import InputError
from missions.geodesy import haversine_m
from sitl.vehicle.realfleet import parse_autopilot

CDS = ["cd0", "cd1", "cd2"]
SDS = [f"sd{i}" for i in range(10)]


def test_autopilot_spec_names_the_drones_on_real_firmware() -> None:
    def pick(spec: str | None) -> list[str]:
        return parse_autopilot(spec, cd_ids=CDS, sd_ids=SDS)

    assert pick("ours") == pick(None) == []
    assert pick("arducopter") == CDS + SDS
    assert pick("arducopter:3") == CDS  # CDs first
    assert pick("arducopter:4") == [*CDS, "sd0"]
    assert pick("arducopter:cds") == CDS and pick("arducopter:sds") == SDS
    assert pick("arducopter:sd3,cd1") == ["sd3", "cd1"]
    for bad in ("px4", "arducopter:", "arducopter:0", "arducopter:14", "arducopter:sd10"):
        with pytest.raises(InputError, match="--autopilot"):
            pick(bad)
    with pytest.raises(InputError, match="repeated"):
        pick("arducopter:sd1,sd1")


@pytest.mark.real_sitl
@pytest.mark.slow
def test_a_real_sd_flies_the_survey_the_base_station_uploaded(tmp_path: Path) -> None:
    out = tmp_path / "em"
    # Speedup 4: a real instance niced on a loaded 2-core host still gets through its
    # ~30 s of EKF start and its climb within the survey time (bench arducopter).
    report = run_real_emulation(
        out,
        autopilot="arducopter:sd0,cd0",
        fleet="small",
        duration_s=200.0,
        max_time_s=300.0,
        speedup=4.0,
    )
    real = json.loads((out / "real_autopilots.json").read_text())
    assert set(real["drones"]) == {"sd0", "cd0"}
    (up,) = real["sd_uploads"]  # the SD's survey, by the base station, over serial 1
    assert up["name"] == "sd0" and up["ok"] and up["verified"], up["error"]
    assert up["url"] == real["drones"]["sd0"]["gcs_url"] != real["drones"]["sd0"]["url"]
    assert [u["name"] for u in real["uploads"]] == ["cd0"] and real["uploads"][0]["ok"]
    sd0 = json.loads((out / "status" / "sdp0.json").read_text())["drones"]["sd0"]
    fw = real["final"]["sd0"]  # the firmware's own view at the end, over serial 2
    # It took off on the firmware: only after reading back the base station's mission
    # (a different one is not flown: test_preloaded_mission.py). How far it got into the
    # survey depends on how much CPU the host gives the real SITL, so that is not asserted.
    assert fw["armed"] and fw["rel_alt_m"] > 5.0, fw
    assert sd0["assigned"], sd0
    # The SD reported positions from the real firmware: its stand-in on our SITL never
    # left the ground.
    lat, lon, alt = sd0["position"]
    assert alt > 5.0, sd0
    assert haversine_m(lat, lon, fw["lat_deg"], fw["lon_deg"]) < 500.0, (sd0, fw)
    assert report["requests"]["lost"] == 0
