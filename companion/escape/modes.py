"""How evacuees travel: on foot or by car, and what an edge costs each of them.

=====  ==========================================================================
mode   travel time on an edge
=====  ==========================================================================
foot   ``length / FOOT_SPEED_MPS`` (1.35 m/s, the middle of the 1.2-1.5 m/s range
       used for pedestrian evacuation); motorways are not walkable.
car    ``length / speed``, the edge's ``speed_kph`` from its OSM ``maxspeed`` or,
       where missing, the mean of its highway class in the same graph (osmnx
       ``add_edge_speeds``), else :data:`HIGHWAY_SPEED_KPH`; times the BPR factor
       of :mod:`companion.escape.congestion` when the fleet's load is known.
=====  ==========================================================================

Cars drive both ways on every road: the Camp Fire evacuation ran contraflow on
the Skyway and Clark Road, and a one-way rule inside a burning town is not what
limits an evacuee. The walk from a person to the first road node (and from the
last node to a refuge) is at foot speed for both modes.
"""

from __future__ import annotations

import hashlib
from typing import Any, Literal, TypeAlias

import numpy as np
from numpy.typing import NDArray

from missions.errors import InputError

Mode: TypeAlias = Literal["foot", "car"]
MODES: tuple[Mode, ...] = ("foot", "car")
FOOT_SPEED_MPS = 1.35
CONNECTOR_SPEED_MPS = FOOT_SPEED_MPS
NOT_WALKABLE = frozenset({"motorway", "motorway_link"})
NOT_DRIVABLE = frozenset({"footway", "path", "pedestrian", "steps", "cycleway", "bridleway"})

# fallback free-flow speeds (km/h) by OSM highway class, for classes with no maxspeed in the graph
HIGHWAY_SPEED_KPH: dict[str, float] = {
    "motorway": 105.0,
    "motorway_link": 70.0,
    "trunk": 90.0,
    "trunk_link": 60.0,
    "primary": 72.0,
    "primary_link": 50.0,
    "secondary": 64.0,
    "secondary_link": 45.0,
    "tertiary": 56.0,
    "tertiary_link": 40.0,
    "unclassified": 48.0,
    "residential": 40.0,
    "living_street": 16.0,
    "service": 24.0,
    "track": 16.0,
}
DEFAULT_SPEED_KPH = 40.0


def check_mode(mode: str) -> Mode:
    """``mode`` as a :data:`Mode`, or an InputError naming the choices."""
    if mode == "foot":
        return "foot"
    if mode == "car":
        return "car"
    raise InputError(f"unknown travel mode {mode!r}; choose foot or car")


def class_speed_kph(highway: str) -> float:
    return HIGHWAY_SPEED_KPH.get(highway, DEFAULT_SPEED_KPH)


def edge_speeds_kph(groundmap: Any) -> NDArray[np.float64]:
    """Per-edge car speed: the artifact's ``edge_speed_kph`` where known, else its class default."""
    classes = list(groundmap.meta.get("highway_classes", []))
    hw = groundmap.edge_highway
    fallback = np.array([class_speed_kph(c) for c in classes] or [DEFAULT_SPEED_KPH])
    base = fallback[np.clip(hw, 0, len(fallback) - 1)]
    got = getattr(groundmap, "edge_speed_kph", None)
    if got is None:
        return np.asarray(base, dtype=np.float64)
    got = np.asarray(got, dtype=np.float64)
    out: NDArray[np.float64] = np.where(np.isfinite(got) & (got > 0), got, base)
    return out


def edge_allowed(groundmap: Any, mode: Mode) -> NDArray[np.bool_]:
    """Which edges the mode may use."""
    classes = list(groundmap.meta.get("highway_classes", []))
    banned = NOT_WALKABLE if mode == "foot" else NOT_DRIVABLE
    bad = np.array([c in banned for c in classes] or [False])
    out: NDArray[np.bool_] = ~bad[np.clip(groundmap.edge_highway, 0, len(bad) - 1)]
    return out


def edge_time_s(groundmap: Any, mode: Mode) -> NDArray[np.float64]:
    """Free-flow travel time of each edge for ``mode`` (inf where the mode may not go)."""
    length = groundmap.edge_length_m
    speed = FOOT_SPEED_MPS if mode == "foot" else edge_speeds_kph(groundmap) / 3.6
    t = length / speed
    out: NDArray[np.float64] = np.where(edge_allowed(groundmap, mode), t, np.inf)
    return out


def max_speed_mps(groundmap: Any, mode: Mode) -> float:
    """The fastest a mode moves anywhere on the map (keeps the A* heuristic admissible)."""
    if mode == "foot":
        return FOOT_SPEED_MPS
    return max(float(edge_speeds_kph(groundmap).max()) / 3.6, CONNECTOR_SPEED_MPS)


def request_mode(r_id: str, *, car_share: float) -> Mode:
    """The travel mode of a request, drawn by ``car_share`` from a hash of its id.

    Deterministic: every coordinator (and a failover's new owner) draws the same mode
    for the same request without the mode having to travel with it.
    """
    u = int.from_bytes(hashlib.sha256(r_id.encode()).digest()[:8], "big") / 2.0**64
    return "car" if u < car_share else "foot"


# a car's trip speed where its planned route is not known (a request taken over in a failover):
# 40 km/h, the residential mean of the Paradise graph
DEFAULT_CAR_TRIP_MPS = 11.0
