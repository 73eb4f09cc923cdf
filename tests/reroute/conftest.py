"""Fixtures of the moving-fire tests: a real coordinator (fast planner, SQLite) on the Paradise 2 km graph."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from reroute_common import MARGIN_M

from companion.cd.coordinator import Coordinator
from companion.escape import SafeZone, load_groundmap, make_planner
from companion.escape.groundmap import GroundMap
from companion.store import open_store
from missions.clock import VirtualClock
from missions.fires import load_fire


@pytest.fixture(scope="session")
def groundmap_2km(paradise_2km: Path) -> GroundMap:
    return load_groundmap(paradise_2km)


@pytest.fixture(scope="session")
def zones_2km(groundmap_2km: GroundMap) -> list[SafeZone]:
    # the four extreme nodes of the 2 km graph (its exits)
    lat, lon = groundmap_2km.node_lat_deg, groundmap_2km.node_lon_deg
    idx = [int(np.argmax(lat)), int(np.argmin(lat)), int(np.argmax(lon)), int(np.argmin(lon))]
    return [
        SafeZone(id=f"exit{i}", lat_deg=float(lat[j]), lon_deg=float(lon[j]))
        for i, j in enumerate(idx)
    ]


@pytest.fixture()
def coordinator(
    groundmap_2km: GroundMap, zones_2km: list[SafeZone], tmp_path: Path
) -> Iterator[Coordinator]:
    """A coordinator driven by hand: no threads, a virtual clock, a real SQLite store."""
    planner = make_planner(
        "fast",
        groundmap_2km,
        zones_2km,
        perimeter=load_fire("paradise", at="08:30"),
        buffer_m=MARGIN_M,
    )
    store = open_store(f"sqlite:{tmp_path / 'cd0.sqlite'}")
    cd = Coordinator(
        c_id="cd0", planner=planner, store=store, clock=VirtualClock(), safe_zones=zones_2km
    )
    yield cd
    store.close()
