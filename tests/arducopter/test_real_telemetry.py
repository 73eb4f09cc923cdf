"""The live map's telemetry for a drone on real ArduCopter comes from the firmware, not from
its idle stand-in on our SITL (``sitl.vehicle.realtelemetry``)."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest
from real_emulation import run_real_emulation

from groundstation.livemap.outdir import apply_telemetry
from groundstation.livemap.state import LiveState
from sitl.vehicle.realtelemetry import firmware_row


def test_a_firmware_row_carries_the_firmware_state_and_its_source() -> None:
    pos = SimpleNamespace(lat_deg=39.75, lon_deg=-121.62, rel_alt_m=42.04, heading_deg=None)
    st = SimpleNamespace(
        position=pos,
        battery=SimpleNamespace(remaining_pct=87),
        mode="AUTO",
        mission_current_seq=3,
        mission_total=4,
    )
    row = firmware_row("cd0", st)
    assert row == ["cd0", 39.75, -121.62, 42.0, 0.0, "AUTO", 87.0, 3, 4, "arducopter"]
    assert firmware_row("cd0", SimpleNamespace(position=None)) is None
    live = LiveState()
    apply_telemetry(live, {"d": [row, ["sd0", 1, 2, 3, 4, "GUIDED", 50, 1, 2]]}, t_s=5.0)
    drones = {d["id"]: d for d in live.snapshot()["drones"]}
    assert drones["cd0"]["autopilot"] == "arducopter" and drones["cd0"]["mode"] == "AUTO"
    assert drones["sd0"]["autopilot"] == ""  # a row of ours has nine columns


@pytest.mark.real_sitl
@pytest.mark.slow
def test_the_map_shows_a_real_cd_climbing_in_the_firmware_modes(tmp_path: Path) -> None:
    from groundstation.livemap.outdir import OutDirFeed

    out = tmp_path / "em"
    # Short: the CD is in AUTO at 60 m about 30 s (wall) after the start on this host.
    run_real_emulation(
        out,
        autopilot="arducopter:cd0",
        fleet="1+1",
        duration_s=60.0,
        max_time_s=120.0,
        speedup=10.0,
    )
    lines = [json.loads(x) for x in (out / "events" / "telemetry.jsonl").read_text().splitlines()]
    cd0 = [r for ln in lines if ln["kind"] == "tel" for r in ln["d"] if r[0] == "cd0"]
    sd0 = [r for ln in lines if ln["kind"] == "tel" for r in ln["d"] if r[0] == "sd0"]
    assert cd0 and all(len(r) == 10 and r[9] == "arducopter" for r in cd0), cd0[:3]
    assert sd0 and all(len(r) == 9 for r in sd0)  # still on our SITL
    modes = [r[5] for r in cd0]
    # ArduCopter boots in STABILIZE; the CD takes off in GUIDED and flies its hover mission
    # in AUTO. Its stand-in on our SITL never leaves the ground.
    assert modes[0] == "STABILIZE" and "AUTO" in modes, modes
    alts = [r[3] for r in cd0]
    assert alts[0] < 1.0 and max(alts) > 10.0, alts
    # The map's picture (what GET /api/state serves), replayed from the out folder.
    live = LiveState()
    feed = OutDirFeed(out, live, timebase=None)
    for rec in feed.records():
        if rec.get("kind") == "tel":
            apply_telemetry(live, rec, t_s=float(rec["t_s"]))
    drone = {d["id"]: d for d in live.snapshot()["drones"]}["cd0"]
    assert drone["autopilot"] == "arducopter" and drone["mode"] in ("AUTO", "GUIDED", "LAND", "RTL")
    assert drone["alt_m"] > 10.0, drone
