"""With a spare pool, an SD whose autopilot took over is replaced like a battery handoff:
the spare flies its unflown waypoints and nobody re-partitions; with the pool empty, the
survivors take the work. Real parts: the emulation's FaultRun loss hook, SpareRun, the
handoff executor and the loss responder (missions recorded instead of uploaded)."""

from __future__ import annotations

import json
from pathlib import Path

from replan_helpers import Recorder

from groundstation.replan import LossResponder, SdReplan, survey_waypoints, unflown
from missions.clock import VirtualClock
from missions.fires import load_fire
from missions.geodesy import destination_deg
from missions.plan_items import sd_mission_items
from missions.proto import aeroresq_pb2 as pb
from sitl.emulate.fault_run import FaultRun
from sitl.emulate.spares import SpareRun

HOME = (39.7596, -121.6219)


def mission(radius_m: float) -> list:  # type: ignore[type-arg]
    route = [destination_deg(*HOME, bearing_deg=b, distance_m=radius_m) for b in range(0, 360, 30)]
    return sd_mission_items(home_latlon=HOME, route_latlon=route, alt_m=30.0, speed_mps=5.0)


def failsafe(sd: str) -> pb.LostDrone:
    return pb.LostDrone(
        drone_id=sd,
        role="sd",
        reported_by=sd,
        reason="autopilot failsafe: mode LAND (Battery 1 is critical)",
        cause=pb.LOSS_CAUSE_AUTOPILOT_FAILSAFE,
    )


def test_a_failsafed_sd_gets_the_spare_and_the_next_one_the_survivors(tmp_path: Path) -> None:
    clock = VirtualClock()
    (tmp_path / "events").mkdir()
    status = tmp_path / "sdp0.json"
    status.write_text(
        json.dumps({"drones": {"sd0": {"assigned": True, "mission_seq": 6, "battery_pct": 40}}})
    )
    missions = {"sd0": mission(150.0), "sd1": mission(250.0), "sd2": mission(350.0)}
    rec = Recorder()
    rec.targets = {}  # type: ignore[attr-defined]
    fr = FaultRun(faults=[], out=tmp_path, clock=clock, perimeter=load_fire("kenneth"))
    fr.sink = rec
    fr.responder = LossResponder(
        missions={k: list(v) for k, v in missions.items()},
        hover={},
        perimeter=load_fire("kenneth"),
        base_latlon=HOME,
        sd_state=lambda: {"sd0": (None, 6), "sd1": (HOME, 0), "sd2": (HOME, 0)},
        sink=rec,
        mover=rec,
        clock=clock,
    )
    launched: list[str] = []
    sr = SpareRun(
        spares=["sd9"],
        start_spare=lambda sd, duration_s: launched.append(sd) or "127.0.0.1:1",
        status_files=[status],
        fault_run=fr,
        clock=clock,
        base_latlon=HOME,
        end_fleet_s=3600.0,
        out=tmp_path,
    )
    fr.replace_failsafe = sr.replace_failsafe
    try:
        fr._on_lost(failsafe("sd0"))
        sr.tick()  # the pool's thread launches the spare and uploads
        assert launched == ["sd9"] and sr.handed_off == {"sd0": "sd9"}
        want = unflown(missions["sd0"], 6)
        assert want and survey_waypoints(rec.missions["sd9"])[0] == want
        assert sr.executor.pending() == 0  # not sent home again: its autopilot took it there
        fr.responder.wait_idle()
        assert fr.responder.results == []  # nobody re-partitioned
        assert fr.responder.causes["sd0"]["did"] == "replaced by spare sd9 (its unflown waypoints)"
        # The pool is empty now: the next failsafe's work goes to the survivors.
        fr._on_lost(failsafe("sd1"))
        fr.responder.wait_idle()
        res = fr.responder.results[-1]
        assert isinstance(res, SdReplan) and "sd1" in res.lost
        assert "sd9" in res.parts and "sd2" in res.parts and "sd1" not in res.parts
        assert fr.responder.causes["sd1"]["cause"] == "autopilot failsafe"
    finally:
        fr.responder.close()
