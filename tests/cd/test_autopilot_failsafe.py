"""A battery failsafe on our SITL: the SD and the CD whose autopilots take over leave the fleet
at once, their work goes to the survivors, and nothing is lost.

Real parts: two SITL vehicles (sd0, cd1) at 5x whose packs fail (``battery`` fault: the
autopilot announces "Battery 1 is critical" and lands), the companion's MAVLink links, the
SD's frame loop and durable outbox, three CDs' fleet layers beating over gRPC (cd0 with its
real Coordinator pipeline), the BaseStation service with the loss responder, a SQLite store.
"""

from __future__ import annotations

import asyncio
import random
import threading
import time
from pathlib import Path
from typing import Any

import grpc
import pytest
from replan_helpers import Recorder
from sd_helpers import IMAGES, PERSON, dead_target

from companion.cd.coordinator import Coordinator
from companion.cd.service import CoordinatorService
from companion.fleet.bench import synthetic_request
from companion.fleet.failsafe import leave_fleet
from companion.fleet.grpc_adapter import FleetHeartbeatServicer
from companion.fleet.heartbeat import HeartbeatConfig
from companion.fleet.recovery import OPEN_STATUSES
from companion.fleet.runtime import FleetMember
from companion.mavlink.flight import MavlinkFlight, scaled_link
from companion.mavlink.takeover import HOME_MODES, TakeoverKind
from companion.sd.drone import CoordinatorPeer, ServiceDrone
from companion.sd.labelled import LabelledFrames, LabelReplayDetector, load_labelled_folder
from companion.sd.outbox import Outbox
from companion.store import open_store
from companion.store.base import RequestStatus
from groundstation.basestation.service import BaseStationService
from groundstation.replan import LossResponder, SdReplan, survey_waypoints
from missions.clock import SystemClock
from missions.fires import load_fire
from missions.geodesy import destination_deg
from missions.plan_items import cd_mission_items, sd_mission_items
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import bind, make_channel, make_server
from sitl.vehicle.vehicle_host import SitlFleet

HOME = PERSON
SPEEDUP = 5.0
CFG = HeartbeatConfig(interval_s=5.0, miss_count=3)  # fleet s: timeout 15 s
CDS = ("cd0", "cd1", "cd2")


def circle(radius_m: float, n: int = 12) -> list[tuple[float, float]]:
    return [
        destination_deg(*HOME, bearing_deg=360.0 * k / n, distance_m=radius_m) for k in range(n)
    ]


@pytest.mark.slow
def test_a_battery_failsafe_hands_the_sd_and_cd_work_to_the_survivors(
    planner_and_zones: tuple[Any, list[Any]], tmp_path: Path
) -> None:
    planner, zones = planner_and_zones
    clock = SystemClock(speedup=SPEEDUP)
    store = open_store(f"sqlite:{tmp_path / 'store.sqlite'}")
    rng = random.Random(5)
    for i in range(6):  # cd1's open requests
        store.put(
            synthetic_request(
                rng,
                owner="cd1",
                status=RequestStatus.ACTIVE if i % 2 else RequestStatus.PENDING,
                t_wall_s=1.7e9 + i,
            )
        )
    sd0_items = sd_mission_items(
        home_latlon=HOME, route_latlon=circle(150.0), alt_m=30.0, speed_mps=5.0
    )
    sd1_items = sd_mission_items(
        home_latlon=HOME, route_latlon=circle(300.0), alt_m=30.0, speed_mps=5.0
    )
    hover = {
        cd: destination_deg(*HOME, bearing_deg=120.0 * k, distance_m=300.0)
        for k, cd in enumerate(CDS)
    }
    rec = Recorder()
    servers: list[grpc.Server] = []
    flights: dict[str, MavlinkFlight] = {}
    members: dict[str, FleetMember] = {}
    sd: ServiceDrone | None = None
    loop: threading.Thread | None = None
    cd0: Coordinator | None = None
    with SitlFleet(instances=2, home=HOME, clock=clock, base_port=0, ekf_settle_s=4.0) as sitl:
        try:
            link = scaled_link(speedup=SPEEDUP, stream_rate_hz=2.0, link_timeout_s=600.0)
            flights = {
                n: MavlinkFlight(sitl.vehicles[i].url, clock=clock, link=link)
                for i, n in enumerate(("sd0", "cd1"))
            }

            def sd_state() -> dict[str, Any]:
                tel = flights["sd0"].telemetry()
                return {
                    "sd0": (None, None)
                    if tel is None
                    else ((tel.lat_deg, tel.lon_deg), tel.mission_seq),
                    "sd1": (HOME, 0),
                }

            responder = LossResponder(
                missions={"sd0": list(sd0_items), "sd1": list(sd1_items)},
                hover=dict(hover),
                perimeter=load_fire("paradise", at="08:30"),
                base_latlon=HOME,
                sd_state=sd_state,
                sink=rec,
                mover=rec,
                clock=clock,
            )
            bs = BaseStationService(on_lost_drone=responder)
            bs_srv = make_server(max_workers=4)
            pbg.add_BaseStationServicer_to_server(bs, bs_srv)  # type: ignore[no-untyped-call]
            bs_target = f"127.0.0.1:{bind(bs_srv, '127.0.0.1:0')}"
            bs_srv.start()
            servers.append(bs_srv)
            # Three CDs beating over gRPC; cd0 (the client) runs the real pipeline.
            cd_srv = {cd: make_server(max_workers=8) for cd in CDS}
            targets = {cd: f"127.0.0.1:{bind(s, '127.0.0.1:0')}" for cd, s in cd_srv.items()}
            cd0 = Coordinator(
                c_id="cd0", planner=planner, store=store, clock=clock, safe_zones=zones
            )
            for cd in CDS:
                members[cd] = FleetMember.build(
                    cd_id=cd,
                    peers=targets,
                    store=store,
                    clock=clock,
                    load_fn=lambda: 0.0,
                    config=CFG,
                    base_station=bs_target,
                )
                svc: Any = (
                    members[cd].attach(CoordinatorService(cd0))
                    if cd == "cd0"
                    else FleetHeartbeatServicer(members[cd].node)
                )
                pbg.add_CoordinatorServicer_to_server(svc, cd_srv[cd])
                cd_srv[cd].start()
                servers.append(cd_srv[cd])
            cd0.start(tracker=False)
            for m in members.values():
                m.start()
            # The SD: detections made while no CD answered wait in its outbox.
            sd = ServiceDrone(
                sd_id="sd0",
                flight=flights["sd0"],
                frames=LabelledFrames(
                    images=load_labelled_folder(IMAGES), clock=clock, duration_s=600.0
                ),
                detector=LabelReplayDetector(),
                clock=clock,
                coordinators=[CoordinatorPeer("cdX", dead_target(), *HOME)],
                base_station=bs_target,
                outbox=Outbox(path=tmp_path / "sd0.outbox.sqlite", sd_id="sd0", clock=clock),
                submit_timeout_s=2.0,
            )
            for i in range(3):
                sd.outbox.add(
                    t_d_s=clock.wall(),
                    lat_deg=HOME[0] + 2e-4 * i,
                    lon_deg=HOME[1],
                    conf=0.9,
                    detector="x",
                )
            flights["sd0"].fly(sd0_items, speed_mps=5.0)
            flights["cd1"].fly(
                cd_mission_items(
                    home_latlon=HOME, hover_latlon=hover["cd1"], alt_m=40.0, speed_mps=10.0
                ),
                speed_mps=10.0,
            )
            for f in flights.values():
                f.wait_airborne(120.0)
            loop = threading.Thread(target=sd.run, kwargs={"duration_s": 3600.0}, daemon=True)
            loop.start()
            clock.sleep(15.0)  # surveying: frames taken
            assert sd.stats.frames > 0 and sd.takeover is None
            assert flights["cd1"].takeover() is None and flights["sd0"].takeover() is None
            assert members["cd0"].node.members == CDS

            t_fault = clock.monotonic()
            sitl.inject(0, "battery", remaining_pct=0.0)
            sitl.inject(1, "battery", remaining_pct=0.0)
            left = None
            frames_at = None
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline:
                if sd.check_autopilot() is not None:
                    frames_at = sd.stats.frames
                    # A CD answers again: what the SD detected before still goes out.
                    sd.set_coordinators([CoordinatorPeer("cd0", targets["cd0"], *HOME)])
                t = flights["cd1"].takeover()
                if t is not None and left is None:
                    left = leave_fleet(
                        members["cd1"],
                        reason=t.describe(),
                        clock=clock,
                        base_station=pbg.BaseStationStub(make_channel(bs_target)),
                    )
                done = (
                    sd.takeover is not None
                    and left is not None
                    and "cd1" not in members["cd0"].node.members
                    and {"sd0", "cd1"} <= set(responder.causes)
                    and sd.outbox.counts().pending == 0
                )
                if done:
                    break
                time.sleep(0.1)
            responder.wait_idle()
            assert responder.errors == []
            # The SD: a failsafe, seen within a few heartbeat intervals of the fault; survey stopped.
            tk = sd.takeover
            assert tk is not None and tk.kind is TakeoverKind.FAILSAFE and tk.mode in HOME_MODES
            assert tk.text is not None and tk.text.startswith("Battery 1 is")
            sd_cause = responder.causes["sd0"]
            assert sd_cause["cause"] == "autopilot failsafe"
            sd_after = sd_cause["reported_s"] - t_fault
            assert sd_after < 2 * CFG.interval_s, sd_after
            assert frames_at is not None and sd.stats.frames <= frames_at + 1
            # Its unflown waypoints are sd1's now, each once.
            res = next(r for r in responder.results if isinstance(r, SdReplan))
            assert res.lost == ["sd0"] and "sd1" in rec.missions and "sd0" not in rec.missions
            unflown_sd0 = {(round(a, 7), round(b, 7)) for a, b in res.before.get("sd0", [])}
            got = {(round(a, 7), round(b, 7)) for a, b in survey_waypoints(rec.missions["sd1"])[0]}
            assert unflown_sd0 and unflown_sd0 <= got
            # The outbox: every detection made before the failsafe acknowledged and stored.
            counts = sd.outbox.counts()
            assert (counts.pending, counts.acked) == (0, counts.made) and counts.made >= 3
            stored = {r.r_id for r in store.list() if r.s_id == "sd0"}
            assert set(sd.outbox.acked_r_ids()) <= stored
            # The CD: off the view within an interval or two, its requests on the survivors.
            assert left is not None and left.reported and not left.was_client
            loss = next(lo for lo in members["cd0"].node.losses if lo.cd_id == "cd1")
            assert loss.leaving and loss.detected_at_s - t_fault < 3 * CFG.interval_s
            assert members["cd0"].node.members == ("cd0", "cd2")
            open_rows = store.list(statuses=list(OPEN_STATUSES))
            assert {r.c_id_p for r in open_rows if r.s_id != "sd0"} <= {"cd0", "cd2"}
            assert sum(1 for r in open_rows if r.s_id != "sd0") == 6  # none lost
            assert responder.causes["cd1"]["cause"] == "autopilot failsafe"
            assert set(rec.moves) == {"cd0", "cd2"}  # hover points re-planned for the survivors
            print(
                f"failsafe -> SD reported {sd_after:.1f} fleet s, CD dropped "
                f"{loss.detected_at_s - t_fault:.1f} fleet s after the fault"
            )
        finally:
            if sd is not None:
                sd.stop()
            if loop is not None:
                loop.join(10)
            for m in members.values():
                m.stop()
            if cd0 is not None:
                cd0.stop()
            for s in servers:
                s.stop(0)
            if sd is not None:
                sd.close()
            for f in flights.values():
                f.close()
            store.close()
            asyncio.set_event_loop(None)
