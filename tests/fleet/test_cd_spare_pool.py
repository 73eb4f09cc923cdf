"""The pool's CD spares: a CD handoff takes a CD spare only, its climb is not its hover
drain, the SDs' coordinators files follow the spare into the old CD's place, and the spare
joins the running heartbeat view without an election of its own."""

from __future__ import annotations

import json
import os
from pathlib import Path

from companion.fleet.election import Role as FleetRole
from companion.fleet.heartbeat import HeartbeatConfig
from companion.fleet.local import LocalFleet
from companion.fleet.membership import CoordinatorNode
from companion.sd.runtime import CoordinatorsFollower
from groundstation.replan.battery import BatteryWatch, Role, SpareHandoff, SparePool
from missions.clock import VirtualClock
from missions.energy import Airframe
from missions.geodesy import destination_deg
from sitl.emulate.cd_spares import swap_coordinator

HOME = (39.7596, -121.6219)
FAR = destination_deg(*HOME, bearing_deg=0.0, distance_m=3000.0)


def test_a_cd_takes_a_cd_spare_and_an_sd_an_sd_spare() -> None:
    pool = SparePool(ready=["sd9", "cd9"], roles={"sd9": Role.SD, "cd9": Role.CD})
    w = BatteryWatch(airframe=Airframe(), base=HOME, pool=pool, margin_s=60.0)
    for k in range(5):  # a CD sorted first, both 24 % left, 3 km out
        w.observe("cd1", role=Role.CD, t_s=10.0 * k, battery_pct=24.0 - 0.1 * k, position=FAR)
        w.observe("sd1", role=Role.SD, t_s=10.0 * k, battery_pct=24.0 - 0.1 * k, position=FAR)
    got = {d.old: d for d in w.decide(now_s=40.0)}
    assert isinstance(got["cd1"], SpareHandoff) and got["cd1"].spare == "cd9"
    assert isinstance(got["sd1"], SpareHandoff) and got["sd1"].spare == "sd9"
    # Back from charging, each is a spare for its own role again.
    assert pool.take(now_s=1e9, role=Role.SD) == "sd1"
    assert pool.take(now_s=1e9, role=Role.SD) is None  # cd1 is no SD spare


def test_a_cds_climb_is_not_its_hover_drain() -> None:
    w = BatteryWatch(airframe=Airframe(), base=HOME, pool=SparePool())
    for k in range(4):  # climbing: 2 % per 10 s
        w.observe("cd1", role=Role.CD, t_s=10.0 * k, battery_pct=99 - 2 * k, on_station=False)
    assert w.estimate("cd1").measured_s is None
    for k in range(4, 8):  # on station: 0.2 % per 10 s
        w.observe("cd1", role=Role.CD, t_s=10.0 * k, battery_pct=93 - 0.2 * (k - 4))
    est = w.estimate("cd1")
    assert est.measured_s is not None and est.measured_s > 3000.0  # ~73 % at 0.02 %/s


def test_the_spare_takes_the_old_cds_place_in_the_sds_coordinators(tmp_path: Path) -> None:
    (tmp_path / "status").mkdir()
    peers = [
        {"c_id": c, "target": f"127.0.0.1:{5000 + i}", "lat_deg": 39.7 + i, "lon_deg": -121.6}
        for i, c in enumerate(("cd0", "cd1"))
    ]
    path = tmp_path / "status" / "coordinators-sdp0.json"
    path.write_text(json.dumps(peers))
    os.utime(path, ns=(1, 1))  # an old version: the rewrite changes the mtime
    follow = CoordinatorsFollower(path)
    assert follow.poll() is None  # unchanged
    done = swap_coordinator(
        out=tmp_path, old="cd1", new="cd3", target="127.0.0.1:6000", route=lambda s, d, t: t
    )
    assert done == [path]
    got = follow.poll()
    assert got is not None and [(c.c_id, c.target, c.lat_deg) for c in got] == [
        ("cd0", "127.0.0.1:5000", 39.7),
        ("cd3", "127.0.0.1:6000", 40.7),  # cd1's hover point
    ]
    assert follow.poll() is None


def test_a_spare_cd_joins_the_running_view_without_an_election() -> None:
    cfg = HeartbeatConfig(interval_s=2.0, miss_count=3)
    f = LocalFleet(cd_ids=["cd0", "cd1", "cd2"], clock=VirtualClock(), config=cfg)
    f.step(3)
    spare = CoordinatorNode(
        cd_id="cd3",
        members=["cd0", "cd1", "cd2", "cd3"],
        clock=f.clock,
        transport=f.network.endpoint("cd3"),
        load_fn=lambda: 0.0,
        config=cfg,
        joining=True,
    )
    f.nodes["cd3"] = spare
    f.network.register_cd("cd3", spare.handle_beat)
    f.step(10)  # longer than its silence window: a joiner still does not stand
    assert spare.role is FleetRole.SERVER and spare.term == 1 and spare.client_id is None
    assert [n.join("cd3") for n in f.nodes.values() if n.cd_id != "cd3"] == [True] * 3
    f.step(3)
    assert f.clients(acting=True) == ["cd0"] and {n.term for n in f.alive()} == {1}
    assert all(n.members == ("cd0", "cd1", "cd2", "cd3") for n in f.alive())
    assert spare.client_id == "cd0" and not spare.joining and f.losses == []
    # The old CD leaves (its RTL): dropped at once, as a goodbye; the spare stays.
    f.nodes["cd1"].leave("sent home: replaced by cd3")
    f.step(2)
    assert [(lo.cd_id, lo.leaving) for lo in f.losses] == [("cd1", True)]
    assert all(n.members == ("cd0", "cd2", "cd3") for n in f.alive() if n.cd_id != "cd1")
