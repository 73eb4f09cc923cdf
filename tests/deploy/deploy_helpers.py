"""Drone files for the deploy tests: written into tmp dirs, pointing at real SITL vehicles."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion.deploy.tomlwrite import dump_config

REPO = Path(__file__).resolve().parents[2]
IMAGES = REPO / "sitl" / "emulate" / "images"
HOME = (39.7596, -121.6219)
CLI = [sys.executable, "-c", "import sys; from groundstation.cli import main; sys.exit(main())"]


def start_cli(
    argv: list[str], err: Path, *, append: bool = False
) -> tuple[subprocess.Popen[bytes], Path]:
    """``aeroresq ARGV`` as its own process group (``os.killpg`` ends it), stderr to ``err``."""
    proc = subprocess.Popen(
        [*CLI, *argv],
        env=dict(os.environ, PYTHONPATH=os.environ.get("PYTHONPATH", "")),
        stdout=subprocess.DEVNULL,
        stderr=open(err, "ab" if append else "wb"),  # noqa: SIM115 - the child holds it
        start_new_session=True,
    )
    return proc, err


def sd_file(
    tmp: Path,
    *,
    sd: str = "sd0",
    url: str,
    extra: dict[str, dict[str, Any]] | None = None,
    name: str | None = None,
) -> Path:
    """An SD drone file on the emulation's labelled frames and the replay detector."""
    sections: dict[str, dict[str, Any]] = {
        "drone": {"id": sd, "role": "sd"},
        "mavlink": {"url": url, "link_timeout_s": 3.0},
        "camera": {"source": "labelled", "path": str(IMAGES)},
        "model": {"backend": "replay"},
        "mission": {"duration_s": 60.0},
        "fleet": {
            "coordinators": [
                {"c_id": "cd0", "target": "127.0.0.1:1", "lat_deg": HOME[0], "lon_deg": HOME[1]}
            ]
        },
        "logging": {"dir": str(tmp / "log")},
    }
    for k, v in (extra or {}).items():
        sections.setdefault(k, {}).update(v)
        sections[k] = {kk: vv for kk, vv in sections[k].items() if vv is not None}
    p = tmp / (name or f"{sd}.toml")
    p.write_text(dump_config(sections))
    return p


def encode_video(shared_data: Path, out: Path, *, n: int = 24, fps: float = 12.0) -> Path:
    """An MJPG video of ``n`` real thermal frames from the shared data set (skip without it)."""
    import pytest

    cv2 = pytest.importorskip("cv2", reason="the camera extra (opencv-python-headless)")
    val = sorted((shared_data / "thermal-persons" / "images" / "val").glob("*.jpg"))
    if len(val) < n:
        pytest.skip(f"need {n} thermal frames in {shared_data}/thermal-persons/images/val")
    w = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"MJPG"), fps, (320, 256))
    for p in val[:n]:
        w.write(cv2.resize(cv2.imread(str(p)), (320, 256)))
    w.release()
    return out


def wait_for(
    what: str,
    fn: Callable[[], Any],
    proc: subprocess.Popen[bytes],
    err: Path,
    timeout_s: float = 120.0,
) -> Any:
    """``fn()``'s first truthy answer while ``proc`` lives (its stderr ``err`` in the failure)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        assert proc.poll() is None, err.read_text()[-3000:]
        got = fn()
        if got:
            return got
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}: {err.read_text()[-2000:]}")
