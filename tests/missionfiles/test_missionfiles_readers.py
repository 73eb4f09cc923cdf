"""Our files in third-party readers: pymavlink's mavwp loader and MAVSDK-Python's mission import."""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil, mavwp

from groundstation.planning import FleetPlan
from missions.missionfiles.fields import file_frame


def test_pymavlink_mavwp_loads_our_waypoints(kenneth_plan: FleetPlan, written: Path) -> None:
    for did in ["sd-1", "sd-7", "cd-2"]:
        items = kenneth_plan.mission_file(did).items
        loader = mavwp.MAVWPLoader()
        assert loader.load(str(written / f"{did}.waypoints")) == len(items)
        for it in items:
            w = loader.wp(it.seq)
            assert (w.seq, w.command, w.frame, w.current, w.autocontinue) == (
                it.seq,
                it.command,
                file_frame(it.frame),
                it.current,
                it.autocontinue,
            )
            assert (w.param1, w.param2, w.param3, w.param4, w.z) == pytest.approx(
                (it.param1, it.param2, it.param3, it.param4, it.z)
            )
            if it.frame in (5, 6):
                assert (round(w.x * 1e7), round(w.y * 1e7)) == (it.x, it.y)


def _free_port(kind: int) -> int:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = int(s.getsockname()[1])
    s.close()
    return port


@pytest.fixture(scope="module")
def mavsdk_system() -> Iterator[tuple[Any, asyncio.AbstractEventLoop]]:
    """MAVSDK-Python with its bundled mavsdk_server, fed heartbeats from a pymavlink 'vehicle'."""
    mavsdk = pytest.importorskip("mavsdk_grpc")
    udp = _free_port(socket.SOCK_DGRAM)
    stop = threading.Event()

    def heartbeats() -> None:
        link = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{udp}", source_system=1, source_component=1
        )
        while not stop.is_set():
            link.mav.heartbeat_send(2, 3, 0, 0, 0)  # quadrotor, ArduPilotMega
            time.sleep(0.2)
        link.close()

    t = threading.Thread(target=heartbeats, daemon=True)
    t.start()
    loop = asyncio.new_event_loop()
    system = mavsdk.System(port=_free_port(socket.SOCK_STREAM))
    try:
        loop.run_until_complete(
            asyncio.wait_for(system.connect(system_address=f"udpin://127.0.0.1:{udp}"), 30)
        )
        yield system, loop
    finally:
        stop.set()
        system._stop_mavsdk_server()
        loop.close()
        t.join(timeout=2)


@pytest.mark.mavsdk
def test_mavsdk_imports_our_plan_files(
    mavsdk_system: tuple[Any, asyncio.AbstractEventLoop], kenneth_plan: FleetPlan, written: Path
) -> None:
    system, loop = mavsdk_system
    for did in ["sd-3", "cd-1"]:
        m = kenneth_plan.mission_file(did)
        data = loop.run_until_complete(
            system.mission_raw.import_qgroundcontrol_mission(str(written / f"{did}.plan"))
        )
        got = data.mission_items
        assert len(got) == len(m.items)
        for g, it in zip(got, m.items, strict=True):
            assert (g.seq, g.command, g.x, g.y) == (it.seq, it.command, it.x, it.y)
            assert g.z == pytest.approx(it.z)
            assert (g.param1, g.param2, g.param3, g.param4) == pytest.approx(
                (it.param1, it.param2, it.param3, it.param4)
            )
        assert got[0].frame == 5  # MAVSDK rebuilds home (item 0) from plannedHomePosition, as we do
        assert [(g.x, g.y) for g in data.geofence_items] == [
            (round(a * 1e7), round(b * 1e7)) for a, b in m.fence.inclusion
        ]
        assert all(
            g.command == 5001 and g.param1 == len(m.fence.inclusion) for g in data.geofence_items
        )
        assert [(r.x, r.y) for r in data.rally_items] == [
            (round(a * 1e7), round(b * 1e7)) for a, b, _ in m.rally
        ]


@pytest.mark.mavsdk
def test_mavsdk_mission_planner_import_reads_our_waypoints(
    mavsdk_system: tuple[Any, asyncio.AbstractEventLoop], kenneth_plan: FleetPlan, written: Path
) -> None:
    system, loop = mavsdk_system
    items = kenneth_plan.mission_file("sd-4").items
    data = loop.run_until_complete(
        system.mission_raw.import_mission_planner_mission(str(written / "sd-4.waypoints"))
    )
    # MAVSDK prepends its own home and keeps the file's item 0 as item 1
    got = data.mission_items[1:]
    assert [(g.command, g.x, g.y) for g in got] == [(it.command, it.x, it.y) for it in items]
