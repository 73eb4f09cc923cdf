"""An emulation with some drones on real ArduCopter, for the ``real_sitl`` tests here."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest


def run_real_emulation(
    out: Path, *, autopilot: str, fleet: str, duration_s: float, max_time_s: float, speedup: float
) -> dict[str, Any]:
    """Run a Paradise 07:45 emulation into ``out`` with ``--autopilot autopilot``; its report.

    Skips where no ArduCopter SITL binary is found (``sitl.arducopter.find_binary``).
    """
    from sitl.arducopter import ArduCopterError, find_binary
    from sitl.emulate.run import EmulateConfig, run_emulation

    try:
        find_binary()
    except ArduCopterError as exc:
        pytest.skip(str(exc))
    cfg = EmulateConfig(
        fire="paradise",
        at="07:45",
        fleet=fleet,
        duration_s=duration_s,
        max_time_s=max_time_s,
        speedup=speedup,
        ignore_energy=True,
        out=str(out),
        extra={"autopilot": autopilot},
    )
    report: dict[str, Any] = run_emulation(cfg)
    return report
