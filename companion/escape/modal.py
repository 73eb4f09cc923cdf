"""One planner per travel mode behind the single-planner interface coordinators use.

``route(lat, lon, mode=...)`` routes with that mode's planner; ``update_fire``
applies a fire version to both. Car routes are priced by the
traffic the planner itself has routed (BPR, :mod:`companion.escape.congestion`)
over a sliding window on ``clock``.
"""

from __future__ import annotations

import copy
import threading
import time
from collections.abc import Callable
from typing import Any

from companion.escape.congestion import TrafficLoad
from companion.escape.modes import check_mode
from companion.escape.route import Route


class ModalPlanner:
    """A foot planner and a car planner over the same ground map and safe zones."""

    def __init__(
        self,
        foot: Any,
        car: Any,
        *,
        traffic: TrafficLoad | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.planners: dict[str, Any] = {"foot": foot, "car": car}
        self.traffic = traffic
        self.clock = clock
        self.name = str(foot.name)
        self._lock = threading.Lock()

    # what callers of a single planner read ------------------------------------------------
    @property
    def pruned(self) -> Any:
        return self.planners["foot"].pruned

    @property
    def groundmap(self) -> Any:
        return self.planners["foot"].groundmap

    @property
    def unusable_zones(self) -> dict[str, str]:
        z: dict[str, str] = self.planners["foot"].unusable_zones
        return z

    @property
    def can_reach_safety(self) -> Any:
        return self.planners["foot"].can_reach_safety

    def route(self, lat_deg: float, lon_deg: float, *, mode: str = "foot") -> Route:
        m = check_mode(mode)
        p = self.planners[m]
        if m == "car" and self.traffic is not None:
            with self._lock:  # re-pricing and recording one car at a time
                now = self.clock()
                p.refresh_traffic(now)
                r: Route = p.route(lat_deg, lon_deg)
                self.traffic.add(r.edges, t_s=now)
                return r
        got: Route = p.route(lat_deg, lon_deg)
        return got

    def update_fire(self, perimeter: Any, *, buffer_m: float | None = None) -> None:
        for p in self.planners.values():
            p.update_fire(perimeter, buffer_m=buffer_m)

    def add_safe_zone(self, zone: Any) -> tuple[int, float]:
        """One more safe zone for both modes (the foot planner's snap is returned)."""
        got: tuple[int, float] = self.planners["foot"].add_safe_zone(zone)
        self.planners["car"].add_safe_zone(zone)
        return got

    def __copy__(self) -> ModalPlanner:
        twin = ModalPlanner.__new__(ModalPlanner)
        twin.__dict__.update(self.__dict__)
        twin.planners = {}
        for m, p in self.planners.items():
            c = copy.copy(p)
            if isinstance(getattr(p, "_lists", None), dict):
                c._lists = dict(p._lists)
            twin.planners[m] = c
        return twin


def route_for(planner: Any, lat_deg: float, lon_deg: float, *, mode: str) -> Route:
    """``planner.route`` with the mode where the planner takes one (a single-mode planner does not)."""
    if isinstance(planner, ModalPlanner):
        return planner.route(lat_deg, lon_deg, mode=mode)
    r: Route = planner.route(lat_deg, lon_deg)
    return r
