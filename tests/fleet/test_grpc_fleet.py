"""The election and loss detection over real gRPC on loopback, with a real network cut."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import grpc
import pytest

from companion.fleet.election import Role
from companion.fleet.grpc_adapter import (
    FleetHeartbeatServicer,
    GrpcHeartbeatTransport,
    HeartbeatRunner,
)
from companion.fleet.heartbeat import HeartbeatConfig
from companion.fleet.membership import CdLoss, CoordinatorNode
from missions.clock import SystemClock, VirtualClock
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import bind, make_channel, make_server
from sitl.scenarios.netcut import CutFabric

CFG = HeartbeatConfig(interval_s=0.2, miss_count=3, rpc_timeout_s=0.15)
# Stepped by the test on a virtual clock: a beat's wall deadline (1 s) is far above a loaded
# host's loopback latency, and the rule's silence is judged in virtual seconds, so a busy host
# cannot turn a slow answer into a loss.
STEPPED_CFG = HeartbeatConfig(interval_s=1.0, miss_count=3, rpc_timeout_s=1.0)
IDS = ["cd0", "cd1", "cd2"]


def fixed_load(v: float) -> Callable[[], float]:
    return lambda: v


class GrpcFleet:
    """Three CDs beating over gRPC on loopback, every pair through its own cuttable proxy.

    ``speedup`` runs the fleet clock faster than the wall, as the emulation does; ``loads``
    gives each CD's fixed load (default 0, 100, 200 m).
    """

    def __init__(
        self,
        *,
        config: HeartbeatConfig = CFG,
        speedup: float = 1.0,
        loads: Callable[[str], float] = lambda cd: 100.0 * int(cd[-1]),
        stepped: bool = False,
    ) -> None:
        self.config = config
        self.clock: SystemClock | VirtualClock = (
            VirtualClock() if stepped else SystemClock(speedup=speedup)
        )
        self.fabric = CutFabric()
        self.losses: list[CdLoss] = []
        self.servers: dict[str, grpc.Server] = {}
        ports: dict[str, int] = {}
        self.nodes: dict[str, CoordinatorNode] = {}
        self.transports: dict[str, GrpcHeartbeatTransport] = {}
        for cd in IDS:
            self.transports[cd] = GrpcHeartbeatTransport(clock=self.clock)
            node = CoordinatorNode(
                cd_id=cd,
                members=IDS,
                clock=self.clock,
                transport=self.transports[cd],
                load_fn=fixed_load(loads(cd)),
                config=config,
                on_lost=self.losses.append,
            )
            srv = make_server(max_workers=4)
            pbg.add_CoordinatorServicer_to_server(FleetHeartbeatServicer(node), srv)  # type: ignore[abstract]
            ports[cd] = bind(srv, "127.0.0.1:0")
            srv.start()
            self.servers[cd], self.nodes[cd] = srv, node
        for src in IDS:  # every pair through its own cuttable proxy
            self.transports[src].cd_targets = {
                dst: f"127.0.0.1:{self.fabric.route(src, dst, ('127.0.0.1', ports[dst]))}"
                for dst in IDS
                if dst != src
            }
        self.runners = [HeartbeatRunner(node=n, clock=self.clock) for n in self.nodes.values()]
        if not stepped:
            for r in self.runners:
                r.start()

    def rounds(self, cond: Callable[[], bool], *, max_rounds: int = 20) -> int:
        """Step every node once per interval of virtual time until ``cond``; the rounds taken."""
        assert isinstance(self.clock, VirtualClock)
        for i in range(1, max_rounds + 1):
            self.clock.advance(self.config.interval_s)
            for r in self.runners:
                r.step()
            if cond():
                return i
        raise AssertionError(f"not reached in {max_rounds} rounds")

    def wait(self, cond: object, timeout_s: float = 8.0) -> bool:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if cond():  # type: ignore[operator]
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
def gfleet() -> Iterator[GrpcFleet]:
    f = GrpcFleet()
    yield f
    f.close()


@pytest.fixture
def stepped() -> Iterator[GrpcFleet]:
    f = GrpcFleet(config=STEPPED_CFG, stepped=True)
    yield f
    f.close()


def test_loads_travel_and_a_cut_client_is_replaced_then_evicted_on_heal(
    stepped: GrpcFleet,
) -> None:
    n, cfg = stepped.nodes, STEPPED_CFG
    stepped.rounds(
        lambda: n["cd2"].loads_m.get("cd1") == 100.0 and n["cd0"].loads_m.get("cd2") == 200.0
    )
    stepped.fabric.cut("cd0")  # silence, not a shutdown: cd0's sockets stay open
    taken = stepped.rounds(lambda: n["cd1"].role is Role.CLIENT and n["cd1"].has_lease())
    # Not before the rule's silence (3 beats), and within a few beats after it.
    assert cfg.miss_count <= taken <= cfg.miss_count + 3
    stepped.rounds(lambda: any(lo.cd_id == "cd0" for lo in stepped.losses))
    assert [(lo.cd_id, lo.detected_by, lo.was_client) for lo in stepped.losses] == [
        ("cd0", "cd1", True)
    ]
    assert not n["cd0"].has_lease()
    stepped.fabric.heal("cd0")
    stepped.rounds(lambda: n["cd0"].role is Role.EVICTED)
    assert n["cd1"].role is Role.CLIENT and n["cd2"].client_id == "cd1"
    assert len(stepped.losses) == 1


def test_bad_heartbeat_is_refused_with_the_field_named(gfleet: GrpcFleet) -> None:
    port = gfleet.transports["cd0"].cd_targets["cd1"]
    stub = pbg.CoordinatorStub(make_channel(port))
    with pytest.raises(grpc.RpcError) as ei:
        stub.Heartbeat(
            pb.HeartbeatRequest(sender_id="cd0", term=1, loads=[pb.CdLoad(c_id="", load_m=1)]),
            timeout=2,
        )
    assert ei.value.code() is grpc.StatusCode.INVALID_ARGUMENT
    assert "loads[0].c_id" in (ei.value.details() or "")


# The emulation's rule at speedup 20: a beat every 20 fleet s (1 s of wall time), lost after 3 misses.
SPEEDUP = 20.0
SPED_CFG = HeartbeatConfig(interval_s=20.0, miss_count=3)


@pytest.fixture
def sped_up() -> Iterator[GrpcFleet]:
    """The fleet on a sped-up clock: its settings are fleet seconds, gRPC deadlines wall seconds."""
    f = GrpcFleet(config=SPED_CFG, speedup=SPEEDUP, loads=lambda cd: 0.0)
    yield f
    f.close()


def test_a_cut_server_is_lost_during_the_cut_on_a_sped_up_clock_and_evicted_on_heal(
    sped_up: GrpcFleet,
) -> None:
    n, clock = sped_up.nodes, sped_up.clock
    # Every server acknowledged the client: the fleet is up.
    assert sped_up.wait(lambda: n["cd0"].has_lease() and len(n["cd0"].acks_s) == 2, 10.0)
    cut_s = 6.0 * SPED_CFG.interval_s  # 120 fleet s = 6 s of wall time: twice the rule's 3 misses
    t_cut = clock.monotonic()
    sped_up.fabric.cut("cd2")
    assert sped_up.wait(lambda: bool(sped_up.losses), (cut_s - SPED_CFG.interval_s) / SPEEDUP), (
        "the cut CD was not declared lost while it was cut off"
    )
    (loss,) = sped_up.losses
    assert (loss.cd_id, loss.detected_by, loss.was_client) == ("cd2", "cd0", False)
    # The rule: silent for more than 3 beats, judged on the next beat (one interval, plus its timeout).
    assert (
        SPED_CFG.timeout_s
        < loss.silent_for_s
        <= SPED_CFG.timeout_s + SPED_CFG.interval_s + SPED_CFG.beat_timeout_s + 5.0
    )
    assert loss.detected_at_s - t_cut < cut_s
    assert n["cd0"].members == ("cd0", "cd1")
    sped_up.wait(lambda: False, max(0.0, (t_cut + cut_s - clock.monotonic()) / SPEEDUP))
    sped_up.fabric.heal("cd2")
    # Healed: the beats (either way) tell cd2 it was declared lost; it never comes back as a member.
    assert sped_up.wait(lambda: n["cd2"].role is Role.EVICTED, 4 * SPED_CFG.interval_s / SPEEDUP)
    assert n["cd0"].role is Role.CLIENT and n["cd1"].client_id == "cd0"
    assert "cd2" not in n["cd1"].members and len(sped_up.losses) == 1
