"""The emulation's process helpers: the CLI's command line, waiting for a ready file, status reads."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from missions.errors import AeroResQError


class EmulationError(AeroResQError):
    """A process of the emulated fleet failed to start or died."""


def cli_args(*args: str) -> list[str]:
    """The operator CLI's command line, without relying on PATH."""
    return [
        sys.executable,
        "-c",
        "import sys; from groundstation.cli import main; sys.exit(main())",
        *args,
    ]


def wait_file(path: Path, procs: list[subprocess.Popen[bytes]], timeout_s: float) -> str:
    """The text of ``path`` once it appears; :class:`EmulationError` if a process dies first."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if path.exists():
            return path.read_text()
        for p in procs:
            if p.poll() is not None:
                raise EmulationError(
                    f"process {str(p.args)[-120:]!r} exited with {p.returncode} "
                    f"before it was ready; see the logs in {path.parent}"
                )
        time.sleep(0.05)
    raise EmulationError(f"{path} did not appear within {timeout_s:.0f} s")


def read_json(path: Path) -> dict[str, Any] | None:
    """A status file's JSON, or None while it is missing or half written."""
    try:
        data: dict[str, Any] = json.loads(path.read_text())
        return data
    except (OSError, ValueError):
        return None
