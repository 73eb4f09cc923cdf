"""SD loss end to end over gRPC: CD heartbeats stop being answered -> ReportLostDrone to the real
BaseStation service -> the responder re-partitions and sends the survivors their new missions."""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

import grpc
import pytest
from replan_helpers import Recorder

from companion.fleet.heartbeat import HeartbeatConfig
from companion.fleet.membership import CdLoss
from companion.fleet.runtime import FleetMember
from companion.store.sqlite import SQLiteRequestStore
from groundstation.basestation.service import BaseStationService
from groundstation.planning.fleet_plan import FleetPlan
from groundstation.planning.planner import plan_fleet
from groundstation.replan import LossResponder, SdReplan, survey_waypoints
from missions.clock import SystemClock
from missions.fires import load_fire
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import bind, make_server


class DroneStub(pbg.ServiceDroneServicer):
    """The SD end of the heartbeat: answers with where the drone is on its mission."""

    def __init__(self, sd_id: str, pos: tuple[float, float], seq: int) -> None:
        self.sd_id, self.pos, self.seq = sd_id, pos, seq

    def Heartbeat(
        self, request: pb.SdHeartbeatRequest, context: grpc.ServicerContext
    ) -> pb.SdHeartbeatReply:
        return pb.SdHeartbeatReply(
            sd_id=self.sd_id,
            seq=request.seq,
            mission_seq=self.seq,
            position=pb.LatLon(lat_deg=self.pos[0], lon_deg=self.pos[1]),
        )


@pytest.fixture(scope="module")
def plan() -> FleetPlan:
    return plan_fleet(perimeter=load_fire("kenneth"), n_sd=6, n_cd=3, base_latlon=None)


def test_sd_and_cd_losses_reach_the_base_station_and_are_replanned(
    plan: FleetPlan, tmp_path: Path
) -> None:
    clock = SystemClock()
    servers: dict[str, grpc.Server] = {}
    stubs: dict[str, DroneStub] = {}
    targets: dict[str, str] = {}
    for k, s in enumerate(plan.sd):
        _, seqs = survey_waypoints(s.items)
        at = seqs[len(seqs) // 3 + k]  # a third of the way along, a bit more for each drone
        stubs[s.drone_id] = DroneStub(s.drone_id, (s.items[at].lat_deg, s.items[at].lon_deg), at)
        srv = make_server(max_workers=2)
        pbg.add_ServiceDroneServicer_to_server(stubs[s.drone_id], srv)
        targets[s.drone_id] = f"127.0.0.1:{bind(srv, '127.0.0.1:0')}"
        srv.start()
        servers[s.drone_id] = srv
    rec = Recorder()
    responder = LossResponder(
        missions={s.drone_id: list(s.items) for s in plan.sd},
        hover={c.drone_id: c.hover_latlon for c in plan.cd},
        perimeter=load_fire("kenneth"),
        base_latlon=plan.base_latlon,
        sd_state=lambda: {sd: (st.pos, st.seq) for sd, st in stubs.items()},
        sink=rec,
        mover=rec,
        clock=clock,
    )
    bs = BaseStationService(on_lost_drone=responder)
    bs_srv = make_server(max_workers=4)
    pbg.add_BaseStationServicer_to_server(bs, bs_srv)
    bs_port = bind(bs_srv, "127.0.0.1:0")
    bs_srv.start()
    store = SQLiteRequestStore(tmp_path / "r.db")
    member = FleetMember.build(
        cd_id="cd-0",
        peers={"cd-0": "127.0.0.1:1"},
        store=store,
        clock=clock,
        load_fn=lambda: 0.0,
        sd_targets=targets,
        config=HeartbeatConfig(interval_s=0.1, miss_count=3, rpc_timeout_s=0.08),
        base_station=f"127.0.0.1:{bs_port}",
    ).start()
    try:
        time.sleep(0.5)
        assert member.sd_monitor.watched == set(targets)  # one CD: it beats every SD
        lost = plan.sd[2].drone_id
        servers[lost].stop(0)  # the drone is gone
        t_end = time.monotonic() + 10
        while not responder.results and time.monotonic() < t_end:
            time.sleep(0.02)
        responder.wait_idle()
        assert responder.errors == []
        assert [m.drone_id for m in bs.state.lost_drones] == [lost]
        res = responder.results[0]
        assert isinstance(res, SdReplan) and res.lost == [lost]

        # Coverage: what was left of every mission (lost one included) is in exactly one new one.
        def key(p: tuple[float, float]) -> tuple[float, float]:
            return round(p[0], 7), round(p[1], 7)

        want: Counter[tuple[float, float]] = Counter()
        for s in plan.sd:
            pts, seqs = survey_waypoints(s.items)
            want.update(
                key(p) for p, q in zip(pts, seqs, strict=True) if q >= stubs[s.drone_id].seq
            )
        got = Counter(key(p) for items in rec.missions.values() for p in survey_waypoints(items)[0])
        assert got == want and sum(want.values()) > 0
        assert lost not in rec.missions and set(rec.missions) <= set(targets) - {lost}
        print(
            f"SD loss: report -> all new missions handed over {res.after_detection_s * 1e3:.0f} ms"
        )
        # A CD loss, reported the same way, moves the survivors.
        assert member.reporter is not None
        member.reporter.cd_lost(
            CdLoss(
                cd_id=plan.cd[0].drone_id,
                detected_by="cd-0",
                term=2,
                epoch=2_000_001,
                detected_at_s=clock.monotonic(),
                last_seen_s=clock.monotonic() - 1,
                was_client=True,
                survivors=(),
                loads_m={},
            )
        )
        responder.wait_idle()
        assert sorted(rec.moves) == sorted(c.drone_id for c in plan.cd[1:])
    finally:
        member.stop()
        responder.close()
        for srv in [*servers.values(), bs_srv]:
            srv.stop(0)
        store.close()
