"""A CD whose hover mission the base station uploaded (``mission.hover_preloaded`` in its drone
file) reads it back from real ArduCopter and flies it, never uploading it again.

Real parts: ArduCopter SITL (``real_sitl``), the base station's uploader over serial 0 before
the companion connects (as ``emulate --autopilot`` does), and ``aeroresq companion run`` of a
CD drone file. The CD's link goes through a TCP relay that parses what the CD sends: a
``MISSION_COUNT`` would be an upload, ``MISSION_REQUEST_LIST`` is the read-back. The firmware
sends "Flight plan received" only to the link that uploaded, so nothing else would see it.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from companion.deploy.config import load_config
from companion.deploy.fields import ConfigError
from companion.deploy.tomlwrite import dump_config
from missions.missionfiles import MissionFile
from missions.plan_items import CD_SPEED_MPS, cd_mission_items

HOVER = (39.7596, -121.6219)
SPEEDUP = 10.0
CLI = [sys.executable, "-c", "import sys; from groundstation.cli import main; sys.exit(main())"]


def _cd_file(
    tmp_path: Path, *, url: str, preloaded: bool | None, hover: bool = True, groundmap: str = "."
) -> Path:
    mission: dict[str, Any] = {"fire": "paradise", "at": "08:30", "groundmap": groundmap}
    if hover:
        mission["hover"] = list(HOVER)
    if preloaded is not None:
        mission["hover_preloaded"] = preloaded
    p = tmp_path / "cd0.toml"
    p.write_text(
        dump_config(
            {
                "drone": {"id": "cd0", "role": "cd"},
                "mavlink": {"url": url, "system_id": 1, "link_timeout_s": 60.0},
                "store": {"uri": f"sqlite:{tmp_path / 'cd0.sqlite'}"},
                "mission": mission,
                "logging": {"dir": str(tmp_path / "log")},
                "emulation": {"speedup": SPEEDUP},
            }
        )
    )
    return p


def test_hover_preloaded_in_the_drone_file_reaches_the_cd(tmp_path: Path) -> None:
    url = "tcp:127.0.0.1:5760"
    cfg = load_config(_cd_file(tmp_path, url=url, preloaded=True))
    assert cfg.hover_preloaded and cfg.to_cd_config().hover_preloaded
    assert (
        not load_config(_cd_file(tmp_path, url=url, preloaded=None)).to_cd_config().hover_preloaded
    )
    with pytest.raises(ConfigError, match=r"mission\.hover_preloaded"):
        load_config(_cd_file(tmp_path, url=url, preloaded=True, hover=False))
    with pytest.raises(ConfigError, match=r"mission\.hover_preloaded"):
        p = _cd_file(tmp_path, url=url, preloaded=None)
        p.write_text(p.read_text().replace("[mission]", '[mission]\nhover_preloaded = "yes"'))
        load_config(p)


class _Tap(threading.Thread):
    """A TCP relay from a local port to ``target``; counts the MAVLink messages the client sends."""

    def __init__(self, target_port: int) -> None:
        super().__init__(daemon=True)
        self.target_port = target_port
        self.srv = socket.create_server(("127.0.0.1", 0))
        self.port = int(self.srv.getsockname()[1])
        self.sent: dict[str, int] = {}
        self.stop = threading.Event()

    def run(self) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as apm

        parser = apm.MAVLink(None)
        parser.robust_parsing = True
        cli, _ = self.srv.accept()
        up = socket.create_connection(("127.0.0.1", self.target_port))

        def back() -> None:  # autopilot -> companion, as it is
            while not self.stop.is_set():
                try:
                    data = up.recv(65536)
                    if not data:
                        return
                    cli.sendall(data)
                except OSError:  # either side closed
                    return

        threading.Thread(target=back, daemon=True).start()
        while not self.stop.is_set():
            try:
                data = cli.recv(65536)
            except OSError:
                break
            if not data:
                break
            for m in parser.parse_buffer(data) or []:
                self.sent[m.get_type()] = self.sent.get(m.get_type(), 0) + 1
            try:
                up.sendall(data)
            except OSError:
                break
        for s in (cli, up, self.srv):
            s.close()


def _armed(url: str) -> bool:
    """Whether the autopilot at ``url`` (a spare serial port) is armed."""
    from missions.mavlink import LinkConfig, Vehicle

    async def go() -> bool:
        v = await Vehicle.connect(url, config=LinkConfig(connect_timeout_s=60.0))
        try:
            return bool(v.link.state.armed)
        finally:
            await v.close()

    return asyncio.run(go())


def _run_cd(cfg: Path, err: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [*CLI, "companion", "run", "--config", str(cfg)],
        stdout=subprocess.DEVNULL,
        stderr=open(err, "ab"),
        start_new_session=True,
    )


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(60)


def _wait_status(path: Path, proc: subprocess.Popen[bytes], err: Path, ok: Any) -> dict[str, Any]:
    t_end = time.monotonic() + 150.0
    while time.monotonic() < t_end:
        assert proc.poll() is None, err.read_text()[-3000:]
        try:
            st = json.loads(path.read_text())
        except (OSError, ValueError):
            st = None
        if st is not None and ok(st):
            return dict(st)
        time.sleep(0.2)
    raise AssertionError(f"status never matched: {err.read_text()[-3000:]}")


@pytest.mark.real_sitl
@pytest.mark.slow
def test_a_real_cd_flies_the_hover_mission_the_base_station_uploaded(tmp_path: Path) -> None:
    from groundstation.groundmap import ensure_groundmap
    from groundstation.upload.uploader import UploadJob, upload_one
    from missions.mavlink import GCS_CONFIG
    from sitl.arducopter import ArduCopterError, ArduCopterFleet

    try:
        fleet = ArduCopterFleet(instances=1, home=HOVER, speedup=SPEEDUP)
    except ArduCopterError as exc:
        pytest.skip(str(exc))

    def hover_mission(alt_m: float) -> MissionFile:
        return MissionFile(
            items=cd_mission_items(
                home_latlon=HOVER, hover_latlon=HOVER, alt_m=alt_m, speed_mps=CD_SPEED_MPS
            )
        )

    gm = str(ensure_groundmap("paradise"))
    status = tmp_path / "log" / "cd0.status.json"
    with fleet:
        inst = fleet.instances[0]
        spare = f"tcp:127.0.0.1:{inst.port + 3}"  # serial 2: neither the CD's nor the uploader's
        for alt_m, flies in ((40.0, False), (60.0, True)):  # the CD's own hover mission: 60 m
            # The base station's upload, over serial 0 before the companion holds it.
            rep = asyncio.run(
                upload_one(UploadJob("cd0", inst.url, hover_mission(alt_m)), config=GCS_CONFIG)
            )
            assert rep.ok and rep.verified, rep.error
            tap = _Tap(inst.port)
            tap.start()
            url = f"tcp:127.0.0.1:{tap.port}"
            cfg = _cd_file(tmp_path, url=url, preloaded=True, groundmap=gm)
            status.unlink(missing_ok=True)
            err = tmp_path / f"cd0-{alt_m:.0f}.stderr"
            proc = _run_cd(cfg, err)
            try:
                if flies:
                    st = _wait_status(
                        status, proc, err, lambda s: (s.get("position") or [0, 0, 0])[2] > 5.0
                    )
                    assert st["flight_error"] is None
                else:  # another mission on the autopilot: read back, refused, never flown
                    st = _wait_status(status, proc, err, lambda s: s.get("flight_error"))
                    assert "MissionVerifyError" in st["flight_error"], st
                    assert not _armed(spare)
            finally:
                _stop(proc)
                tap.stop.set()
            assert tap.sent.get("MISSION_REQUEST_LIST", 0) >= 1, tap.sent  # it read back
            assert tap.sent.get("MISSION_COUNT", 0) == 0, tap.sent  # it never uploaded
