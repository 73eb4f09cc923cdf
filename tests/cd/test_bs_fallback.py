"""The base station routes when no CD answers, and keeps requests without a way out on a list.

Real parts: ``gs serve``'s server with fallback routing (the CD pipeline, fast planner on
the Paradise 2 km graph, SQLite), an SD with its durable outbox over gRPC on loopback.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

from sd_helpers import PERSON, dead_target, make_sd

from companion.escape import SafeZone
from companion.escape.safezones import safe_zones_to_geojson
from companion.sd.drone import CoordinatorPeer
from companion.sd.outbox import Outbox
from companion.store import open_store
from companion.store.base import RequestStatus
from groundstation.basestation.fallback import FallbackConfig
from groundstation.basestation.server import ServeConfig, serve
from missions.clock import VirtualClock
from missions.fires import load_fire
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import make_channel


def test_no_cd_reachable_the_base_station_routes_stores_and_lists_no_way_out(
    paradise_2km: Path, planner_and_zones: tuple[Any, list[SafeZone]], tmp_path: Path
) -> None:
    _, zones = planner_and_zones
    zones_path = tmp_path / "zones.geojson"
    zones_path.write_text(json.dumps(safe_zones_to_geojson(zones)))
    store_uri = f"sqlite:{tmp_path / 'fleet.sqlite'}"
    port_file = tmp_path / "bs.port"
    stop = threading.Event()
    perimeter = load_fire("paradise", at="08:30")
    cfg = ServeConfig(
        listen="127.0.0.1:0",
        perimeter=perimeter,
        port_file=str(port_file),
        fallback=FallbackConfig(
            store_uri=store_uri,
            groundmap_path=str(paradise_2km),
            safe_zones_path=str(zones_path),
        ),
    )
    t = threading.Thread(target=serve, args=(cfg,), kwargs={"stop": stop}, daemon=True)
    t.start()
    deadline = time.monotonic() + 60.0
    while not (port_file.exists() and port_file.read_text().strip()):
        assert time.monotonic() < deadline, "gs serve did not come up"
        time.sleep(0.1)
    bs = f"127.0.0.1:{port_file.read_text().strip()}"
    clock = VirtualClock()
    sd = make_sd(
        Outbox(path=tmp_path / "sd0.outbox.sqlite", sd_id="sd0", clock=clock),
        [CoordinatorPeer("cd0", dead_target(), *PERSON)],
        clock,
        base_station=bs,
    )
    store = open_store(store_uri)
    try:
        entry = sd.outbox.add(
            t_d_s=1000.0, lat_deg=PERSON[0], lon_deg=PERSON[1], conf=0.9, detector="x"
        )
        assert sd.flush_outbox() == 1
        assert sd.stats.to_base_station == 1 and sd.outbox.counts().pending == 0
        # Routed by the same planner on the same map and stored before the SD hears "taken".
        deadline = time.monotonic() + 60.0
        while True:
            req = store.get(entry.r_id)
            if req is not None and req.status is RequestStatus.ACTIVE:
                break
            assert time.monotonic() < deadline, f"not routed at the base station: {req}"
            time.sleep(0.2)
        assert req.c_id_p == "bs" and req.c_id_e == "bs" and req.len_m > 0
        # A CD's NoEscapeRoute lands on the operator's list, and is retried on a new version.
        with make_channel(bs) as ch:
            stub = pbg.BaseStationStub(ch)
            ack = stub.NoEscapeRoute(
                pb.NoEscapeRouteReport(
                    r_id="r-far",
                    s_id="sd3",
                    c_id="cd1",
                    location=pb.LatLon(lat_deg=39.9, lon_deg=-121.9),  # off the 2 km map
                    reason="outside the ground map",
                ),
                timeout=10.0,
            )
            assert "operator" in ack.detail
            cd_stub = pbg.CoordinatorStub(ch)
            ack = cd_stub.UpdatePerimeter(
                pb.UpdatePerimeterRequest(
                    version_id="v2", geojson=json.dumps(perimeter.to_feature())
                ),
                timeout=120.0,
            )
            assert "'still_no_route': 1" in ack.detail
            # Two SDs see fire 20 m apart outside the perimeter: a new version, pushed.
            for i, sd_id in enumerate(("sd1", "sd2")):
                stub.ReportFire(
                    pb.FireReport(
                        sd_id=sd_id,
                        t_wall_s=2000.0 + i,
                        location=pb.LatLon(lat_deg=PERSON[0] + 2e-4 * i, lon_deg=PERSON[1]),
                        conf=0.9,
                        label="fire",
                        outside_by_m=500.0,
                    ),
                    timeout=10.0,
                )
            plan = stub.HoverPlan(pb.HoverPlanRequest(c_ids=["cd0"]), timeout=30.0)
            assert plan.perimeter_version.endswith("-drone-v1")
    finally:
        sd.close()
        store.close()
        stop.set()
        t.join(30.0)
