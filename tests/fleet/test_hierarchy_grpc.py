"""Hierarchical heartbeats over real gRPC on loopback: a leader forwards inside its handler."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import pytest

from companion.fleet.election import Role
from companion.fleet.grpc_adapter import FleetHeartbeatServicer, GrpcHeartbeatTransport
from companion.fleet.heartbeat import Beat, BeatReply, HeartbeatConfig, PeerUnreachable
from companion.fleet.hierarchy import plan_groups
from companion.fleet.membership import CdLoss, CoordinatorNode
from companion.fleet.runtime import HIERARCHY_FROM_CDS, FleetMember
from companion.store.sqlite import SQLiteRequestStore
from missions.clock import VirtualClock
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import bind, make_server

# Stepped on a virtual clock; 1 s wall deadlines, far above loopback latency on a loaded host.
CFG = HeartbeatConfig(interval_s=4.0, miss_count=3, rpc_timeout_s=4.0)
IDS = [f"cd{i}" for i in range(7)]


class Recording(GrpcHeartbeatTransport):
    """Remembers whom this node beat."""

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.sent: list[str] = []

    def send_beats(
        self, peers: list[str], beat: Beat, *, timeout_s: float
    ) -> dict[str, BeatReply | PeerUnreachable]:
        self.sent.extend(peers)
        return super().send_beats(peers, beat, timeout_s=timeout_s)


class Fleet:
    def __init__(self) -> None:
        self.clock = VirtualClock()
        self.losses: list[CdLoss] = []
        self.nodes: dict[str, CoordinatorNode] = {}
        self.transports: dict[str, Recording] = {}
        self.servers: dict[str, grpc.Server] = {}
        ports = {}
        for cd in IDS:
            t = Recording(clock=self.clock)
            node = CoordinatorNode(
                cd_id=cd,
                members=IDS,
                clock=self.clock,
                transport=t,
                load_fn=lambda cd=cd: 10.0 * int(cd[2:]),
                config=CFG,
                on_lost=self.losses.append,
                group_size=2,
            )
            srv = make_server(max_workers=4)
            pbg.add_CoordinatorServicer_to_server(FleetHeartbeatServicer(node), srv)  # type: ignore[abstract]
            ports[cd] = bind(srv, "127.0.0.1:0")
            srv.start()
            self.nodes[cd], self.transports[cd], self.servers[cd] = node, t, srv
        for cd, t in self.transports.items():
            t.cd_targets = {p: f"127.0.0.1:{ports[p]}" for p in IDS if p != cd}
        self.dead: set[str] = set()

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.clock.advance(CFG.interval_s)
            for cd, node in self.nodes.items():
                if cd not in self.dead:
                    node.tick()

    def kill(self, cd: str) -> None:
        self.dead.add(cd)
        self.servers[cd].stop(0)

    def close(self) -> None:
        for t in self.transports.values():
            t.close()
        for s in self.servers.values():
            s.stop(0)


@pytest.fixture
def fleet() -> Iterator[Fleet]:
    f = Fleet()
    yield f
    f.close()


def test_over_grpc_the_client_beats_the_leaders_and_a_dead_leader_is_lost_alone(
    fleet: Fleet,
) -> None:
    fleet.step(3)
    client = fleet.nodes["cd0"]
    assert client.role is Role.CLIENT and client.has_lease()
    leaders = plan_groups(view=IDS, client="cd0", group_size=2)
    assert set(fleet.transports["cd0"].sent) == set(leaders)  # cd1, cd3, cd5
    assert all(fleet.nodes[cd].in_contact() for cd in IDS)
    # Loads came back through the leaders' relayed answers.
    assert client.loads_m == {cd: 10.0 * int(cd[2:]) for cd in IDS}
    fleet.kill("cd3")  # leads cd3, cd4
    fleet.step(6)
    assert [lo.cd_id for lo in fleet.losses] == ["cd3"]
    assert fleet.nodes["cd4"].in_contact() and fleet.nodes["cd4"].client_id == "cd0"
    assert "cd3" not in fleet.nodes["cd4"].members


def test_a_fleet_member_beats_hierarchically_from_16_cds_on(tmp_path: Path) -> None:
    store = SQLiteRequestStore(tmp_path / "r.db")
    try:
        for n, want in ((8, None), (HIERARCHY_FROM_CDS, 4), (80, 9)):
            member = FleetMember.build(
                cd_id="cd0",
                peers={f"cd{i}": f"127.0.0.1:{1 + i}" for i in range(n)},
                store=store,
                clock=VirtualClock(),
                load_fn=lambda: 0.0,
            )
            assert member.node.group_size == want, n
            member.transport.close()
    finally:
        store.close()
