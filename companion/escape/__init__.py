"""Escape routing on a ground-map artifact: the paper's weighted A* and an exact fast planner.

Public API
----------
load_groundmap(path) -> GroundMap                 the artifact of ``aeroresq gs groundmap build``
GroundMap.with_fire(perimeter, *, buffer_m=0.0)   -> PrunedMap (nodes inside / edges crossing removed)
load_safe_zones(path) -> list[SafeZone]
make_planner(name, groundmap, safe_zones, *, alpha=1.0, beta=0.1, perimeter=None, buffer_m=0.0, ...)
    -> PaperPlanner | FastPlanner; ``.route(lat, lon) -> Route``; ``.update_fire(perimeter)``
route_blocked(waypoints, perimeter, *, margin_m) -> bool
modes: FOOT_SPEED_MPS, edge_time_s(gm, mode), request_mode(r_id, car_share=...)  (foot | car)
TrafficLoad(gm, window_s=...)                     BPR traffic the fleet routed (cars)
ModalPlanner(foot, car, traffic=...)              ``.route(lat, lon, mode=...)`` for coordinators
Trip.of(gm, route)                                a guided trip at the mode's speeds
"""

from companion.escape.blocked import route_blocked
from companion.escape.congestion import TrafficLoad
from companion.escape.groundmap import GroundMap, PrunedMap, load_groundmap
from companion.escape.modal import ModalPlanner
from companion.escape.modes import FOOT_SPEED_MPS, edge_time_s, request_mode
from companion.escape.planners import FastPlanner, PaperPlanner, make_planner
from companion.escape.route import (
    EVACUEE_SPEED_MPS,
    EscapePlanner,
    NoEscapeRoute,
    OutsideGroundMap,
    Route,
    SafeZone,
)
from companion.escape.safezones import SafeZoneError, load_safe_zones, safe_zones_from_geojson
from companion.escape.trip import Trip

__all__ = [
    "EVACUEE_SPEED_MPS",
    "FOOT_SPEED_MPS",
    "EscapePlanner",
    "FastPlanner",
    "GroundMap",
    "ModalPlanner",
    "NoEscapeRoute",
    "OutsideGroundMap",
    "PaperPlanner",
    "PrunedMap",
    "Route",
    "SafeZone",
    "SafeZoneError",
    "TrafficLoad",
    "Trip",
    "edge_time_s",
    "load_groundmap",
    "load_safe_zones",
    "make_planner",
    "request_mode",
    "route_blocked",
    "safe_zones_from_geojson",
]
