"""A CD cut off the network (silence, not a close) on a sped-up fleet clock, as the emulation runs it.

The emulation's heartbeat settings are fleet seconds (``SystemClock(speedup=K)``); the
beats travel through :class:`~sitl.scenarios.netcut.CutFabric` proxies. The cut CD must
be declared lost by the heartbeat rule *while the cut lasts*, and evicted once it heals.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import grpc
import pytest

from companion.fleet.election import Role
from companion.fleet.grpc_adapter import (
    FleetHeartbeatServicer,
    GrpcHeartbeatTransport,
    HeartbeatRunner,
)
from companion.fleet.heartbeat import HeartbeatConfig, PeerUnreachable, SdBeat, SdBeatReply
from companion.fleet.local import LocalEndpoint, LocalFleet
from companion.fleet.membership import CdLoss, CoordinatorNode, SdLoss, SdMonitor
from companion.store import open_store
from companion.store.base import RequestStatus, StaleOwner
from missions.clock import SystemClock, VirtualClock
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import bind, make_server
from sitl.emulate.run import EmulateConfig, run_emulation
from sitl.scenarios.netcut import CutFabric

SPEEDUP = 20.0
# The emulation's rule at speedup 20: a beat every 20 fleet s (1 s of wall time), lost after 3 misses.
CFG = HeartbeatConfig(interval_s=20.0, miss_count=3)
IDS = ["cd0", "cd1", "cd2"]


class SpedUpFleet:
    def __init__(self) -> None:
        self.clock = SystemClock(speedup=SPEEDUP)
        self.fabric = CutFabric()
        self.losses: list[CdLoss] = []
        self.servers: dict[str, grpc.Server] = {}
        self.nodes: dict[str, CoordinatorNode] = {}
        self.transports: dict[str, GrpcHeartbeatTransport] = {}
        ports: dict[str, int] = {}
        for cd in IDS:
            self.transports[cd] = GrpcHeartbeatTransport(clock=self.clock)
            node = CoordinatorNode(cd_id=cd, members=IDS, clock=self.clock, transport=self.transports[cd],
                                   load_fn=lambda: 0.0, config=CFG, on_lost=self.losses.append)
            srv = make_server(max_workers=4)
            pbg.add_CoordinatorServicer_to_server(FleetHeartbeatServicer(node), srv)  # type: ignore[no-untyped-call]
            ports[cd] = bind(srv, "127.0.0.1:0")
            srv.start()
            self.servers[cd], self.nodes[cd] = srv, node
        for src in IDS:
            self.transports[src].cd_targets = {
                dst: f"127.0.0.1:{self.fabric.route(src, dst, ('127.0.0.1', ports[dst]))}"
                for dst in IDS if dst != src}
        self.runners = [HeartbeatRunner(node=n, clock=self.clock).start() for n in self.nodes.values()]

    def wait(self, cond: Callable[[], bool], timeout_s: float) -> bool:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if cond():
                return True
            time.sleep(0.02)
        return False

    def close(self) -> None:
        for r in self.runners:
            r.stop()
        for t in self.transports.values():
            t.close()
        for s in self.servers.values():
            s.stop(0)
        self.fabric.close()


@pytest.fixture
def sped_up() -> Iterator[SpedUpFleet]:
    f = SpedUpFleet()
    yield f
    f.close()


def test_a_cut_server_is_lost_during_the_cut_on_a_sped_up_clock_and_evicted_on_heal(sped_up: SpedUpFleet) -> None:
    n, clock = sped_up.nodes, sped_up.clock
    # Every server acknowledged the client: the fleet is up.
    assert sped_up.wait(lambda: n["cd0"].has_lease() and len(n["cd0"].acks_s) == 2, 10.0)
    cut_s = 6.0 * CFG.interval_s  # 120 fleet s = 6 s of wall time: twice the rule's 3 misses
    t_cut = clock.monotonic()
    sped_up.fabric.cut("cd2")
    assert sped_up.wait(lambda: bool(sped_up.losses), (cut_s - CFG.interval_s) / SPEEDUP), \
        "the cut CD was not declared lost while it was cut off"
    (loss,) = sped_up.losses
    assert (loss.cd_id, loss.detected_by, loss.was_client) == ("cd2", "cd0", False)
    # The rule: silent for more than 3 beats, judged on the next beat (one interval, plus its timeout).
    assert CFG.timeout_s < loss.silent_for_s <= CFG.timeout_s + CFG.interval_s + CFG.beat_timeout_s + 5.0
    assert loss.detected_at_s - t_cut < cut_s
    assert n["cd0"].members == ("cd0", "cd1")
    sped_up.wait(lambda: False, max(0.0, (t_cut + cut_s - clock.monotonic()) / SPEEDUP))
    sped_up.fabric.heal("cd2")
    # Healed: the beats (either way) tell cd2 it was declared lost; it never comes back as a member.
    assert sped_up.wait(lambda: n["cd2"].role is Role.EVICTED, 4 * CFG.interval_s / SPEEDUP)
    assert n["cd0"].role is Role.CLIENT and n["cd1"].client_id == "cd0"
    assert "cd2" not in n["cd1"].members and len(sped_up.losses) == 1


@dataclass
class StallingEndpoint:
    """A CD's SD transport whose failed beat costs its whole timeout, as a stalled gRPC call does."""

    inner: LocalEndpoint
    clock: VirtualClock

    def send_sd_beat(self, sd_id: str, beat: SdBeat, *, timeout_s: float) -> SdBeatReply:
        try:
            return self.inner.send_sd_beat(sd_id, beat, timeout_s=timeout_s)
        except PeerUnreachable:
            self.clock.advance(timeout_s)
            raise


@pytest.mark.parametrize("cut", ["cd2", "cd0"])  # a server, the client
def test_a_cut_cd_reports_none_of_its_service_drones_lost_during_the_cut_or_after_heal(cut: str) -> None:
    clock = VirtualClock()
    fleet = LocalFleet(cd_ids=IDS, clock=clock, config=CFG)
    sds = [f"sd{i}" for i in range(15)]  # 5 a CD: a cut CD's SD round stalls 5 x 5 s

    def answer(sd: str) -> Callable[[SdBeat], SdBeatReply]:
        return lambda beat: SdBeatReply(sender_id=sd, position=(39.7, -121.6))

    for sd in sds:
        fleet.network.register_sd(sd, answer(sd))
    sd_losses: list[SdLoss] = []
    monitors = {cd: SdMonitor(cd_id=cd, clock=clock, config=CFG, on_lost=sd_losses.append,
                              transport=StallingEndpoint(fleet.network.endpoint(cd), clock))
                for cd in IDS}
    runners = {cd: HeartbeatRunner(node=node, clock=clock, sd_ids=lambda: sds, sd_monitor=monitors[cd])
               for cd, node in fleet.nodes.items()}

    def step(n: int) -> None:
        for _ in range(n):
            clock.advance(CFG.interval_s)
            for r in runners.values():
                r.step()

    step(3)
    assert len(monitors[cut].watched) == 5  # the cut CD beats its share
    fleet.network.partition([cut])  # alone; the other CDs and every SD still talk
    step(8)
    assert [lo.cd_id for lo in fleet.losses] == [cut]
    # The cut CD heard no SD during the cut (each beat stalled), but that is its own silence.
    assert [lo.sd_id for lo in sd_losses] == []
    assert not fleet.nodes[cut].in_contact()
    # The survivors took the cut CD's SDs over and beat all of them.
    assert {sd for cd in IDS if cd != cut for sd in monitors[cd].watched} == set(sds)
    fleet.network.heal()
    step(4)
    assert fleet.nodes[cut].role is Role.EVICTED and sd_losses == []
    # A real SD loss is still reported, by the survivor that beats it.
    fleet.network.kill("sd4")
    step(5)
    assert [(lo.sd_id, lo.reported_by != cut) for lo in sd_losses] == [("sd4", True)]


@pytest.mark.slow
def test_emulation_cut_client_is_detected_its_requests_moved_and_it_is_fenced_after_heal(tmp_path: Path) -> None:
    out = tmp_path / "em"
    # SMALL fleet, one shared SQLite store; 10 s beats (3 misses); the client cut 40 s -> 140 s.
    cfg = EmulateConfig(fire="paradise", at="07:45", fleet="small", duration_s=150.0, max_time_s=200.0,
                        speedup=10.0, ignore_energy=True, out=str(out), heartbeat_interval_s=10.0,
                        faults=["cut:client@40+100"])
    report = run_emulation(cfg)
    (fail,) = report["failures"]
    cut = fail["drone"]
    assert fail["kind"] == "cut" and cut in ("cd0", "cd1", "cd2")
    # Declared lost by the heartbeat rule while it was still cut off (3 x 10 s of silence).
    assert fail["detected_after_s"] is not None and fail["detected_after_s"] < 100.0
    assert fail["reassigned"] > 0 and fail["lost"] == 0 and report["requests"]["lost"] == 0
    fo = report["failover"]
    # Only the cut CD was reported lost: it did not report its SDs (it could not hear them) on heal.
    assert set(fo["detections"]) == {cut}
    assert fo["duplicated_rows"] == 0 and fo["moved"] == fail["reassigned"]
    assert fo["moved_not_on_one_survivor"] == 0 and fo["processed_by_more_than_one_cd"] == 0
    assert fo["moved_processed_by_other_than_owner"] == 0
    survivors = {"cd0", "cd1", "cd2"} - {cut}
    status = {c: json.loads((out / "status" / f"{c}.json").read_text()) for c in ("cd0", "cd1", "cd2")}
    assert status[cut]["fleet_role"] == "evicted"
    assert {status[c]["heartbeat_client"] for c in survivors} <= survivors
    # Fenced: every moved request sits on a survivor under a newer epoch than the one the cut CD
    # held (0), so whatever it still writes for them is refused.
    moved = {rid for c in survivors for r in status[c]["recoveries"] if r["lost_cd"] == cut for rid in r["r_ids"]}
    assert len(moved) == fail["reassigned"]
    store = open_store(f"sqlite:{out / 'store' / 'fleet.sqlite'}")
    try:
        for rid in sorted(moved):
            req = store.get(rid)
            assert req is not None and req.c_id_p in survivors and req.epoch > 0
            with pytest.raises(StaleOwner):
                store.update_progress(rid, lambda_f=req.lambda_d, t_f_s=req.t_f_s or 0.0, ind=0,
                                      status=RequestStatus.ACTIVE, epoch=0)
    finally:
        store.close()
    # The end-of-run drain found nothing held back on the live CDs.
    assert report["drain"]["complete"] and report["drain"]["buffered_left"] == 0
