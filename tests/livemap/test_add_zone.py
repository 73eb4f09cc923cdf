"""A safe zone added from the map reaches the coordinator (AddSafeZone) and reroutes.

A real coordinator (fast planner on the Paradise 2 km graph, 08:30 fire, SQLite store)
routes a few people; the operator adds a zone on one person's road ahead of them. That
person, and whoever else it now serves better, is rerouted there in the store; everyone
else keeps their route; a zone in the fire, off the map or under a taken id changes nothing.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import grpc
import numpy as np
import pytest

from companion.cd.runtime import CdConfig, CoordinatorProcess
from companion.escape import SafeZone, load_groundmap, make_planner
from companion.store import open_store
from groundstation.livemap.actions import SafeZoneActions
from groundstation.livemap.state import LiveState
from missions.clock import VirtualClock
from missions.errors import InputError
from missions.fires import load_fire
from missions.geodesy import haversine_m
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import make_channel

PERSON = (39.7596, -121.6219)


def _add(stub: Any, zone_id: str, lat: float, lon: float) -> Any:
    return stub.AddSafeZone(
        pb.AddSafeZoneRequest(
            zone_id=zone_id, location=pb.LatLon(lat_deg=lat, lon_deg=lon), added_by="alice"
        ),
        timeout=30,
    )


def test_an_added_zone_reroutes_whom_it_serves_better_and_nothing_else(
    paradise_2km: Path, tmp_path: Path
) -> None:
    fire = load_fire("paradise", at="08:30")
    gm = load_groundmap(paradise_2km)
    lat, lon = gm.node_lat_deg, gm.node_lon_deg
    idx = [int(np.argmax(lat)), int(np.argmin(lat)), int(np.argmax(lon)), int(np.argmin(lon))]
    zones = [
        SafeZone(id=f"exit{i}", lat_deg=float(lat[j]), lon_deg=float(lon[j]))
        for i, j in enumerate(idx)
    ]
    planner = make_planner("fast", gm, zones, perimeter=fire)
    store = open_store(f"sqlite:{tmp_path / 'cd0.sqlite'}")
    events = tmp_path / "cd0.jsonl"
    cfg = CdConfig(
        c_id="cd0",
        store_uri="unused",
        groundmap_path=str(paradise_2km),
        safe_zones_path="unused",
        events_path=str(events),
    )
    proc = CoordinatorProcess(
        cfg, clock=VirtualClock(), planner=planner, safe_zones=zones, store=store
    )
    proc.server.start()
    proc.cd.start(tracker=False)
    target = f"127.0.0.1:{proc.port}"
    try:
        with make_channel(target) as ch:
            stub = pbg.CoordinatorStub(ch)
            ids = []
            for k in range(8):
                reply = stub.SubmitRequest(
                    pb.SubmitRequestRequest(
                        s_id="sd0",
                        t_d_s=1.7e9 + k,
                        location=pb.LatLon(
                            lat_deg=PERSON[0] + 0.0012 * (k % 4),
                            lon_deg=PERSON[1] + 0.0015 * (k // 4),
                        ),
                    ),
                    timeout=10,
                )
                ids.append(reply.r_id)
            t0 = time.monotonic()
            while not proc.cd.idle() and time.monotonic() - t0 < 20:
                time.sleep(0.02)
            before = {r.r_id: r for r in store.list()}
            assert all(before[r].status.value == "ACTIVE" for r in ids)
            # the new zone: a road node two thirds along one person's route, ahead of them
            one = before[ids[0]]
            z_lat, z_lon = one.lambda_esc[2 * len(one.lambda_esc) // 3]
            ack = _add(stub, "op1", z_lat, z_lon)
            assert ack.ok and "op1" in ack.detail and "alice" in ack.detail
            after = {r.r_id: r for r in store.list()}
            moved = {r for r in ids if after[r].safe_zone_id == "op1"}
            assert ids[0] in moved
            assert f"{len(moved)} rerouted" in ack.detail
            for r in ids:
                a, b = after[r], before[r]
                if r in moved:  # a shorter way out, ending at the new zone
                    assert a.reroutes == b.reroutes + 1 and a.len_m < b.len_m
                    assert haversine_m(*a.lambda_esc[-1], z_lat, z_lon) < 60.0
                else:
                    assert (a.reroutes, a.safe_zone_id, a.lambda_esc) == (
                        b.reroutes,
                        b.safe_zone_id,
                        b.lambda_esc,
                    )
            # a new request where the first person was is routed there too
            reply = stub.SubmitRequest(
                pb.SubmitRequestRequest(
                    s_id="sd1",
                    t_d_s=1.7e9 + 99,
                    location=pb.LatLon(lat_deg=one.lambda_d[0], lon_deg=one.lambda_d[1]),
                ),
                timeout=10,
            )
            t0 = time.monotonic()
            while not proc.cd.idle() and time.monotonic() - t0 < 20:
                time.sleep(0.02)
            assert (store.get(reply.r_id) or one).safe_zone_id == "op1"
            # refused, nothing changed: in the fire, off the map, an id taken
            inside = fire.geometry.representative_point()
            n_zones = len(proc.cd.planner.safe_zones)
            for zid, (a_lat, a_lon), field, why in (
                ("op2", (inside.y, inside.x), "location", "inside the fire"),
                ("op3", (39.0, -120.0), "location", "from the ground map"),
                ("op1", (z_lat, z_lon), "zone_id", "exists"),
            ):
                with pytest.raises(grpc.RpcError) as err:
                    _add(stub, zid, a_lat, a_lon)
                assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
                details = err.value.details() or ""
                assert details.startswith(field + ":") and why in details, details
            assert len(proc.cd.planner.safe_zones) == n_zones
        # the map's action: sent to the CD, drawn and logged with who did it; a refused one is not
        st = LiveState()
        actions = SafeZoneActions(
            st, targets=lambda: {"cd0": target}, log_path=tmp_path / "op.jsonl"
        )
        out = actions.add("", {"lat": z_lat + 0.003, "lon": z_lon, "id": "op4"}, "bob")
        assert out["sent_to"] == ["cd0"] and st.safe_zones["op4"].added_by == "bob"
        with pytest.raises(InputError, match="no coordinator took safe zone op5"):
            actions.add("", {"lat": inside.y, "lon": inside.x, "id": "op5"}, "bob")
        assert "op5" not in st.safe_zones
        ops = [e for e in st.events if e["kind"] == "operator"]
        assert [e["who"] for e in ops] == ["bob"] and "op4" in ops[0]["text"]
    finally:
        proc.cd.stop()
        proc.server.stop(0)
        store.close()
    logged = [json.loads(x) for x in events.read_text().splitlines()]
    added = [e for e in logged if e.get("kind") == "safe_zone_added"]
    assert [(e["zone_id"], e["added_by"]) for e in added] == [("op1", "alice"), ("op4", "bob")]
    reroutes = [e for e in logged if e.get("kind") == "reroute" and e.get("cause") == "safe_zone"]
    assert {e["r_id"] for e in reroutes} >= moved
