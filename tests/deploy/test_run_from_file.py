"""``companion run --config``: an SD from its drone file, a real camera file, health in its heartbeat."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest
from deploy_helpers import HOME, encode_video, sd_file

from companion.deploy.config import load_config
from companion.deploy.hosting import hosted_together

sitl_vehicle = pytest.importorskip("sitl.vehicle")


@pytest.mark.slow
def test_an_sd_from_its_file_reports_health_the_base_station_shows(
    tmp_path: Path, shared_data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from companion.sd.runtime import ServiceDroneProcess
    from groundstation.cli.drones import _health_text, poll_sds

    video = encode_video(shared_data, tmp_path / "flight.avi")
    with sitl_vehicle.SitlFleet(instances=1, home=HOME, speedup=10.0, base_port=0) as fleet:
        path = sd_file(
            tmp_path,
            url=fleet.vehicles[0].url,
            extra={
                "camera": {"source": "file", "path": str(video), "fps": 5.0, "loop": True},
                "model": {"backend": "onnx"},
                "emulation": {"speedup": 10.0},
            },
        )
        sd = hosted_together([load_config(path)])
        assert sd.mission_timeout_s == 86400.0  # the file's default: a drone waits a day
        sd.mission_timeout_s = 8.0  # no mission comes: the drone threads end after this
        proc = ServiceDroneProcess(sd)
        t = threading.Thread(target=proc.run, daemon=True)
        t.start()
        try:
            target = {"sd0": f"127.0.0.1:{proc.ports['sd0']}"}
            t_end = time.monotonic() + 30
            while time.monotonic() < t_end:
                rows = poll_sds(target)
                checks = {c["name"]: c for c in (rows[0].get("health") or {}).get("checks", [])}
                if checks.get("gps", {}).get("status") == "ok" and "0 frames" not in checks.get(
                    "camera", {}
                ).get("detail", "0 frames"):
                    break
                time.sleep(0.5)
            # The operator's command (docs/deploy.md, section 5) on the same fleet file.
            from groundstation.cli import main

            (tmp_path / "fleet.json").write_text(json.dumps({"cds": {}, "sds": target}))
            capsys.readouterr()
            rc = main(["gs", "drones", "--fleet", str(tmp_path / "fleet.json")])
            out = capsys.readouterr().out
        finally:
            proc.stop()
            t.join(30)
    row = rows[0]
    assert row["health"]["ok"], row
    assert (
        checks["autopilot"]["status"] == "ok" and "firmware 4.8.0" in checks["autopilot"]["detail"]
    )
    assert checks["camera"]["status"] == "ok" and "frames captured" in checks["camera"]["detail"]
    assert checks["model"]["detail"].startswith("person+fire@onnx")
    assert {"disk", "certs"} <= set(checks)
    assert _health_text(row).startswith("OK")
    assert rc == 0 and out.split()[:2] == ["sd0", target["sd0"]] and "OK" in out
    # The drone's link used the file's identity: component 191 in the vehicle's system.
    link = proc.flights["sd0"].vehicle.link  # type: ignore[attr-defined]
    assert link.mav.srcComponent == 191 and link.mav.srcSystem == 1
