"""Car speeds and lane counts from OSM tags, for the ground-map build.

Speeds follow osmnx ``add_edge_speeds``: an edge's ``maxspeed`` (mph converted),
else the mean ``maxspeed`` of its highway class in the same graph; a class with
no ``maxspeed`` anywhere gets :data:`companion.escape.modes.HIGHWAY_SPEED_KPH`.
"""

from __future__ import annotations

import logging
import math
import re
from typing import Any

import networkx as nx

from companion.escape.modes import class_speed_kph
from groundstation.groundmap.osm import highway_of

log = logging.getLogger(__name__)


def add_car_speeds(G: nx.MultiDiGraph) -> nx.MultiDiGraph:
    """``speed_kph`` on every edge of ``G`` (in place; also returned)."""
    if G.number_of_edges() == 0:
        return G
    try:
        # deferred: loads PIL, geopandas, matplotlib, ... only when needed
        import osmnx as ox

        ox.routing.add_edge_speeds(G)
    except Exception as exc:  # a graph osmnx cannot tabulate: class defaults only
        log.warning("osmnx add_edge_speeds failed (%s); using highway-class speeds", exc)
    for _, _, d in G.edges(data=True):
        v = d.get("speed_kph")
        try:
            ok = v is not None and math.isfinite(float(v)) and float(v) > 0
        except (TypeError, ValueError):
            ok = False
        if not ok:
            d["speed_kph"] = class_speed_kph(highway_of(d))
    return G


def _first_number(value: Any) -> float | None:
    if isinstance(value, list):
        nums = [n for n in (_first_number(v) for v in value) if n is not None]
        return min(nums) if nums else None
    m = re.search(r"\d+(\.\d+)?", str(value)) if value is not None else None
    return float(m.group()) if m else None


def lanes_per_direction(d: dict[str, Any]) -> float:
    """Lanes one direction has: OSM ``lanes`` (both ways on a two-way road) halved, else 1."""
    n = _first_number(d.get("lanes"))
    if n is None or n <= 0:
        return 1.0
    oneway = str(d.get("oneway", "")).lower() in ("true", "yes", "1")
    return max(1.0, n if oneway else n / 2.0)
