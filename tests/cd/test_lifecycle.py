"""A request's life PENDING → ACTIVE → PROCESSED through real gRPC on loopback.

Real parts: the fast planner on the Paradise 2 km OSM graph (Camp Fire, 08:30
perimeter), a real SQLite store, the Coordinator and BaseStation services on
loopback ports. The clock is virtual so the guided walk is stepped exactly.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import pytest

from companion.cd.coordinator import Coordinator
from companion.cd.dedup import Deduplicator
from companion.cd.events import EventLog
from companion.cd.latency import LATENCIES, latencies_ms
from companion.cd.service import CoordinatorService, GrpcBaseStation, request_from_pb
from companion.escape import SafeZone
from companion.escape.modes import FOOT_SPEED_MPS
from companion.store import open_store
from companion.store.base import Request, RequestStatus
from groundstation.basestation.service import BaseStationService
from missions.clock import VirtualClock
from missions.geodesy import haversine_m, path_length_m
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import bind, make_channel, make_server

PERSON = (39.7596, -121.6219)  # central Paradise, outside the 08:30 perimeter
FAR_AWAY = (39.70, -121.45)  # off the 2 km map: no route from there


class Fleet:
    def __init__(
        self, cd: Coordinator, cd_target: str, bs: BaseStationService, servers: list[grpc.Server]
    ):
        self.cd = cd
        self.target = cd_target
        self.bs = bs
        self.servers = servers
        self.channel = make_channel(cd_target)
        self.stub = pbg.CoordinatorStub(self.channel)


@pytest.fixture
def fleet(planner_and_zones: tuple[Any, list[SafeZone]], tmp_path: Path) -> Iterator[Fleet]:
    planner, zones = planner_and_zones
    bs = BaseStationService()
    bs_server = make_server(max_workers=2)
    pbg.add_BaseStationServicer_to_server(bs, bs_server)
    bs_port = bind(bs_server, "127.0.0.1:0")
    bs_server.start()
    clock = VirtualClock(start_s=0.0, wall_offset_s=1.7e9)
    store = open_store(f"sqlite:{tmp_path / 'cd0.sqlite'}")
    cd = Coordinator(
        c_id="cd0",
        planner=planner,
        store=store,
        clock=clock,
        safe_zones=zones,
        base_station=GrpcBaseStation(f"127.0.0.1:{bs_port}", c_id="cd0"),
        dedup=Deduplicator(radius_m=5.0, window_s=120.0),
        events=EventLog(tmp_path / "cd0.jsonl"),
    )
    server = make_server(max_workers=4)
    pbg.add_CoordinatorServicer_to_server(CoordinatorService(cd), server)
    port = bind(server, "127.0.0.1:0")
    server.start()
    f = Fleet(cd, f"127.0.0.1:{port}", bs, [server, bs_server])
    yield f
    f.channel.close()
    cd.stop()
    for s in f.servers:
        s.stop(0)
    store.close()


def submit(
    f: Fleet, lat: float, lon: float, *, s_id: str = "sd0", det: str = ""
) -> pb.SubmitRequestReply:
    stamps = pb.Stamps()
    stamps.mono_s["detected"] = time.monotonic()
    stamps.wall_s["detected"] = time.time()
    stamps.mono_s["sent"] = time.monotonic()
    reply: pb.SubmitRequestReply = f.stub.SubmitRequest(
        pb.SubmitRequestRequest(
            s_id=s_id,
            t_d_s=f.cd.clock.wall(),
            location=pb.LatLon(lat_deg=lat, lon_deg=lon),
            detection_id=det,
            stamps=stamps,
        ),
        timeout=10,
    )
    return reply


def wait_idle(cd: Coordinator, timeout_s: float = 10.0) -> None:
    t0 = time.monotonic()
    while not cd.idle():
        assert time.monotonic() - t0 < timeout_s, "pipeline did not drain"
        time.sleep(0.01)


def test_a_request_goes_pending_active_processed(fleet: Fleet) -> None:
    reply = submit(fleet, *PERSON)
    assert not reply.duplicate and reply.c_id_e == "cd0"
    # Answered once routed and stored: ACTIVE in the store before any worker thread runs.
    rec = fleet.stub.GetRequest(pb.GetRequestRequest(r_id=reply.r_id), timeout=5)
    assert rec.status == pb.ACTIVE and rec.s_id == "sd0"
    assert fleet.cd.idle()
    req = fleet.cd.store.get(reply.r_id)
    assert req is not None and req.status is RequestStatus.ACTIVE
    # The paper's tuple is filled in.
    assert req.c_id_e == req.c_id_p == "cd0" and req.s_id == "sd0"
    assert req.t_e_s is not None and req.t_e_s >= req.t_d_s
    assert len(req.lambda_s) == 4 and req.safe_zone_id is not None
    assert haversine_m(*req.lambda_esc[0], *PERSON) < 200.0  # starts by the person
    zone = next(z for z in fleet.cd.safe_zones if z.id == req.safe_zone_id)
    assert haversine_m(*req.lambda_esc[-1], zone.lat_deg, zone.lon_deg) < 50.0  # ends at the zone
    walk_m = path_length_m(req.lambda_esc)
    assert walk_m == pytest.approx(req.len_m, rel=0.02)
    load_m, n = fleet.cd.load()
    assert n == 1 and load_m == pytest.approx(req.len_m)
    # Every stage was stamped.
    stored = next(e for e in _events(fleet) if e["kind"] == "stored")
    assert set(stored["latency_ms"]) == set(LATENCIES)
    assert all(v >= 0 for v in stored["latency_ms"].values())
    # The guided trip on foot: 13.5 m per 10 s round (1.35 m/s), PROCESSED on the round that reaches the zone.
    expected_rounds = math.ceil(walk_m / (FOOT_SPEED_MPS * 10.0))
    rounds = 0
    while True:
        fleet.cd.clock.advance(10.0)  # type: ignore[attr-defined]
        assert fleet.cd.track_once() == 1
        rounds += 1
        got = fleet.cd.store.get(reply.r_id)
        assert got is not None
        if got.status is RequestStatus.PROCESSED:
            break
        assert rounds < expected_rounds + 2
    assert rounds == expected_rounds
    assert got.lambda_f == pytest.approx(req.lambda_esc[-1])
    assert got.ind == len(req.lambda_esc)
    assert fleet.cd.load() == (0.0, 0)
    over_grpc = request_from_pb(
        fleet.stub.GetRequest(pb.GetRequestRequest(r_id=reply.r_id), timeout=5)
    )
    assert over_grpc.status is RequestStatus.PROCESSED


def test_the_tracker_walks_only_its_own_requests(fleet: Fleet) -> None:
    other = Request(
        r_id=Request.new_id(),
        t_d_s=1.7e9,
        lambda_d=PERSON,
        s_id="sd3",
        c_id_e="cd1",
        c_id_p="cd1",
        status=RequestStatus.ACTIVE,
        t_e_s=1.7e9,
        lambda_esc=[PERSON, (PERSON[0] + 0.01, PERSON[1])],
        lambda_f=PERSON,
        t_f_s=1.7e9,
        len_m=1112.0,
    )
    fleet.cd.store.put(other)
    fleet.cd.start(tracker=False)
    reply = submit(fleet, *PERSON)
    wait_idle(fleet.cd)
    fleet.cd.clock.advance(10.0)  # type: ignore[attr-defined]
    assert fleet.cd.track_once() == 1
    untouched = fleet.cd.store.get(other.r_id)
    assert untouched is not None and untouched.lambda_f == PERSON and untouched.t_f_s == 1.7e9
    mine = fleet.cd.store.get(reply.r_id)
    assert mine is not None and mine.t_f_s is not None and mine.lambda_f != mine.lambda_esc[0]


def test_the_same_person_seen_twice_is_one_request(fleet: Fleet) -> None:
    fleet.cd.start(tracker=False)
    a = submit(fleet, *PERSON, s_id="sd0")
    b = submit(fleet, PERSON[0] + 0.00002, PERSON[1], s_id="sd1")  # 2.2 m away, another SD
    c = submit(fleet, PERSON[0] + 0.0005, PERSON[1], s_id="sd1")  # 56 m away: someone else
    assert b.duplicate and b.r_id == a.r_id
    assert not c.duplicate and c.r_id != a.r_id
    wait_idle(fleet.cd)
    assert {r.r_id for r in fleet.cd.store.list()} == {a.r_id, c.r_id}


def test_no_route_goes_to_the_base_station(fleet: Fleet) -> None:
    fleet.cd.start(tracker=False)
    reply = submit(fleet, *FAR_AWAY)
    wait_idle(fleet.cd)
    assert [r.r_id for r in fleet.bs.state.no_route] == [reply.r_id]
    report = fleet.bs.state.no_route[0]
    assert report.c_id == "cd0" and report.location.lat_deg == pytest.approx(FAR_AWAY[0])
    kept = fleet.cd.store.get(reply.r_id)
    assert kept is not None and kept.status is RequestStatus.PENDING  # nothing accepted is lost
    assert fleet.cd.stats.no_route == 1


def test_bad_submissions_name_the_field(fleet: Fleet) -> None:
    cases = [
        (
            pb.SubmitRequestRequest(
                s_id="", t_d_s=1.7e9, location=pb.LatLon(lat_deg=39.7, lon_deg=-121.6)
            ),
            "s_id",
        ),
        (pb.SubmitRequestRequest(s_id="sd0", t_d_s=1.7e9), "location"),
        (
            pb.SubmitRequestRequest(
                s_id="sd0", t_d_s=1.7e9, location=pb.LatLon(lat_deg=95, lon_deg=-121.6)
            ),
            "location.lat_deg",
        ),
        (
            pb.SubmitRequestRequest(
                s_id="sd0", t_d_s=-1, location=pb.LatLon(lat_deg=39.7, lon_deg=-121.6)
            ),
            "t_d_s",
        ),
    ]
    for msg, field_name in cases:
        with pytest.raises(grpc.RpcError) as err:
            fleet.stub.SubmitRequest(msg, timeout=5)
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert (err.value.details() or "").startswith(f"{field_name}:"), err.value.details()
    with pytest.raises(grpc.RpcError) as err2:
        fleet.stub.Reassign(pb.ReassignRequest(from_c_id="cd1", r_ids=["x", ""]), timeout=5)
    assert (err2.value.details() or "").startswith("r_ids[1]:")
    assert fleet.cd.stats.received == 0


def test_latencies_follow_the_stage_stamps() -> None:
    st = {
        "detected": 10.0,
        "sent": 10.001,
        "received": 10.003,
        "route_start": 10.004,
        "routed": 10.010,
        "store_start": 10.011,
        "stored": 10.020,
    }
    ms = latencies_ms(st)
    assert ms["end_to_end"] == pytest.approx(20.0)
    assert "intake_write" not in ms  # one write a request: no write-ahead row
    assert ms["route"] == pytest.approx(6.0) and ms["pending_wait"] == pytest.approx(1.0)
    assert ms["store_write"] == pytest.approx(9.0) and ms["active_wait"] == pytest.approx(1.0)


def _events(f: Fleet) -> list[dict[str, Any]]:
    import json

    f.cd.events._fh.flush()  # type: ignore[union-attr]
    path = Path(f.cd.events._fh.name)  # type: ignore[union-attr]
    return [json.loads(line) for line in path.read_text().splitlines()]


class NeverRoutes:
    name = "never"

    def route(self, lat_deg: float, lon_deg: float) -> Any:
        from companion.escape.route import NoEscapeRoute

        raise NoEscapeRoute((lat_deg, lon_deg), [], "not started")


def test_a_request_is_answered_once_stored_with_its_route_in_one_write(
    planner_and_zones: tuple[Any, list[SafeZone]], tmp_path: Path
) -> None:
    """The SD hears "taken" only once the routed state is in the store, written once."""
    from companion.store.sqlite import SQLiteRequestStore

    planner, zones = planner_and_zones
    store = SQLiteRequestStore(tmp_path / "cd.sqlite")
    puts: list[int] = []
    put_many = store.put_many

    def counting(reqs: Any) -> None:
        puts.append(len(reqs))
        put_many(reqs)

    store.put_many = counting  # type: ignore[method-assign]
    cd = Coordinator(
        c_id="cd0", planner=planner, store=store, clock=VirtualClock(), safe_zones=zones
    )
    answered: list[Request] = []
    cd.on_stored = answered.append
    # Not started: no route worker or writer thread runs; the handler does it all.
    res = cd.submit(s_id="sd0", t_d_s=1.0, lat_deg=PERSON[0], lon_deg=PERSON[1])
    got = store.get(res.r_id)
    assert got is not None and got.status is RequestStatus.ACTIVE and got.lambda_esc
    assert puts == [1] and cd.idle()
    assert [r.r_id for r in answered] == [res.r_id]
    assert set(latencies_ms(answered[0].stamps)) >= {"pending_wait", "route", "store_write"}
    store.close()


def test_a_cd_that_cannot_store_a_request_does_not_take_it(tmp_path: Path) -> None:
    """Nothing half-taken: the SD's outbox keeps the detection and resends it elsewhere."""
    from companion.cd.coordinator import CoordinatorError
    from companion.store.sqlite import SQLiteRequestStore

    store = SQLiteRequestStore(tmp_path / "cd.sqlite")
    cd = Coordinator(c_id="cd0", planner=NeverRoutes(), store=store, clock=VirtualClock())
    store.close()  # a final store error, not an outage that is retried
    with pytest.raises(CoordinatorError, match="not taken"):
        cd.submit(s_id="sd0", t_d_s=1.0, lat_deg=39.76, lon_deg=-121.62)
    assert cd.idle() and cd.stats.stored == 0


def test_a_request_with_no_route_is_stored_pending_for_a_survivor_to_take(tmp_path: Path) -> None:
    from companion.store.sqlite import SQLiteRequestStore

    store = SQLiteRequestStore(tmp_path / "cd.sqlite")
    cd = Coordinator(c_id="cd0", planner=NeverRoutes(), store=store, clock=VirtualClock())
    res = cd.submit(s_id="sd0", t_d_s=1.0, lat_deg=39.76, lon_deg=-121.62)
    stored = store.get(res.r_id)
    assert stored is not None and stored.status is RequestStatus.PENDING and stored.c_id_p == "cd0"
    assert cd.stats.no_route == 1
    # A survivor that takes it over routes it (it is queued for its route worker).
    heir = Coordinator(c_id="cd1", planner=NeverRoutes(), store=store, clock=VirtualClock())
    accepted, unknown = heir.take_over([res.r_id], epoch=1)
    assert accepted == [res.r_id] and unknown == []
    assert heir.pending.get_nowait().r_id == res.r_id
    assert store.get(res.r_id).c_id_p == "cd1"  # type: ignore[union-attr]
    store.close()


def test_a_cd_whose_request_was_moved_drops_its_copy_instead_of_retrying(tmp_path: Path) -> None:
    from companion.store.sqlite import SQLiteRequestStore

    store = SQLiteRequestStore(tmp_path / "cd.sqlite")
    cd = Coordinator(c_id="cd0", planner=NeverRoutes(), store=store, clock=VirtualClock())
    res = cd.submit(s_id="sd0", t_d_s=1.0, lat_deg=39.76, lon_deg=-121.62)
    routed = store.get(res.r_id)
    assert routed is not None
    # cd0 was declared lost while it routed: the client moved the request to cd1.
    store.reassign([res.r_id], new_c_id_p="cd1", epoch=5)
    routed = routed.copy(
        status=RequestStatus.ACTIVE,
        lambda_esc=[(39.76, -121.62), (39.75, -121.61)],
        len_m=1400.0,
        lambda_f=(39.76, -121.62),
    )
    cd.store_one(routed)  # returns: a write the store can never take is not retried
    assert cd.stats.moved_away == 1 and cd.stats.stored == 1 and cd.stats.store_retries == 0
    got = store.get(res.r_id)
    assert got is not None and (got.c_id_p, got.epoch, got.status) == (
        "cd1",
        5,
        RequestStatus.PENDING,
    )
    store.close()


def test_a_cd_declared_lost_refuses_new_requests_so_the_sd_tries_another(tmp_path: Path) -> None:
    from companion.cd.coordinator import CoordinatorError
    from companion.store.sqlite import SQLiteRequestStore

    store = SQLiteRequestStore(tmp_path / "cd.sqlite")
    cd = Coordinator(c_id="cd0", planner=NeverRoutes(), store=store, clock=VirtualClock())
    evicted = {"now": False}
    cd.refuse_reason = lambda: "the fleet declared it lost" if evicted["now"] else None
    taken = cd.submit(s_id="sd0", t_d_s=1.0, lat_deg=39.76, lon_deg=-121.62)
    evicted["now"] = True
    with pytest.raises(CoordinatorError, match="declared it lost"):
        cd.submit(s_id="sd0", t_d_s=2.0, lat_deg=39.75, lon_deg=-121.61)
    assert [r.r_id for r in store.list()] == [taken.r_id]  # nothing half-taken
    store.close()


def test_the_tracker_walks_its_own_states_and_follows_moves(tmp_path: Path) -> None:
    """Ownership comes from the store's light listing; states from what the owner wrote."""
    from companion.store.sqlite import SQLiteRequestStore

    store = SQLiteRequestStore(tmp_path / "cd.sqlite")
    clock = VirtualClock(start_s=0.0, wall_offset_s=1.7e9)
    a = Coordinator(c_id="cd0", planner=None, store=store, clock=clock)  # type: ignore[arg-type]
    b = Coordinator(c_id="cd1", planner=None, store=store, clock=clock)  # type: ignore[arg-type]
    route = [(39.7600, -121.6200), (39.7590, -121.6190), (39.7580, -121.6180), (39.7570, -121.6170)]
    reqs = []
    for _i in range(3):
        r = Request(
            r_id=Request.new_id(),
            t_d_s=clock.wall(),
            lambda_d=route[0],
            s_id="sd0",
            c_id_e="cd0",
            c_id_p="cd0",
            status=RequestStatus.ACTIVE,
            lambda_esc=list(route),
            len_m=path_length_m(route),
            lambda_f=route[0],
            t_f_s=clock.wall(),
            ind=0,
        )
        a.store_one(r)
        reqs.append(r)
    clock.advance(10.0)
    assert a.track_once() == 3
    # cd0 is declared lost for one of them: the client moves it to cd1.
    store.reassign([reqs[0].r_id], new_c_id_p="cd1", epoch=2)
    clock.advance(10.0)
    assert a.track_once() == 2  # the moved one's write is refused (fence) and it is dropped
    assert b.track_once() == 1  # cd1 never wrote it: read once from the store, then walked
    moved = store.get(reqs[0].r_id)
    kept = store.get(reqs[1].r_id)
    assert moved is not None and kept is not None
    # Both walked to now: the moved one by its new owner at the new epoch, from where cd0 left it.
    assert (moved.c_id_p, moved.epoch, moved.t_f_s) == ("cd1", 2, clock.wall())
    assert (kept.c_id_p, kept.epoch, kept.t_f_s) == ("cd0", 0, clock.wall())
    assert moved.lambda_f == kept.lambda_f != route[0]
    assert [h.epoch for h in store.history(reqs[0].r_id)] == [0, 2]
    store.close()


def _sighting_d1(cd: Coordinator, r_id: str, *, attempt: int = 1) -> Any:
    """sd0's detection d1 of one person, proposed as ``r_id``: first send or a resend."""
    return cd.submit(
        s_id="sd0",
        t_d_s=1.0,
        lat_deg=39.76,
        lon_deg=-121.62,
        detection_id="d1",
        proposed_r_id=r_id,
        attempt=attempt,
    )


def test_a_resend_this_cd_took_is_answered_without_reading_the_store(tmp_path: Path) -> None:
    """Its dedup knows the detection: no store read (on a loaded cluster one takes a second)."""
    from companion.store.sqlite import SQLiteRequestStore

    store = SQLiteRequestStore(tmp_path / "cd.sqlite")
    check = SQLiteRequestStore(tmp_path / "cd.sqlite")
    cd = Coordinator(
        c_id="cd0", planner=NeverRoutes(), store=store, check_store=check, clock=VirtualClock()
    )
    rid = Request.new_id()
    first = _sighting_d1(cd, rid)
    check.close()  # a read on it now raises: the resend below must not need one
    again = _sighting_d1(cd, rid, attempt=3)
    assert first.r_id == again.r_id == rid and again.duplicate
    assert [r.r_id for r in store.list()] == [rid]
    store.close()


def _cd_with_its_own_writer(path: Path, *, check_store: Any) -> tuple[Coordinator, Any]:
    """cd0 on the fleet's SQLite file: a buffered writer session and its own check session."""
    from companion.store.buffered import BufferedStore
    from companion.store.sqlite import SQLiteRequestStore

    writer = BufferedStore(SQLiteRequestStore(path), clock=VirtualClock())
    cd = Coordinator(
        c_id="cd0",
        planner=NeverRoutes(),
        store=writer,
        check_store=check_store,
        clock=VirtualClock(),
    )
    return cd, writer


def _while_the_writer_is_busy(writer: Any, call: Any) -> Any:
    """``call()``'s result, which must come while a batch holds the writer's session."""
    import threading

    got: list[Any] = []
    with writer._lock:  # a batch in flight on the writer's session
        t = threading.Thread(target=lambda: got.append(call()), daemon=True)
        t.start()
        t.join(10.0)
        finished_while_busy = bool(got)
    t.join(10.0)
    assert finished_while_busy, "it waited for the writer's session"
    return got[0]


def test_a_resend_check_does_not_wait_behind_the_writers_batch(tmp_path: Path) -> None:
    """A resend another CD stored is found on the check session while the writer is busy."""

    from companion.store.sqlite import SQLiteRequestStore

    path = tmp_path / "fleet.sqlite"
    other = Coordinator(
        c_id="cd1", planner=NeverRoutes(), store=SQLiteRequestStore(path), clock=VirtualClock()
    )
    rid = Request.new_id()
    _sighting_d1(other, rid)
    cd, writer = _cd_with_its_own_writer(path, check_store=SQLiteRequestStore(path))
    res = _while_the_writer_is_busy(writer, lambda: _sighting_d1(cd, rid, attempt=2))
    assert res.r_id == rid and res.duplicate
    assert cd.stats.stored == 0 and cd.stats.duplicates == 1


def test_a_take_over_reads_off_the_writers_session_in_one_batch(tmp_path: Path) -> None:
    """A survivor takes a lost CD's requests while its own writer is busy, in bounded reads."""

    from companion.store.sqlite import SQLiteRequestStore

    path = tmp_path / "fleet.sqlite"
    lost = Coordinator(
        c_id="cd1", planner=NeverRoutes(), store=SQLiteRequestStore(path), clock=VirtualClock()
    )
    r_ids = [
        lost.submit(s_id="sd0", t_d_s=1.0 + i, lat_deg=39.70 + 1e-3 * i, lon_deg=-121.6).r_id
        for i in range(30)
    ]
    SQLiteRequestStore(path).reassign_many({"cd0": r_ids}, epoch=1, from_c_id_p="cd1")

    class Reads(SQLiteRequestStore):
        calls = 0

        def get_many(self, ids: Any) -> Any:
            type(self).calls += 1
            return super().get_many(ids)

    heir, writer = _cd_with_its_own_writer(path, check_store=Reads(path))
    accepted, unknown = _while_the_writer_is_busy(writer, lambda: heir.take_over(r_ids, epoch=1))
    assert sorted(accepted) == sorted(r_ids) and unknown == [] and Reads.calls == 1
    assert heir.pending.qsize() == 30  # PENDING (no route at cd1): routed here next
