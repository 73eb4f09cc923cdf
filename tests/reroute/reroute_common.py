"""Helpers of the moving-fire tests (fixtures live in conftest.py)."""

from __future__ import annotations

from companion.cd.coordinator import Coordinator
from missions.clock import VirtualClock

PERSON = (39.7596, -121.6219)
MARGIN_M = 20.0


def admit(cd: Coordinator, lat_deg: float, lon_deg: float) -> str:
    """Detect, route and store one person: the coordinator's handler does all three."""
    return cd.submit(s_id="sd0", t_d_s=cd.clock.wall(), lat_deg=lat_deg, lon_deg=lon_deg).r_id


def walk(cd: Coordinator, seconds: float) -> None:
    """Let the guided walk run ``seconds`` of fleet time."""
    clock = cd.clock
    assert isinstance(clock, VirtualClock)
    for _ in range(int(seconds // cd.walk_interval_s)):
        clock.advance(cd.walk_interval_s)
        cd.track_once()
