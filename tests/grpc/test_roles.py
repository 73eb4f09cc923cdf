"""Roles that are enforced: each RPC against the role table, ids tied to the caller's certificate."""

from __future__ import annotations

import datetime as dt
import logging
from pathlib import Path

import grpc
import pytest
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID
from grpc_servers import base_station_server, coordinator_server, coordinator_stub, submit_msg

from groundstation.certs import CertError, fleet_roster, init_fleet, role_of
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.roles import ROLE_TABLE, caller_from_pem
from missions.proto.rpc import FleetTLS, make_channel

ALL_METHODS = {
    f"/{s.full_name}/{m.name}" for s in pb.DESCRIPTOR.services_by_name.values() for m in s.methods
}


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("fleet")
    init_fleet(d, ["cd0", "cd1", "sd0", "sd1", "bs"])
    return d


def tls(certs: Path, name: str) -> FleetTLS:
    return FleetTLS.load(certs, name)


def test_certificates_carry_role_and_id(certs: Path) -> None:
    got = caller_from_pem((certs / "sd1.pem").read_bytes())
    assert (got.role, got.id) == ("sd", "sd1")
    assert fleet_roster(certs) == {"cd0": "cd", "cd1": "cd", "sd0": "sd", "sd1": "sd", "bs": "bs"}
    assert role_of("cd:alpha") == ("cd", "alpha")
    with pytest.raises(CertError, match="cannot tell the fleet role"):
        role_of("drone7")
    with pytest.raises(CertError, match="not one of"):
        role_of("pilot:x")


def test_every_rpc_is_in_the_role_table() -> None:
    assert set(ROLE_TABLE) == ALL_METHODS


def test_an_sd_cannot_replace_the_perimeter_or_move_requests(
    certs: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    calls: list[str] = []

    def on_perimeter(req: pb.UpdatePerimeterRequest) -> str:
        calls.append(req.version_id)
        return "taken"

    with coordinator_server(tmp_path, tls=tls(certs, "cd0"), on_perimeter=on_perimeter) as (
        target,
        svc,
        _,
    ):
        sd = coordinator_stub(target, tls(certs, "sd0"))
        r = sd.SubmitRequest(submit_msg("sd0"), timeout=10)
        caplog.set_level(logging.WARNING, logger="missions.proto.rpc")
        with pytest.raises(grpc.RpcError) as e1:
            sd.UpdatePerimeter(
                pb.UpdatePerimeterRequest(version_id="evil", geojson="{}"), timeout=5
            )
        assert e1.value.code() is grpc.StatusCode.PERMISSION_DENIED
        assert "only a base station" in (e1.value.details() or "")
        with pytest.raises(grpc.RpcError) as e2:
            sd.Reassign(
                pb.ReassignRequest(from_c_id="cd1", to_c_id="cd0", r_ids=[r.r_id], epoch=9),
                timeout=5,
            )
        assert e2.value.code() is grpc.StatusCode.PERMISSION_DENIED
        assert calls == [] and svc.cd.store.get(r.r_id).epoch == 0  # type: ignore[union-attr]
        assert any("refused" in m and "UpdatePerimeter" in m for m in caplog.messages)
        # The base station may.
        bs = coordinator_stub(target, tls(certs, "bs"))
        ack = bs.UpdatePerimeter(
            pb.UpdatePerimeterRequest(version_id="v2", geojson="{}"), timeout=5
        )
        assert ack.ok and calls == ["v2"]


def test_an_sd_submits_only_as_itself(certs: Path, tmp_path: Path) -> None:
    with coordinator_server(tmp_path, tls=tls(certs, "cd0")) as (target, svc, _):
        sd0 = coordinator_stub(target, tls(certs, "sd0"))
        with pytest.raises(grpc.RpcError) as e:
            sd0.SubmitRequest(submit_msg("sd1"), timeout=5)
        assert e.value.code() is grpc.StatusCode.PERMISSION_DENIED
        assert "'sd1' is not the caller's certificate id 'sd0'" in (e.value.details() or "")
        r = sd0.SubmitRequest(submit_msg(""), timeout=5)  # an empty id is the caller's
        assert svc.cd.store.get(r.r_id).s_id == "sd0"  # type: ignore[union-attr]
        assert len(svc.cd.store.list()) == 1
        cd1 = coordinator_stub(target, tls(certs, "cd1"))
        with pytest.raises(grpc.RpcError) as e2:
            cd1.SubmitRequest(submit_msg("cd1", detection_id="x"), timeout=5)
        assert e2.value.code() is grpc.StatusCode.PERMISSION_DENIED
        assert len(cd1.ListRequests(pb.ListRequestsRequest(), timeout=5).requests) == 1


def test_base_station_calls_are_checked(certs: Path) -> None:
    with base_station_server(tls=tls(certs, "bs"), known_drones=fleet_roster(certs)) as (
        target,
        svc,
    ):
        with make_channel(target, tls=tls(certs, "sd0")) as ch:
            with pytest.raises(grpc.RpcError) as e:
                pbg.BaseStationStub(ch).ReportLostDrone(
                    pb.LostDrone(drone_id="cd1", role="cd", reported_by="sd0"), timeout=5
                )
            assert e.value.code() is grpc.StatusCode.PERMISSION_DENIED
        with make_channel(target, tls=tls(certs, "cd0")) as ch:
            stub = pbg.BaseStationStub(ch)
            with pytest.raises(grpc.RpcError) as e2:
                stub.ReportLostDrone(
                    pb.LostDrone(drone_id="cd1", role="cd", reported_by="cd1"), timeout=5
                )
            assert e2.value.code() is grpc.StatusCode.PERMISSION_DENIED
            ack = stub.ReportLostDrone(pb.LostDrone(drone_id="cd1", role="cd"), timeout=5)
            assert ack.ok and svc.state.lost_drones[0].reported_by == "cd0"
        # An SD reports itself, and only its autopilot's failsafe.
        with make_channel(target, tls=tls(certs, "sd0")) as ch:
            stub = pbg.BaseStationStub(ch)  # type: ignore[no-untyped-call]
            for bad in (
                pb.LostDrone(drone_id="sd1", role="sd", cause=pb.LOSS_CAUSE_AUTOPILOT_FAILSAFE),
                pb.LostDrone(drone_id="sd0", role="sd", cause=pb.LOSS_CAUSE_MISSED_HEARTBEATS),
            ):
                with pytest.raises(grpc.RpcError) as e3:
                    stub.ReportLostDrone(bad, timeout=5)
                assert e3.value.code() is grpc.StatusCode.PERMISSION_DENIED
            ack = stub.ReportLostDrone(
                pb.LostDrone(drone_id="sd0", role="sd", cause=pb.LOSS_CAUSE_AUTOPILOT_FAILSAFE),
                timeout=5,
            )
            assert ack.ok and svc.state.lost_drones[-1].reported_by == "sd0"


def _roleless_cert(certs: Path, out: Path) -> FleetTLS:
    """A certificate signed by the fleet CA the old way: no OU role."""
    ca_key = serialization.load_pem_private_key((certs / "ca.key").read_bytes(), None)
    ca = x509.load_pem_x509_certificate((certs / "ca.pem").read_bytes())
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "sd0")]))
        .issuer_name(ca.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=1))
        .add_extension(x509.SubjectAlternativeName([x509.DNSName("localhost")]), critical=False)
        .sign(ca_key, hashes.SHA256())  # type: ignore[arg-type]
    )
    return FleetTLS(
        name="sd0",
        ca_pem=(certs / "ca.pem").read_bytes(),
        cert_pem=cert.public_bytes(serialization.Encoding.PEM),
        key_pem=key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        ),
    )


def test_a_certificate_without_a_role_is_refused(certs: Path, tmp_path: Path) -> None:
    with coordinator_server(tmp_path, tls=tls(certs, "cd0")) as (target, svc, _):
        stub = coordinator_stub(target, _roleless_cert(certs, tmp_path))
        with pytest.raises(grpc.RpcError) as e:
            stub.SubmitRequest(submit_msg("sd0"), timeout=5)
        assert e.value.code() is grpc.StatusCode.PERMISSION_DENIED
        assert "names no fleet role" in (e.value.details() or "")
        assert svc.cd.store.list() == []
