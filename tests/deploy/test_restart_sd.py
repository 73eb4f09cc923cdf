"""An SD started from its file, killed with -9 while no CD answers, and started again (what
``Restart=on-failure`` does) resends its durable outbox: every detection stored once.

Real parts: ``aeroresq companion run`` of an SD file (labelled frames, the replay detector, a
SITL vehicle over TCP, its mission assigned over gRPC) and of a CD file (SQLite store, the
Paradise ground map), the SD's SQLite outbox in ``[logging] state_dir``.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sqlite3
import subprocess
from pathlib import Path
from typing import Any

import pytest
from deploy_helpers import HOME, sd_file, start_cli, wait_for

from companion.deploy.tomlwrite import dump_config

sitl_vehicle = pytest.importorskip("sitl.vehicle")


def _free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = int(s.getsockname()[1])
    s.close()  # nothing listens there until the CD comes up
    return port


def _run(cfg: Path, name: str) -> tuple[subprocess.Popen[bytes], Path]:
    return start_cli(
        ["companion", "run", "--config", str(cfg)], cfg.parent / f"{name}.stderr", append=True
    )


def _json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _rows(outbox: Path, sql: str) -> list[tuple[Any, ...]]:
    db = sqlite3.connect(outbox)
    try:
        return list(db.execute(sql))
    finally:
        db.close()


def _pending(outbox: Path) -> dict[str, str]:
    """detection id -> proposed rID of what still waits for a coordinator."""
    return dict(_rows(outbox, "SELECT detection_id, r_id FROM outbox"))  # type: ignore[arg-type]


@pytest.mark.slow
def test_an_sd_killed_with_sigkill_resends_its_outbox_once_restarted(tmp_path: Path) -> None:
    from groundstation.basestation.station import assign_missions
    from groundstation.groundmap import ensure_groundmap
    from missions.geodesy import destination_deg
    from missions.plan_items import sd_mission_items

    cd_port = _free_port()
    cd_file = tmp_path / "cd0.toml"
    cd_file.write_text(
        dump_config(
            {
                "drone": {"id": "cd0", "role": "cd"},
                "store": {"uri": f"sqlite:{tmp_path / 'cd0.sqlite'}"},
                "mission": {
                    "fire": "paradise",
                    "at": "08:30",
                    "groundmap": str(ensure_groundmap("paradise")),
                },
                "fleet": {"listen": f"127.0.0.1:{cd_port}"},
                "logging": {
                    "dir": str(tmp_path / "cdlog"),
                    "port_file": str(tmp_path / "cd0.port"),
                },
                "emulation": {"speedup": 10.0},
            }
        )
    )
    procs: list[subprocess.Popen[bytes]] = []
    with sitl_vehicle.SitlFleet(instances=1, home=HOME, speedup=10.0, base_port=0) as fleet:
        sd_cfg = sd_file(
            tmp_path,
            url=fleet.vehicles[0].url,
            extra={
                "fleet": {
                    "coordinators": [
                        {
                            "c_id": "cd0",
                            "target": f"127.0.0.1:{cd_port}",
                            "lat_deg": HOME[0],
                            "lon_deg": HOME[1],
                        }
                    ]
                },
                "logging": {
                    "state_dir": str(tmp_path / "state"),
                    "port_file": str(tmp_path / "sd.ports"),
                },
                "emulation": {"speedup": 10.0},
            },
        )
        status = tmp_path / "log" / "sd0.status.json"
        outbox = tmp_path / "state" / "sd0.outbox.sqlite"
        try:
            # 1. The SD flies its mission; the CD it names is down: detections wait in the outbox.
            sd, sd_err = _run(sd_cfg, "sd0")
            procs.append(sd)
            ports = wait_for("the SD's port", lambda: _json(tmp_path / "sd.ports"), sd, sd_err)
            route = [
                destination_deg(HOME[0], HOME[1], bearing_deg=90.0, distance_m=d)
                for d in (100.0, 200.0, 300.0, 400.0)
            ]
            items = sd_mission_items(
                home_latlon=HOME, route_latlon=route, alt_m=30.0, speed_mps=5.0
            )
            assign_missions(
                {"sd0": items},
                {"sd0": f"127.0.0.1:{ports['sd0']}"},
                speed_mps=5.0,
                version="t1",
            )

            def pending() -> int:
                st = _json(status) or {}
                return int(
                    ((st.get("drones") or {}).get("sd0") or {}).get("outbox", {}).get("pending", 0)
                )

            wait_for("detections in the outbox", lambda: pending() >= 3, sd, sd_err)
            os.killpg(sd.pid, signal.SIGKILL)  # no drain, no goodbye
            sd.wait(10)
            waiting = _pending(outbox)
            assert len(waiting) >= 3

            # 2. The CD comes up; the SD is started again from the same file, as systemd does.
            cd, cd_err = _run(cd_file, "cd0")
            procs.append(cd)
            wait_for("the CD's port", lambda: (tmp_path / "cd0.port").exists(), cd, cd_err)
            sd, sd_err = _run(sd_cfg, "sd0")
            procs.append(sd)
            wait_for("the outbox to empty", lambda: not _pending(outbox), sd, sd_err)
        finally:
            for p in procs:
                if p.poll() is None:
                    os.killpg(p.pid, signal.SIGTERM)
                    p.wait(60)
    from companion.store import open_store

    store = open_store(f"sqlite:{tmp_path / 'cd0.sqlite'}")
    try:
        stored = sorted(r.r_id for r in store.list() if r.s_id == "sd0")
    finally:
        store.close()
    # Every detection the killed SD left unacknowledged was taken by cd0: stored under the
    # rID the outbox proposed, or merged into a stored request of the same person (dedup).
    acked = {
        d: (r, taken, bool(dup))
        for d, r, taken, dup in _rows(
            outbox, "SELECT detection_id, r_id, taken_by, duplicate FROM acked"
        )
    }
    assert set(waiting) <= set(acked)
    for det, r_id in waiting.items():
        got_r, taken, dup = acked[det]
        assert taken == "cd0" and got_r in stored
        assert dup or got_r == r_id
    assert stored == sorted({acked[d][0] for d in waiting})  # nothing else, nothing twice
