"""Shared fixtures of the coordinator tests: the real fast planner on the Paradise 2 km graph."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.escape import SafeZone, load_groundmap, make_planner
from missions.fires import load_fire


@pytest.fixture(scope="session")
def planner_and_zones(paradise_2km: Path) -> tuple[Any, list[SafeZone]]:
    perimeter = load_fire("paradise", at="08:30")
    gm = load_groundmap(paradise_2km)
    # Safe zones at the four extreme nodes of the 2 km graph (its exits).
    lat, lon = gm.node_lat_deg, gm.node_lon_deg
    idx = [int(np.argmax(lat)), int(np.argmin(lat)), int(np.argmax(lon)), int(np.argmin(lon))]
    zones = [
        SafeZone(id=f"exit{i}", lat_deg=float(lat[j]), lon_deg=float(lon[j]))
        for i, j in enumerate(idx)
    ]
    return make_planner("fast", gm, zones, perimeter=perimeter), zones
