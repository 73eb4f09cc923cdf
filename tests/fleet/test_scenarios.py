"""Fault specs, presets, their schedule on virtual time, the network cut, the maps."""

from __future__ import annotations

import socket
import threading
from pathlib import Path

import pytest

from missions.clock import VirtualClock
from sitl.fault_schedule import FaultActions, schedule_faults
from sitl.fault_spec import FaultError, FaultKind, FaultSpec, parse_faults
from sitl.scenarios.faults import PRESETS
from sitl.scenarios.netcut import CutFabric
from sitl.scenarios.plots import plot_hover_map, plot_repartition_map


def test_specs_parse_and_combine_in_time_order() -> None:
    fs = parse_faults(["cut:cd3@240+120,datanode:1@100", "battery:sd5@300", "kill:client@50"])
    assert [(f.kind, f.target, f.at_s, f.duration_s) for f in fs] == [
        ("kill", "client", 50.0, None),
        ("datanode", "1", 100.0, None),
        ("cut", "cd3", 240.0, 120.0),
        ("battery", "sd5", 300.0, None),
    ]
    assert str(fs[2]) == "cut:cd3@240+120"
    assert fs[2].for_vehicle("cd3").kind is FaultKind.LINK  # type: ignore[union-attr]
    assert fs[1].for_vehicle("1") is None
    lat = FaultSpec.parse("latency:cd1@50+30=250")
    assert lat.params == {"ms": 250.0}


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("explode:cd1@3", "unknown fault kind"),
        ("kill cd1", "expected KIND:TARGET@AT"),
        ("datanode:cdx@30", "node index"),
        ("battery:sd1@30+5", "permanent"),
        ("kill:cd1@10+5", "permanent"),
        ("kill:cd1@-3", "parse"),
    ],
)
def test_bad_specs_say_what_is_wrong(text: str, needle: str) -> None:
    with pytest.raises(FaultError, match=needle):
        FaultSpec.parse(text)


def test_presets_match_the_paper() -> None:
    assert [(f.kind, f.target, f.at_s) for f in PRESETS["A"].parsed()] == [
        ("kill", "client", 240.0)
    ]
    assert [(f.kind, f.target) for f in PRESETS["B"].parsed()] == [("kill", "server")]
    c = PRESETS["C"].parsed()
    assert [f.target for f in c] == ["client", "client"] and c[1].at_s - c[0].at_s == 360.0
    assert all(p.fleet == "large" for p in PRESETS.values())


def test_schedule_fires_on_time_resolves_aliases_late_and_heals_cuts() -> None:
    clock = VirtualClock()
    log: list[tuple[float, str, str]] = []
    current_client = ["cd0"]

    def act(name: str):  # type: ignore[no-untyped-def]
        return lambda d: log.append((clock.monotonic(), name, str(d)))

    actions = FaultActions(
        kill=act("kill"),
        cut=act("cut"),
        restore=act("restore"),
        stop_datanode=act("datanode"),
        resolve=lambda t: current_client[0] if t == "client" else t,
    )
    sched = schedule_faults(
        ["kill:client@240", "kill:client@600", "cut:cd5@300+60", "datanode:2@100"],
        clock=clock,
        actions=actions,
        start=False,
    )
    for _ in range(700):
        clock.advance(1.0)
        sched.run_due()
        if log and log[-1][1] == "kill" and log[-1][2] == "cd0":
            current_client[0] = "cd1"  # the emulation's election result
    assert log == [
        (100.0, "datanode", "2"),
        (240.0, "kill", "cd0"),
        (300.0, "cut", "cd5"),
        (360.0, "restore", "cd5"),
        (600.0, "kill", "cd1"),
    ]
    sched.record_detection("cd0", detected_at_mono_s=250.5, reassigned=12, rebalance_ms=3.2)
    e = sched.entries()
    assert e[1] == {
        "kind": "kill",
        "drone": "cd0",
        "at_s": 240.0,
        "detected_after_s": 10.5,
        "reassigned": 12,
        "rebalance_ms": 3.2,
        "lost": 0,
        "recovered_by": None,
    }
    assert e[3]["detected_after_s"] is None


def test_a_kind_the_emulation_cannot_inject_is_refused_up_front() -> None:
    with pytest.raises(FaultError, match="cannot inject 'cut'"):
        schedule_faults(["cut:cd1@5+5"], clock=VirtualClock(), actions=FaultActions(), start=False)


def test_schedule_thread_runs_on_its_clock() -> None:
    clock = VirtualClock()  # sleep() advances it, so the thread finishes at once
    hit = threading.Event()
    sched = schedule_faults(
        ["kill:cd2@30"], clock=clock, actions=FaultActions(kill=lambda d: hit.set())
    )
    assert hit.wait(5)
    sched.stop()
    assert sched.entries()[0]["drone"] == "cd2"


def _echo_server() -> tuple[socket.socket, int]:
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()

    def serve() -> None:
        while True:
            try:
                c, _ = srv.accept()
            except OSError:
                return
            threading.Thread(
                target=lambda c=c: [c.sendall(d) for d in iter(lambda: c.recv(4096), b"")],
                daemon=True,
            ).start()

    threading.Thread(target=serve, daemon=True).start()
    return srv, srv.getsockname()[1]


def test_cut_is_silence_not_a_closed_socket_and_heal_delivers_late_bytes() -> None:
    srv, port = _echo_server()
    fab = CutFabric()
    try:
        p = fab.route("cd1", "cd2", ("127.0.0.1", port))
        s = socket.create_connection(("127.0.0.1", p), timeout=2)
        s.sendall(b"ping")
        assert s.recv(4) == b"ping"
        fab.cut("cd2")
        s.sendall(b"lost?")
        s.settimeout(0.4)
        with pytest.raises(TimeoutError):
            s.recv(16)  # no answer, and no EOF either
        fab.heal("cd2")
        s.settimeout(2)
        assert s.recv(16) == b"lost?"
        s.close()
    finally:
        fab.close()
        srv.close()


def test_maps_are_written(tmp_path: Path) -> None:
    before = {"cd0": (34.05, -118.55), "cd1": (34.07, -118.52), "cd2": (34.06, -118.50)}
    after = {"cd1": (34.06, -118.54), "cd2": (34.06, -118.51)}
    out = plot_hover_map(before=before, after=after, lost=["cd0"], path=tmp_path / "hover.png")
    assert out.stat().st_size > 5000
    parts = {
        "sd0": [(34.05 + i * 1e-3, -118.55) for i in range(20)],
        "sd1": [(34.06, -118.52 + i * 1e-3) for i in range(20)],
    }
    out2 = plot_repartition_map(
        before=parts,
        after={"sd1": parts["sd0"] + parts["sd1"]},
        lost=["sd0"],
        positions={"sd1": (34.06, -118.52)},
        path=tmp_path / "rep.png",
    )
    assert out2.stat().st_size > 5000


def test_emulation_actions_hit_the_sitl_vehicles_the_fabric_and_the_process() -> None:
    from sitl.scenarios.actions import emulation_actions
    from sitl.vehicle import SitlFleet

    killed: list[str] = []
    fab = CutFabric()
    try:
        with SitlFleet(instances=3, base_port=0, speedup=10.0) as sitl:
            actions = emulation_actions(
                vehicle_index={"cd0": 0, "cd1": 1, "sd0": 2},
                sitl=sitl,
                kill_process=killed.append,
                fabric=fab,
                client=lambda: "cd0",
                servers=lambda: ["cd1"],
            )
            clock = VirtualClock()
            sched = schedule_faults(
                ["kill:client@10", "cut:server@20+30", "battery:sd0@25", "latency:sd0@5=250"],
                clock=clock,
                actions=actions,
                start=False,
            )
            clock.advance(26)
            sched.run_due()
            st = sitl.states()
            assert killed == ["cd0"] and st[0].killed
            assert fab.is_cut("cd1", "cd0") and not st[1].link_up
            assert st[2].battery_failsafe is not None or st[2].battery_remaining_pct < 5
            assert st[2].latency_ms == 250.0
            clock.advance(30)
            sched.run_due()
            assert sitl.states()[1].link_up and not fab.is_cut("cd1", "cd0")
            assert [e["drone"] for e in sched.entries()] == ["sd0", "cd0", "cd1", "sd0"]
    finally:
        fab.close()


@pytest.mark.parametrize("name", ["C", "P"])
def test_presets_on_the_fleet_logic_report_every_failure_with_nothing_lost(
    name: str, tmp_path: Path
) -> None:
    from companion.store.sqlite import SQLiteRequestStore
    from sitl.scenarios.preset_run import run_preset

    store = SQLiteRequestStore(tmp_path / "r.db")
    try:
        run = run_preset(name, store=store, rate_scale=0.05, progress=False)
    finally:
        store.close()
    faults = PRESETS[name].parsed()
    assert [(e["kind"], e["at_s"]) for e in run.failures] == [(f.kind, f.at_s) for f in faults]
    for e in run.failures:
        # Paper timing: 30 s beats, 3 misses: lost after 90-120 s of silence, never before.
        assert e["detected_after_s"] is not None and 90.0 <= e["detected_after_s"] <= 120.0
        assert e["reassigned"] > 0 and e["lost"] == 0
    assert run.lost == 0 and run.duplicated == 0 and run.requests_total > 100
    if name == "C":
        assert [e["drone"] for e in run.failures] == [
            "cd0",
            "cd1",
        ]  # the client, then the new client
        assert "cd2:client@690s/t3" in run.roles
    else:
        assert any(r.startswith("cd3:evicted") for r in run.roles)
        assert run.open_by_cd["cd3"] == 0
