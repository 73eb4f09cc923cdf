"""The base station replays dated perimeter versions to a CD over gRPC; the CD reroutes on each."""

from __future__ import annotations

import datetime as dt
import time
from pathlib import Path

import numpy as np
import shapely
import shapely.geometry
from reroute_common import MARGIN_M, PERSON, admit, walk
from shapely.ops import unary_union

from companion.cd.coordinator import Coordinator
from companion.cd.events import EventLog
from companion.cd.reroute import Rerouter, remaining_route
from companion.cd.service import CoordinatorService
from companion.escape import route_blocked
from groundstation.basestation.push import PerimeterPusher
from missions.fires import fire_versions, load_fire
from missions.geodesy import LocalENU
from missions.perimeter_source import TimelinePerimeterSource
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.rpc import bind, make_server
from sitl.timeline.emulate import start_timeline


def test_timeline_versions_reach_the_cd_in_order_on_the_mission_clock(
    coordinator: Coordinator,
) -> None:
    cd = coordinator
    rr = Rerouter(cd, lookahead_s=())
    server = make_server(max_workers=2)
    pbg.add_CoordinatorServicer_to_server(
        CoordinatorService(cd, on_perimeter=rr.on_update_perimeter),
        server,
    )
    port = bind(server, "127.0.0.1:0")
    server.start()
    pusher = PerimeterPusher({"cd0": f"127.0.0.1:{port}"}, clock=cd.clock)
    try:
        r_id = admit(cd, *PERSON)
        walk(cd, 120.0)
        req = cd.store.get(r_id)
        assert req is not None
        rest = remaining_route(req)
        spot_at = rest[len(rest) // 2]
        enu = LocalENU(lat0_deg=spot_at[0], lon0_deg=spot_at[1])
        spot = shapely.transform(
            shapely.geometry.Point(0, 0).buffer(60.0),
            lambda xy: np.column_stack(enu.to_latlon(xy[:, 0], xy[:, 1])[::-1]),
        )
        base = load_fire("paradise", at="08:30")
        assert base.time_utc is not None
        v1 = base.with_geometry(
            base.geometry, version_id="t+0", source="test", time_utc=base.time_utc
        )
        v2 = base.with_geometry(
            unary_union([base.geometry, spot]),
            version_id="t+10min",
            source="test",
            time_utc=base.time_utc + dt.timedelta(minutes=10),
        )
        t0 = cd.clock.monotonic()
        # one fire-minute per mission second: v2 is due 600 fire-seconds later, at t0 + 10 s
        src = TimelinePerimeterSource([v2, v1], t0_s=t0, seconds_per_fire_second=1 / 60)
        got = pusher.run(src, skip_first=False)
        assert [(g.version_id, g.ok) for g in got] == [("t+0", True), ("t+10min", True)]
        assert [r.version_id for r in rr.results] == ["t+0", "t+10min"]
        assert cd.clock.monotonic() >= t0 + 10.0
        assert rr.results[0].rerouted == 0 and rr.results[1].rerouted == 1
        after = cd.store.get(r_id)
        assert after is not None and after.reroutes == 1
        assert not route_blocked(remaining_route(after), spot, margin_m=MARGIN_M)
    finally:
        pusher.close()
        server.stop(0)


def test_emulate_timeline_pushes_every_camp_fire_version_and_reports_them(
    coordinator: Coordinator, tmp_path: Path
) -> None:
    cd = coordinator
    cd.events = EventLog(tmp_path / "events" / "cd0.jsonl")
    rr = Rerouter(cd)
    server = make_server(max_workers=2)
    pbg.add_CoordinatorServicer_to_server(
        CoordinatorService(cd, on_perimeter=rr.on_update_perimeter),
        server,
    )
    port = bind(server, "127.0.0.1:0")
    server.start()
    try:
        admit(cd, *PERSON)
        run = start_timeline(
            "paradise",
            {"cd0": f"127.0.0.1:{port}"},
            clock=cd.clock,
            t0_s=cd.clock.monotonic(),
            out=tmp_path,
        )
        want = [v.version_id for v in fire_versions("paradise")][1:]
        deadline = time.monotonic() + 60
        while len(run.pusher.results) < len(want) and time.monotonic() < deadline:
            time.sleep(0.05)
        run.stop()
        cd.events.close()
        s = run.summary()
        assert [p["version_id"] for p in s["versions_pushed"]] == want and all(
            p["ok"] for p in s["versions_pushed"]
        )
        assert [a["version_id"] for a in s["applied"]] == want
        assert all(a["checked"] <= 1 and a["rebuild_ms"] > 0 for a in s["applied"])
        # 06:25 -> 14:00 of fire time went by on the mission clock
        assert cd.clock.monotonic() >= (7 * 3600 + 35 * 60)
    finally:
        server.stop(0)
