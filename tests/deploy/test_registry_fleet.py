"""Drones from their files with ``peers = "registry"``: an SD finds a CD that powered on after it,
and the CD's heartbeats to the base station carry its health, which ``gs drones`` shows.

Real parts: ``aeroresq gs serve`` (the base station, mTLS), ``aeroresq companion run`` of a CD
file (its SQLite store, the Paradise ground map), an SD from its file on a SITL vehicle, and
``aeroresq gs drones --base-station``, all over mutual TLS on loopback.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from deploy_helpers import HOME, sd_file

from companion.deploy.config import load_config
from companion.deploy.hosting import hosted_together
from companion.deploy.joining import sd_registrations
from companion.deploy.tomlwrite import dump_config

sitl_vehicle = pytest.importorskip("sitl.vehicle")
PERSON = (39.7596, -121.6219)  # central Paradise, outside the 08:30 perimeter
CLI = [sys.executable, "-c", "import sys; from groundstation.cli import main; sys.exit(main())"]


def _wait(what: str, fn: Callable[[], Any], timeout_s: float = 60.0) -> Any:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        got = fn()
        if got:
            return got
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def _port(path: Path, proc: subprocess.Popen[bytes], err: Path) -> int:
    def ready() -> int | None:
        assert proc.poll() is None, err.read_text()[-3000:]
        text = path.read_text().strip() if path.exists() else ""
        return int(text) if text else None

    return int(_wait(f"{path.name}", ready, 120.0))


def _cd_file(tmp: Path, bs: str, certs: Path) -> Path:
    from groundstation.groundmap import ensure_groundmap

    p = tmp / "cd0.toml"
    p.write_text(
        dump_config(
            {
                "drone": {"id": "cd0", "role": "cd"},
                "store": {"uri": f"sqlite:{tmp / 'store' / 'cd0.sqlite'}"},
                "mission": {
                    "fire": "paradise",
                    "at": "08:30",
                    "groundmap": str(ensure_groundmap("paradise")),
                    "hover": [39.7740, -121.5710],
                },
                "fleet": {
                    "base_station": bs,
                    "listen": "127.0.0.1:0",
                    "peers": "registry",
                    "heartbeat_interval_s": 20.0,  # 1 s of wall time at speedup 20
                },
                "tls": {"certs_dir": str(certs)},
                "logging": {
                    "dir": str(tmp / "log"),
                    "state_dir": str(tmp / "state"),
                    "port_file": str(tmp / "cd0.port"),
                },
                "emulation": {"speedup": 20.0, "walk_interval_s": 2.0},
            }
        )
    )
    return p


def _gs_drones(bs: str, certs: Path, env: dict[str, str]) -> tuple[int, str]:
    """``aeroresq gs drones --base-station`` as an operator runs it: exit code and text."""
    cmd = [*CLI, "gs", "drones", "--base-station", bs, "--certs", str(certs)]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode in (0, 1), r.stderr
    return r.returncode, r.stdout


def _rows(bs: str, certs: Path) -> dict[str, dict[str, Any]]:
    from groundstation.cli.drones import poll_registry
    from missions.proto.rpc import FleetTLS

    return {r["drone_id"]: r for r in poll_registry(bs, tls=FleetTLS.load(certs, "bs"))}


@pytest.mark.slow
def test_an_sd_finds_a_cd_that_joined_later_and_the_cds_health_reaches_gs_drones(
    tmp_path: Path,
) -> None:
    from companion.sd.runtime import ServiceDroneProcess
    from groundstation.certs import init_fleet

    certs = tmp_path / "certs"
    init_fleet(certs, ["sd0", "cd0", "bs"], days=10)  # a fleet whose certificates run out soon
    env = dict(os.environ, PYTHONPATH=os.environ.get("PYTHONPATH", ""))
    procs: list[subprocess.Popen[bytes]] = []
    bs_err = tmp_path / "bs.stderr"
    bs_proc = subprocess.Popen(
        [*CLI, "gs", "serve", "--listen", "127.0.0.1:0", "--certs", str(certs)]
        + ["--port-file", str(tmp_path / "bs.port")],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=open(bs_err, "wb"),  # noqa: SIM115 - the child holds it
        start_new_session=True,
    )
    procs.append(bs_proc)
    sd_proc: Any = None
    regs: list[Any] = []
    thread = None
    try:
        bs = f"127.0.0.1:{_port(tmp_path / 'bs.port', bs_proc, bs_err)}"
        with sitl_vehicle.SitlFleet(instances=1, home=HOME, speedup=20.0, base_port=0) as fleet:
            # 1. The SD powers on first: no coordinators in its file, the registry's only.
            sd_cfg = load_config(
                sd_file(
                    tmp_path,
                    url=fleet.vehicles[0].url,
                    extra={
                        "fleet": {
                            "coordinators": None,
                            "peers": "registry",
                            "base_station": bs,
                            "heartbeat_interval_s": 20.0,
                        },
                        "tls": {"certs_dir": str(certs)},
                        "logging": {"state_dir": str(tmp_path / "sd-state")},
                        "emulation": {"speedup": 20.0},
                    },
                )
            )
            sd_proc = ServiceDroneProcess(hosted_together([sd_cfg]))
            regs = [r.start() for r in sd_registrations([sd_cfg], sd_proc)]
            thread = threading.Thread(target=sd_proc.run, daemon=True)
            thread.start()
            drone = sd_proc.drones["sd0"]
            assert regs[0].registered.wait(30) and drone.coordinators == []

            # 2. The CD powers on later, from its file, and registers.
            cd_err = tmp_path / "cd0.stderr"
            cd_proc = subprocess.Popen(
                [*CLI, "companion", "run", "--config", str(_cd_file(tmp_path, bs, certs))],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=open(cd_err, "wb"),  # noqa: SIM115 - the child holds it
                start_new_session=True,
            )
            procs.append(cd_proc)
            cd_port = _port(tmp_path / "cd0.port", cd_proc, cd_err)
            coords = _wait("the SD to list cd0", lambda: drone.coordinators, 60.0)
            assert [(c.c_id, c.target) for c in coords] == [("cd0", f"127.0.0.1:{cd_port}")]
            assert (coords[0].lat_deg, coords[0].lon_deg) == (39.7740, -121.5710)  # its hover

            # 3. The SD's detection goes to the CD it found (mTLS), stored in the CD's store.
            drone.outbox.add(
                t_d_s=time.time(), lat_deg=PERSON[0], lon_deg=PERSON[1], conf=0.9, detector="x"
            )
            assert _wait("the detection to be taken", drone.flush_outbox, 30.0) == 1
            from companion.store import open_store

            st = open_store(f"sqlite:{tmp_path / 'store' / 'cd0.sqlite'}")
            assert [r.s_id for r in st.list()] == ["sd0"]
            st.close()
            # The CD took its fleet from the registry: itself and the SD it beats.
            fleet_file = tmp_path / "state" / "cd0.registry-fleet.json"
            _wait("the CD's registry fleet file", fleet_file.is_file)
            got = json.loads(fleet_file.read_text())
            assert set(got["cds"]) == {"cd0"} and got["sds"] == {
                "sd0": f"127.0.0.1:{sd_proc.ports['sd0']}"
            }

            # 4. The base station's view: the CD's health, with its certificates running out.
            def cd_health() -> dict[str, Any] | None:
                row = _rows(bs, certs).get("cd0")
                return row if row and row["health"] else None

            row = _wait("cd0's health at the base station", cd_health, 30.0)
            checks = {c["name"]: c for c in row["health"]["checks"]}
            assert row["role"] == "cd" and row["cert_identity"] == "OU=cd,CN=cd0"
            assert checks["cert_cd0"]["status"] == "warn", checks
            assert "days to expiry" in checks["cert_cd0"]["detail"]
            assert checks["store"]["status"] == "ok", checks
            assert checks["autopilot"]["status"] == "ok" and "disk" in checks
            assert _rows(bs, certs)["sd0"]["role"] == "sd"
            rc, text = _gs_drones(bs, certs, env)
            assert rc == 0, text  # a warning is not a failure
            assert "cd    cd0" in text and "(warn: cert_ca, cert_cd0" in text

            # 5. The CD's store volume goes away: its next heartbeats say so, and gs drones fails.
            (tmp_path / "store" / "cd0.sqlite").unlink()

            def store_failed() -> bool:
                cd = _rows(bs, certs)["cd0"]
                return any(
                    c["name"] == "store" and c["status"] == "fail" for c in cd["health"]["checks"]
                )

            _wait("the store failure at the base station", store_failed, 30.0)
            rc, text = _gs_drones(bs, certs, env)
            assert rc == 1 and "FAIL store: sqlite:" in text and "the store file is gone" in text

            # 6. The CD dies (kill -9): its entry expires and the SD stops sending to it.
            os.killpg(cd_proc.pid, signal.SIGKILL)
            cd_proc.wait(10)
            _wait("the SD to drop cd0", lambda: drone.coordinators == [], 30.0)
    finally:
        for r in regs:
            r.stop()
        if sd_proc is not None:
            sd_proc.stop()
        if thread is not None:
            thread.join(30)
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
                p.wait(60)
