"""The base station's drone registry over real mTLS gRPC: who may register, expiry, the peer list."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import pytest

from companion.deploy.registration import Registration
from groundstation.basestation.registry import PeerRegistry
from groundstation.basestation.service import BaseStationService
from groundstation.certs import fleet_roster, init_fleet
from missions.clock import VirtualClock
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import FleetTLS, bind, make_channel, make_server


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("certs")
    init_fleet(d, ["sd0", "cd0", "bs"])
    return d


@pytest.fixture(scope="module")
def base_station(certs: Path) -> Iterator[tuple[str, BaseStationService]]:
    svc = BaseStationService(known_drones=fleet_roster(certs))
    srv = make_server(max_workers=4)
    pbg.add_BaseStationServicer_to_server(svc, srv)
    port = bind(srv, "127.0.0.1:0", tls=FleetTLS.load(certs, "bs"))
    srv.start()
    yield f"127.0.0.1:{port}", svc
    srv.stop(0)


def _stub(target: str, tls: FleetTLS) -> Any:
    return pbg.BaseStationStub(make_channel(target, tls=tls))


def test_a_drone_registers_itself_and_is_listed_with_its_certificate(
    certs: Path, base_station: tuple[str, BaseStationService]
) -> None:
    target, _ = base_station
    health = pb.DroneHealth(ok=False, checks=[pb.HealthCheck(name="gps", status="fail")])
    reply = _stub(target, FleetTLS.load(certs, "sd0")).Register(
        pb.RegisterRequest(
            drone_id="sd0", role="sd", address="0.0.0.0:50061", ttl_s=30.0, health=health
        ),
        timeout=5,
    )
    assert reply.accepted
    mine = {e.drone_id: e for e in reply.peers.peers}["sd0"]
    # The base station put in the address it saw, and the identity it verified.
    assert mine.address == "127.0.0.1:50061"
    assert mine.cert_identity == "OU=sd,CN=sd0"
    assert not mine.health.ok and mine.health.checks[0].name == "gps"
    listed = _stub(target, FleetTLS.load(certs, "bs")).ListPeers(
        pb.ListPeersRequest(role="sd"), timeout=5
    )
    assert [e.drone_id for e in listed.peers] == ["sd0"]


@pytest.mark.parametrize(
    ("who", "drone_id", "role", "says"),
    [
        ("sd0", "cd0", "cd", "not the caller's certificate id"),  # someone else's entry
        ("sd0", "sd0", "cd", "not the role of 'sd0'"),  # a role its certificate lacks
        ("bs", "bs", "sd", "may not call Register"),  # operators read, never register
    ],
)
def test_a_drone_can_only_register_itself(
    certs: Path,
    base_station: tuple[str, BaseStationService],
    who: str,
    drone_id: str,
    role: str,
    says: str,
) -> None:
    target, svc = base_station
    with pytest.raises(grpc.RpcError) as err:
        _stub(target, FleetTLS.load(certs, who)).Register(
            pb.RegisterRequest(drone_id=drone_id, role=role, address=":1", ttl_s=5.0), timeout=5
        )
    assert err.value.code() == grpc.StatusCode.PERMISSION_DENIED
    assert says in (err.value.details() or "")
    assert all(e.drone_id != drone_id or e.role != role for e in svc.registry.entries())


def test_a_stranger_with_another_fleets_certificate_cannot_register(
    tmp_path: Path, base_station: tuple[str, BaseStationService]
) -> None:
    target, svc = base_station
    init_fleet(tmp_path, ["sd7"])  # its own CA: the base station does not trust it
    with pytest.raises(grpc.RpcError) as err:
        _stub(target, FleetTLS.load(tmp_path, "sd7")).Register(
            pb.RegisterRequest(drone_id="sd7", role="sd", address=":1", ttl_s=5.0), timeout=5
        )
    assert err.value.code() == grpc.StatusCode.UNAVAILABLE  # the TLS handshake fails
    assert "sd7" not in {e.drone_id for e in svc.registry.entries()}


def test_an_id_outside_the_roster_is_refused_and_entries_expire() -> None:
    clock = VirtualClock()
    reg = PeerRegistry(clock=clock, known_drones={"cd0": "cd", "sd0": "sd"})
    from groundstation.basestation.registry import RegistryRefused

    with pytest.raises(RegistryRefused, match="'cd9' is not a cd of this fleet"):
        reg.register(drone_id="cd9", role="cd", address="10.0.0.9:50051", ttl_s=3.0)
    with pytest.raises(RegistryRefused, match="ttl_s"):
        reg.register(drone_id="cd0", role="cd", address="10.0.0.1:50051", ttl_s=0.0)
    reg.register(drone_id="cd0", role="cd", address="10.0.0.1:50051", ttl_s=3.0)
    v = reg.version
    clock.advance(2.0)
    reg.register(drone_id="sd0", role="sd", address="10.0.0.2:50061", ttl_s=3.0)
    clock.advance(2.0)  # cd0 silent for 4 s > its 3 s
    assert [e.drone_id for e in reg.entries()] == ["sd0"]
    assert reg.version == v + 2  # sd0 joined, cd0 expired
    reg.register(drone_id="cd0", role="cd", address="10.0.0.1:50051", ttl_s=3.0)
    assert [e.drone_id for e in reg.entries()] == ["cd0", "sd0"]


def test_a_registration_renews_and_follows_the_peer_list(
    certs: Path, base_station: tuple[str, BaseStationService]
) -> None:
    """A drone's renewals keep it listed, hand it every peer that joins later, and stop."""
    target, svc = base_station
    seen: list[list[str]] = []
    reg = Registration(
        target=target,
        drone_id="sd0",
        role="sd",
        address="127.0.0.1:50061",
        interval_wall_s=0.2,
        tls=FleetTLS.load(certs, "sd0"),
        health_fn=lambda: pb.DroneHealth(ok=True),
        on_peers=lambda peers: seen.append(sorted(p.drone_id for p in peers if p.role == "cd")),
    ).start()
    try:
        assert reg.registered.wait(10)
        late = Registration(
            target=target,
            drone_id="cd0",
            role="cd",
            address="127.0.0.1:50051",
            interval_wall_s=0.2,
            tls=FleetTLS.load(certs, "cd0"),
            position_fn=lambda: (39.77, -121.57),
            min_ttl_s=0.0,  # 3 intervals: 0.6 s
        )
        assert late.register_once()  # a CD powers on after the SD
        t_end = time.monotonic() + 10
        while time.monotonic() < t_end and (not seen or seen[-1] != ["cd0"]):
            time.sleep(0.05)
        assert seen[-1] == ["cd0"]
        cd = next(p for p in reg.peers if p.drone_id == "cd0")
        assert cd.address == "127.0.0.1:50051" and cd.position == (39.77, -121.57)
        late.stop()
        # cd0 renews no more: 3 intervals later its entry is gone, and the SD's list with it.
        t_end = time.monotonic() + 10
        while time.monotonic() < t_end and seen[-1] != []:
            time.sleep(0.05)
        assert seen[-1] == []
        assert reg.renewals >= 3
    finally:
        reg.stop()
    assert svc.registry.entries(role="cd") == []


def test_a_registry_cd_beats_an_sd_that_registered_after_its_fleet_formed(tmp_path: Path) -> None:
    """The CD's fleet file comes from the registry once; SDs listed later are beaten too."""
    import json
    from types import SimpleNamespace

    from companion.deploy.joining import RegistryFleetFile
    from companion.deploy.registration import Peer
    from companion.fleet.heartbeat import HeartbeatConfig
    from companion.fleet.runtime import FleetMember
    from companion.store.memory import MemoryRequestStore
    from missions.clock import SystemClock

    class LateSd(pbg.ServiceDroneServicer):  # a service drone's Heartbeat, on real gRPC
        def Heartbeat(self, request: Any, context: Any) -> pb.SdHeartbeatReply:
            return pb.SdHeartbeatReply(
                sd_id="sd1", position=pb.LatLon(lat_deg=39.75, lon_deg=-121.6)
            )

    srv = make_server(max_workers=2)
    pbg.add_ServiceDroneServicer_to_server(LateSd(), srv)
    sd_port = bind(srv, "127.0.0.1:0")
    srv.start()
    proc = SimpleNamespace(member=None)
    fleet = RegistryFleetFile(
        path=str(tmp_path / "cd0.registry-fleet.json"), drone_id="cd0", proc=proc, settle_wall_s=0.0
    )
    cd0 = Peer("cd0", "cd", "127.0.0.1:1")
    fleet.on_peers([cd0])  # settled: the fleet so far is cd0 alone
    written = json.loads((tmp_path / "cd0.registry-fleet.json").read_text())
    assert written == {"cds": {"cd0": "127.0.0.1:1"}, "sds": {}}
    member = FleetMember.build(
        cd_id="cd0",
        peers=written["cds"],
        sd_targets=written["sds"],
        store=MemoryRequestStore(),
        clock=SystemClock(),
        load_fn=lambda: 0.0,
        config=HeartbeatConfig(interval_s=0.2),
    )
    proc.member = member
    member.start()
    try:
        fleet.on_peers([cd0, Peer("sd1", "sd", f"127.0.0.1:{sd_port}")])  # sd1 registers later
        t_end = time.monotonic() + 15
        while time.monotonic() < t_end and "sd1" not in member.sd_monitor.positions:
            time.sleep(0.05)
        assert member.sd_monitor.positions.get("sd1") == (39.75, -121.6)  # its beat answered
    finally:
        member.stop()
        srv.stop(0)
