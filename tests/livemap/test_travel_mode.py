"""Travel mode on the wire: SD -> CD (SubmitRequest) -> both stores -> the live map.

The mode (foot | car) travels with the request, is stored in SQLite and IoTDB (an older
file or table without the column gains it, and its old rows read back as "not recorded"),
and the live map shows it per evacuee and counts it in ``/api/state``.
"""

from __future__ import annotations

import sqlite3
import uuid
from pathlib import Path
from typing import Any

import grpc
import pytest

from companion.cd.runtime import CdConfig, CoordinatorProcess
from companion.escape import SafeZone, load_groundmap, make_planner
from companion.escape.modes import request_mode
from companion.store import open_store
from companion.store.base import Request
from companion.store.sqlite import SQLiteRequestStore
from groundstation.livemap.outdir import OutDirFeed
from groundstation.livemap.state import LiveState
from missions.clock import VirtualClock
from missions.fires import load_fire
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import make_channel

PERSON = (39.7596, -121.6219)


def _request(mode: str | None) -> Request:
    return Request(
        r_id=Request.new_id(),
        t_d_s=1.0,
        lambda_d=PERSON,
        s_id="sd0",
        c_id_e="cd0",
        c_id_p="cd0",
        travel_mode=mode,
    )


def test_an_sqlite_file_from_before_the_mode_gains_it_and_old_rows_read_unknown(
    tmp_path: Path,
) -> None:
    path = tmp_path / "old.sqlite"
    s = SQLiteRequestStore(path)
    old = _request(None)
    s.put(old)
    s.close()
    db = sqlite3.connect(path)  # the file as the previous schema wrote it
    db.execute("ALTER TABLE requests DROP COLUMN travel_mode")
    db.commit()
    db.close()
    s = SQLiteRequestStore(path)
    try:
        got = s.get(old.r_id)
        assert got is not None and got.travel_mode is None
        car = _request("car")
        s.put(car)
        assert (s.get(car.r_id) or old).travel_mode == "car"
        assert {r.r_id: r.travel_mode for r in s.list()} == {old.r_id: None, car.r_id: "car"}
    finally:
        s.close()


@pytest.mark.iotdb
def test_an_iotdb_table_from_before_the_mode_gains_it() -> None:
    from iotdb.Session import Session

    from companion.store.iotdb import IoTDBRequestStore
    from companion.store.iotdb_rows import TABLES, create_table_sql
    from sitl.iotdb import IoTDBCluster, load_state

    state = load_state()
    if state is None or "single" not in state:
        pytest.skip("no IoTDB single node (python -m sitl.iotdb ci-start)")
    single = IoTDBCluster.from_state(state["single"])
    db = "t_" + uuid.uuid4().hex[:12]
    s = Session.init_from_node_urls(single.node_urls, "root", "root")
    s.sql_dialect = "table"
    s.open(False)
    try:  # the tables as the previous schema made them
        s.execute_non_query_statement(f"CREATE DATABASE {db}")
        s.execute_non_query_statement(f"USE {db}")
        for name, fields in TABLES.items():
            old = [f for f in fields if f[0] != "travel_mode"]
            s.execute_non_query_statement(create_table_sql(name, old))
    finally:
        s.close()
    store = IoTDBRequestStore(single.node_urls, database=db)
    try:
        car, unknown = _request("car"), _request(None)
        store.put_many([car, unknown])
        assert (store.get(car.r_id) or unknown).travel_mode == "car"
        assert (store.get(unknown.r_id) or car).travel_mode is None
    finally:
        store.drop_database()
        store.close()


def test_the_sds_mode_is_stored_and_a_request_without_one_gets_the_cds_draw(
    paradise_2km: Path, tmp_path: Path
) -> None:
    gm = load_groundmap(paradise_2km)
    zones = [
        SafeZone(id="exit0", lat_deg=float(gm.node_lat_deg[0]), lon_deg=float(gm.node_lon_deg[0]))
    ]
    planner = make_planner("fast", gm, zones, perimeter=load_fire("paradise", at="08:30"))
    store = open_store(f"sqlite:{tmp_path / 'cd0.sqlite'}")
    cfg = CdConfig(
        c_id="cd0",
        store_uri="unused",
        groundmap_path=str(paradise_2km),
        safe_zones_path="unused",
        car_share=0.5,
    )
    proc = CoordinatorProcess(
        cfg, clock=VirtualClock(), planner=planner, safe_zones=zones, store=store
    )
    proc.server.start()
    try:
        with make_channel(f"127.0.0.1:{proc.port}") as ch:
            stub = pbg.CoordinatorStub(ch)

            def submit(mode: str, k: int) -> str:
                msg = pb.SubmitRequestRequest(
                    s_id="sd0",
                    t_d_s=1_700_000_000.0 + k,
                    location=pb.LatLon(lat_deg=PERSON[0] + 0.001 * k, lon_deg=PERSON[1]),
                    detection_id=f"d{k}",
                    conf=0.9,
                    travel_mode=mode,
                )
                return str(stub.SubmitRequest(msg, timeout=10).r_id)

            # the SD's mode wins over the CD's draw, whichever that would be
            drawn_foot = [submit("car", k) for k in range(1, 4)]
            sent_foot = [submit("foot", k) for k in range(4, 7)]
            blank = [submit("", k) for k in range(7, 15)]
            with pytest.raises(grpc.RpcError) as err:
                submit("bike", 20)
            assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
            assert (err.value.details() or "").startswith("travel_mode:")
            rec = stub.GetRequest(pb.GetRequestRequest(r_id=drawn_foot[0]), timeout=10)
            assert rec.travel_mode == "car"
    finally:
        proc.server.stop(0)
    rows = {r.r_id: r.travel_mode for r in store.list()}
    store.close()
    assert all(rows[r] == "car" for r in drawn_foot)
    assert all(rows[r] == "foot" for r in sent_foot)
    want = {r: request_mode(r, car_share=0.5) for r in blank}
    assert {r: rows[r] for r in blank} == want
    assert len(set(want.values())) == 2  # 8 draws at 50 %: both modes (else the test shows nothing)


def test_the_map_shows_each_evacuees_mode_from_the_store(tmp_path: Path) -> None:
    st = LiveState()
    feed = OutDirFeed(tmp_path, st)  # an empty out folder: only the store's rows feed it
    reqs = [_request("car"), _request("foot"), _request(None)]
    feed.apply_requests(reqs)
    snap = st.snapshot()
    by_id: dict[str, Any] = {e["r_id"]: e for e in snap["evacuees"]}
    assert [by_id[r.r_id]["mode"] for r in reqs] == ["car", "foot", None]
    assert snap["panels"]["modes"] == {"foot": 1, "car": 1, "unknown": 1}
    assert st.evacuee_detail(reqs[0].r_id)["mode"] == "car"  # type: ignore[index]
