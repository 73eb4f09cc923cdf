"""A spare started mid-run joins the CDs' heartbeat list, so a later loss of it is detected.

Real parts: the emulation's fleet file rewrite (``sitl.emulate.spares.join_fleet_files``), a CD's fleet layer
(``FleetMember`` with ``FleetFileFollower``, as ``companion.cd.runtime`` runs it) beating over
gRPC, and the BaseStation service that receives the loss report.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import grpc

from companion.fleet.heartbeat import HeartbeatConfig
from companion.fleet.runtime import FleetFileFollower, FleetMember
from companion.store.sqlite import SQLiteRequestStore
from groundstation.basestation.service import BaseStationService
from missions.clock import SystemClock
from missions.fires import load_fire
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import bind, make_server
from sitl.emulate.fault_run import FaultRun
from sitl.emulate.spares import join_fleet_files


class Drone(pbg.ServiceDroneServicer):
    """An SD's heartbeat answer (the part of ``ServiceDroneService`` a CD beats)."""

    def __init__(self, sd_id: str) -> None:
        self.sd_id = sd_id

    def Heartbeat(
        self, request: pb.SdHeartbeatRequest, context: grpc.ServicerContext
    ) -> pb.SdHeartbeatReply:
        return pb.SdHeartbeatReply(sd_id=self.sd_id, seq=request.seq, battery_pct=-1.0)


def serve_sd(sd_id: str) -> tuple[grpc.Server, str]:
    srv = make_server(max_workers=2)
    pbg.add_ServiceDroneServicer_to_server(Drone(sd_id), srv)  # type: ignore[no-untyped-call]
    target = f"127.0.0.1:{bind(srv, '127.0.0.1:0')}"
    srv.start()
    return srv, target


def test_a_spare_started_mid_run_is_beaten_and_its_loss_detected(tmp_path: Path) -> None:
    clock = SystemClock()
    (tmp_path / "status").mkdir()
    fr = FaultRun(faults=[], out=tmp_path, clock=clock, perimeter=load_fire("kenneth"))
    sd0, t0 = serve_sd("sd0")
    path = tmp_path / "status" / "fleet-cd0.json"
    fr.write_fleet_file(path, cd="cd0", cds={"cd0": "127.0.0.1:1"}, sds={"sd0": t0})
    bs = BaseStationService()
    bs_srv = make_server(max_workers=4)
    pbg.add_BaseStationServicer_to_server(bs, bs_srv)  # type: ignore[no-untyped-call]
    bs_target = f"127.0.0.1:{bind(bs_srv, '127.0.0.1:0')}"
    bs_srv.start()
    store = SQLiteRequestStore(tmp_path / "r.db")
    member = FleetMember.build(
        cd_id="cd0",
        peers={"cd0": "127.0.0.1:1"},
        store=store,
        clock=clock,
        load_fn=lambda: 0.0,
        sd_targets=json.loads(path.read_text())["sds"],
        config=HeartbeatConfig(interval_s=0.1, miss_count=3, rpc_timeout_s=0.08),
        base_station=bs_target,
    ).start()
    follower = FleetFileFollower(path=path, member=member)
    spare = None
    try:
        assert follower.poll() == []  # unchanged
        spare, t_spare = serve_sd("sd10")
        time.sleep(0.01)  # a new mtime, even on a coarse file system clock
        assert join_fleet_files(out=tmp_path, drone="sd10", target=t_spare, route=fr.route) == [
            path
        ]
        assert follower.poll() == ["sd10"]
        t_end = time.monotonic() + 5
        while "sd10" not in member.sd_monitor.watched and time.monotonic() < t_end:
            time.sleep(0.02)
        assert member.sd_monitor.watched == {"sd0", "sd10"}
        spare.stop(0)  # the spare is gone later in the run
        t_end = time.monotonic() + 10
        while not bs.state.lost_drones and time.monotonic() < t_end:
            time.sleep(0.02)
        assert [m.drone_id for m in bs.state.lost_drones] == ["sd10"]
        assert bs.state.lost_drones[0].cause == pb.LOSS_CAUSE_MISSED_HEARTBEATS
    finally:
        member.stop()
        for s in (sd0, bs_srv, spare):
            if s is not None:
                s.stop(0)
        store.close()
