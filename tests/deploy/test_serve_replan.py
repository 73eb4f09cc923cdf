"""``gs serve --plan`` re-plans the live SDs when the fire moves, and their autopilots fly it.

Real parts, over mutual TLS: ``aeroresq gs plan`` (a small fire from a GeoJSON),
``aeroresq gs serve`` as a process, three ``aeroresq companion run`` SD processes from drone
files on our SITL vehicles, registering with the base station; the first missions assigned
over gRPC as an operator does. Two SDs report fire just outside the perimeter (the base station's confirmation rule
makes a version of it); the base station beats the registry's SDs, re-plans the new
outline's unsurveyed part and uploads through each SD's companion. The missions are then
read back from the autopilots over MAVLink.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from deploy_helpers import IMAGES, sd_file, start_cli

from missions.geodesy import destination_deg, haversine_m

sitl_vehicle = pytest.importorskip("sitl.vehicle")
SPEEDUP = 20.0
CENTRE = (39.7596, -121.6219)
HALF_M = 150.0  # a 300 m square fire: ~120 survey waypoints at 10 m
SURVEYING_SEQ = 8  # past takeoff, speed and the approach: the SDs are spread along the outline


def _wait(what: str, fn: Callable[[], Any], procs: list[Any], timeout_s: float = 60.0) -> Any:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        for p, err in procs:
            assert p.poll() is None, f"{err.name}: {err.read_text()[-3000:]}"
        got = fn()
        if got:
            return got
        time.sleep(0.2)
    tails = "\n".join(f"{e.name}: {e.read_text()[-1500:]}" for _, e in procs)
    raise AssertionError(f"timed out waiting for {what}\n{tails}")


def _square_fire(path: Path) -> None:
    n, e, s, w = (
        destination_deg(*CENTRE, bearing_deg=b, distance_m=HALF_M) for b in (0, 90, 180, 270)
    )
    ring = [(w[1], s[0]), (e[1], s[0]), (e[1], n[0]), (w[1], n[0]), (w[1], s[0])]
    path.write_text(
        json.dumps(
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        "type": "Feature",
                        "properties": {"name": "square"},
                        "geometry": {"type": "Polygon", "coordinates": [[list(p) for p in ring]]},
                    }
                ],
            }
        )
    )


def _json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _log(path: Path, kind: str) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    return [r for r in map(json.loads, path.read_text().splitlines()) if r["kind"] == kind]


async def _read_back(url: str) -> list[Any]:
    from missions.mavlink import Vehicle

    v = await Vehicle.connect(url)
    try:
        return list((await v.download_mission()).items)
    finally:
        await v.close()


@pytest.mark.slow
def test_gs_serve_replans_the_live_sds_on_a_new_perimeter_version(tmp_path: Path) -> None:
    from groundstation.basestation.sdfollow import load_sd_plan
    from groundstation.basestation.station import assign_missions
    from groundstation.certs import init_fleet
    from groundstation.cli import main
    from groundstation.firemap import FireMap, FireReport
    from groundstation.planning.replan import repartition_missions
    from groundstation.replan.perimeter_follow import unsurveyed_waypoints
    from missions.fires import resolve_perimeter
    from missions.items import MAV_CMD_NAV_WAYPOINT
    from missions.proto import aeroresq_pb2 as pb
    from missions.proto import aeroresq_pb2_grpc as pbg
    from missions.proto.rpc import FleetTLS, make_channel

    t_start = time.monotonic()
    fire, plan_dir = tmp_path / "fire.geojson", tmp_path / "plan"
    _square_fire(fire)
    assert main(["gs", "plan", "--perimeter", str(fire), "--sd", "3", "--cd", "1"]
                + ["--out", str(plan_dir)]) == 0  # fmt: skip
    plan = load_sd_plan(plan_dir)
    sds = sorted(plan.missions)
    assert len(sds) == 3
    certs = tmp_path / "certs"  # mutual TLS, as in the field: the role table is enforced
    cd_id = sorted(plan.hover)[0]  # only its certificate: it reports a lost SD, as CDs do
    init_fleet(certs, [*sds, cd_id, "bs"])
    # Frames without fire: no fire report of the SDs' own muddles the test.
    frames = tmp_path / "frames"
    frames.mkdir()
    labels = {"empty_nadir_0.jpg": [], "person_nadir_0.jpg": ["person:lying"]}
    for name in labels:
        (frames / name).write_bytes((IMAGES / name).read_bytes())
    (frames / "labels.json").write_text(
        json.dumps({"format": "aeroresq-labelled-frames/1", "labels": labels})
    )
    bs_log = tmp_path / "bs.jsonl"
    procs = [
        start_cli(
            ["gs", "serve", "--perimeter", str(fire), "--plan", str(plan_dir)]
            + ["--listen", "127.0.0.1:0", "--port-file", str(tmp_path / "bs.port")]
            + ["--certs", str(certs)]
            + ["--log", str(bs_log)],
            tmp_path / "bs.stderr",
        )
    ]
    try:
        bs = f"127.0.0.1:{_wait('gs serve', lambda: _json(tmp_path / 'bs.port'), procs)}"
        with sitl_vehicle.SitlFleet(
            instances=3, home=plan.base_latlon, speedup=SPEEDUP, base_port=0
        ) as fleet:
            for i, sd in enumerate(sds):
                cfg = sd_file(
                    tmp_path,
                    sd=sd,
                    url=fleet.vehicles[i].url,
                    extra={
                        "camera": {"path": str(frames)},
                        "tls": {"certs_dir": str(certs)},
                        # Registers with the base station every second of wall time.
                        "fleet": {"base_station": bs, "heartbeat_interval_s": 20.0},
                        "mission": {"duration_s": 3600.0},
                        "logging": {
                            "state_dir": str(tmp_path / "state"),
                            "port_file": str(tmp_path / f"{sd}.ports"),
                        },
                        "emulation": {"speedup": SPEEDUP},
                    },
                )
                err = tmp_path / f"{sd}.stderr"
                procs.append(start_cli(["companion", "run", "--config", str(cfg)], err))
            ports = {
                sd: _wait(f"{sd}'s port", lambda sd=sd: _json(tmp_path / f"{sd}.ports"), procs)[sd]
                for sd in sds
            }
            # 1. The first plan, as the operator assigns it; the SDs take off and fly it.
            bs_tls = FleetTLS.load(certs, "bs")
            assign_missions(
                plan.missions,
                {sd: f"127.0.0.1:{p}" for sd, p in ports.items()},
                speed_mps=plan.speed_mps,
                version="plan",
                tls=bs_tls,
            )
            with make_channel(bs, tls=bs_tls) as ch:
                stub = pbg.BaseStationStub(ch)

                def registered() -> bool:
                    ask = pb.ListPeersRequest(requester_id="bs", role="sd")
                    peers = stub.ListPeers(ask, timeout=5)
                    return {p.drone_id for p in peers.peers} == set(sds)

                _wait("the SDs in the registry", registered, procs)

                def flying() -> bool:
                    st = [_json(tmp_path / "log" / f"{sd}.status.json") or {} for sd in sds]
                    seqs = [((s.get("drones") or {}).get(sd) or {}).get("mission_seq") for s, sd
                            in zip(st, sds, strict=True)]  # fmt: skip
                    return all(q is not None and q >= SURVEYING_SEQ for q in seqs)

                _wait("every SD on its stretch of the perimeter", flying, procs)
                assert not _log(bs_log, "sd_replan")

                # 2. The fire jumps 40 m past the north edge: two SDs report it (confirmed).
                north = destination_deg(*CENTRE, bearing_deg=0.0, distance_m=HALF_M + 40.0)
                t_fire = time.monotonic()
                for sd in sds[:2]:  # each under its own certificate (ReportFire: SDs only)
                    with make_channel(bs, tls=FleetTLS.load(certs, sd)) as sd_ch:
                        pbg.BaseStationStub(sd_ch).ReportFire(
                            pb.FireReport(
                                sd_id=sd,
                                t_wall_s=time.time(),
                                location=pb.LatLon(lat_deg=north[0], lon_deg=north[1]),
                                conf=0.9,
                                label="fire",
                            ),
                            timeout=5,
                        )
            (rec,) = _wait("the base station's SD re-plan", lambda: _log(bs_log, "sd_replan"),
                           procs, 30.0)  # fmt: skip
            replan_s = time.monotonic() - t_fire
            assert rec["uploaded"] == sds and rec["failed"] == {}, rec
            assert all(rec["per_sd"][sd] > 0 for sd in sds), rec["per_sd"]  # from where each is
            assert rec["version"] != "" and rec["new_waypoints"] > 0
            wps = {sd: [tuple(p) for p in rec["waypoints"][sd]] for sd in sds}
            assert sum(map(len, wps.values())) + rec["left_over"] == rec["new_waypoints"]
            # Only the unsurveyed part: what the SDs had flown of the outline is not flown again.
            fm = FireMap(current=resolve_perimeter(fire=None, perimeter_path=fire))
            for sd in sds[:2]:
                version = fm.report(FireReport(*north, t_wall_s=time.time(), drone_id=sd, conf=0.9))
            assert version is not None and version.version_id == rec["version"]
            assert rec["new_waypoints"] < len(unsurveyed_waypoints(version, flown=[]))
            # The moved fire is surveyed: the new outline runs north of the old edge.
            top = max((p for v in wps.values() for p in v), key=lambda p: p[0])
            assert haversine_m(*top, *north) < 100.0 and top[0] > plan_north(plan), top
            expected = repartition_missions(
                {sd: wps[sd] for sd in sds},
                base_latlon=plan.base_latlon,
                alt_m=plan.alt_m,
                speed_mps=plan.speed_mps,
            )

            def uploaded() -> bool:
                return all(
                    fleet.vehicles[i].state.mission_count == len(expected[sd])
                    for i, sd in enumerate(sds)
                )

            _wait("the re-planned missions on the autopilots", uploaded, procs, 30.0)
            on_autopilots_s = time.monotonic() - t_fire
            # 3. The last SD dies (kill -9) and a CD reports it: its unflown part goes to the
            # live SDs, re-planned by the base station and uploaded through their companions.
            lost_sd, survivors = sds[2], sds[:2]
            os.killpg(procs[3][0].pid, signal.SIGKILL)
            procs[3][0].wait(30)
            with make_channel(bs, tls=FleetTLS.load(certs, cd_id)) as cd_ch:
                pbg.BaseStationStub(cd_ch).ReportLostDrone(
                    pb.LostDrone(drone_id=lost_sd, role="sd", reported_by=cd_id,
                                 reason="missed heartbeats"),
                    timeout=5,
                )  # fmt: skip
            alive = [procs[0], procs[1], procs[2]]
            (loss,) = _wait("the lost SD's re-plan", lambda: [r for r in _log(bs_log, "sd_replan")
                            if r.get("lost")], alive, 30.0)  # fmt: skip
            assert loss["lost"] == [lost_sd] and loss["uploaded"] == survivors, loss
            assert loss["failed"] == {}, loss
            # What sd-3 had not flown of its re-planned stretch is flown by the survivors.
            after = {sd: [tuple(p) for p in loss["waypoints"][sd]] for sd in survivors}

            def cell(p: tuple[float, ...]) -> tuple[float, float]:  # items hold 1e-7 degrees
                return (round(p[0], 6), round(p[1], 6))

            took = {cell(p) for v in after.values() for p in v}
            # sd-3's last waypoint is flown by a survivor, and the survivors got more than
            # what was left of their own stretches.
            own = [p for sd in survivors for p in wps[sd] if cell(p) in took]
            assert cell(wps[lost_sd][-1]) in took, (loss["per_sd"], [len(v) for v in wps.values()])
            assert sum(map(len, after.values())) > len(own), (len(own), after)

            # The same opening items (home, takeoff, speed) before the new part's waypoints.
            want_count = {sd: len(expected[sd]) - len(wps[sd]) + len(after[sd]) for sd in after}

            def survivors_uploaded() -> bool:
                return all(
                    fleet.vehicles[i].state.mission_count == want_count[sd]
                    for i, sd in enumerate(survivors)
                )

            _wait("the survivors' missions on their autopilots", survivors_uploaded, alive, 30.0)
            # 4. The companions let go of their links; the autopilots' missions, over MAVLink.
            for p, _ in procs[1:3]:
                os.killpg(p.pid, signal.SIGTERM)
            for p, _ in procs[1:3]:
                p.wait(30)
            for i, sd in enumerate(sds):
                got = asyncio.run(_read_back(fleet.vehicles[i].url))
                got_wp = [(it.x, it.y) for it in got[1:] if it.command == MAV_CMD_NAV_WAYPOINT]
                if sd == lost_sd:  # killed after the fire re-plan: that mission is still on it
                    want = expected[sd]
                    assert [it.command for it in got[1:]] == [it.command for it in want[1:]]
                    want_wp = [
                        (it.x, it.y) for it in want[1:] if it.command == MAV_CMD_NAV_WAYPOINT
                    ]
                    assert got_wp == want_wp and len(got_wp) == len(wps[sd]), sd
                else:  # the loss re-plan's part, exactly
                    got_ll = [
                        (it.lat_deg, it.lon_deg)
                        for it in got[1:]
                        if it.command == MAV_CMD_NAV_WAYPOINT
                    ]
                    assert len(got_ll) == len(after[sd]), sd
                    for (lat, lon), (want_lat, want_lon) in zip(got_ll, after[sd], strict=True):
                        assert abs(lat - want_lat) < 1e-6 and abs(lon - want_lon) < 1e-6, sd
                first = [
                    (it.x, it.y)
                    for it in plan.missions[sd][1:]
                    if it.command == MAV_CMD_NAV_WAYPOINT
                ]
                assert got_wp != first  # a new mission, not the first plan's
    finally:
        for p, _ in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
                p.wait(60)
    print(
        f"re-plan sent {replan_s:.1f} s and on every autopilot {on_autopilots_s:.1f} s after "
        f"the second fire report; test {time.monotonic() - t_start:.1f} s"
    )


def plan_north(plan: Any) -> float:
    """The first plan's northernmost survey waypoint (latitude)."""
    from missions.items import MAV_CMD_NAV_WAYPOINT

    return max(
        it.lat_deg
        for items in plan.missions.values()
        for it in items
        if it.command == MAV_CMD_NAV_WAYPOINT
    )


# ---------------------------------------------------------------------- the parts, fast
def test_a_mission_outside_the_envelope_is_refused_before_it_leaves_the_base_station() -> None:
    from groundstation.replan.vehicles import GrpcMissionSink
    from missions.mavlink.envelope import Envelope, EnvelopeError
    from missions.plan_items import sd_mission_items

    route = [destination_deg(*CENTRE, bearing_deg=90.0, distance_m=d) for d in (50.0, 100.0)]
    items = sd_mission_items(home_latlon=CENTRE, route_latlon=route, alt_m=300.0, speed_mps=5.0)
    # Nothing listens at port 1: an RPC would fail with UNAVAILABLE, not the envelope's error.
    sink = GrpcMissionSink({"sd-1": "127.0.0.1:1"}, envelope=Envelope(max_alt_m=120.0))
    with pytest.raises(
        EnvelopeError,
        match=r"item 1: z: 300.0 m above home exceeds the plan's limit of 120 m; nothing was sent",
    ):
        asyncio.run(sink.upload_and_start("sd-1", items))
    sink.close()


def test_only_the_live_sds_fly_a_perimeter_replan(tmp_path: Path) -> None:
    from groundstation.replan.errors import ReplanError
    from groundstation.replan.responder import LossResponder
    from missions.clock import SystemClock
    from missions.fires import resolve_perimeter
    from missions.plan_items import sd_mission_items

    fire = tmp_path / "fire.geojson"
    _square_fire(fire)
    per = resolve_perimeter(fire=None, perimeter_path=fire)
    base = destination_deg(*CENTRE, bearing_deg=270.0, distance_m=600.0)
    corners = [destination_deg(*CENTRE, bearing_deg=b, distance_m=200.0) for b in (45, 135, 225)]
    missions = {
        f"sd-{i}": sd_mission_items(home_latlon=base, route_latlon=[c], alt_m=40.0, speed_mps=5.0)
        for i, c in enumerate(corners, 1)
    }
    sent: dict[str, int] = {}

    class Sink:
        async def upload_and_start(self, drone_id: str, items: Any) -> None:
            sent[drone_id] = len(items)

    live = {"sd-1", "sd-3"}  # sd-2's registry entry expired
    r = LossResponder(
        missions=missions,
        hover={},
        perimeter=per,
        base_latlon=base,
        sd_state=lambda: {sd: (corners[int(sd[-1]) - 1], None) for sd in live},
        sink=Sink(),
        mover=None,  # type: ignore[arg-type]  # no CD is moved by a perimeter re-plan
        clock=SystemClock(),
        live_sds=lambda: live,
    )
    try:
        res = r.follow(per)
        assert res is not None and set(res.uploaded) == set(sent) == live
        assert res.new_waypoints == sum(len(res.parts[sd]) for sd in live) > 100
        live.clear()
        with pytest.raises(ReplanError, match="no live SD"):
            r.follow(per)
    finally:
        r.close()


def test_gs_serve_refuses_a_plan_without_a_fire_or_a_folder_it_did_not_write(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from groundstation.basestation.sdfollow import load_sd_plan
    from groundstation.cli import main
    from missions.planfolder import PlanFolderError

    assert main(["gs", "serve", "--plan", str(tmp_path), "--listen", "127.0.0.1:0"]) == 2
    assert "--plan) needs the fire" in capsys.readouterr().err
    with pytest.raises(PlanFolderError, match=r"no MANIFEST\.json"):
        load_sd_plan(tmp_path)
