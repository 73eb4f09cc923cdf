"""A safe zone an operator adds while the fleet works (the ``AddSafeZone`` RPC).

The zone travels like a perimeter update: the coordinator

1. snaps it to its ground map on a *copy* of the planner (the nearest kept road node,
   as for the zones loaded at start; a zone inside the fire or off the map is refused,
   nothing changes) and swaps the copy in, so new requests may be routed there and every
   later fire version keeps it;
2. replans every ACTIVE request it owns from the evacuee's current position: where the
   planner now picks the new zone, it is the better refuge from there (the planner's
   cost to it is below the cost to any other zone, the old one included), so the request
   gets the new route (same epoch, ``ind = 0``, ``reroutes + 1``); everyone else keeps
   theirs;
3. logs who added it (``safe_zone_added``) and every reroute (``reroute``, cause
   ``safe_zone``), like a fire version's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from companion.cd.reroute import (
    Rerouter,
    VersionResult,
    clone_planner,
    remaining_route,
)
from companion.escape.modal import route_for
from companion.escape.route import NoEscapeRoute, OutsideGroundMap, SafeZone
from companion.store.base import RequestStatus, StoreError
from missions.errors import InputError


@dataclass(frozen=True)
class ZoneAdded:
    """One added zone on one coordinator."""

    zone_id: str
    node: int  # the ground map's node it was snapped to
    snap_m: float  # from the operator's point to that node
    checked: int  # ACTIVE requests replanned
    rerouted: int
    store_failures: int
    ms: float

    def detail(self, *, who: str) -> str:
        return (
            f"safe zone {self.zone_id} added by {who} at node {self.node} ({self.snap_m:.0f} m "
            f"away); {self.checked} ACTIVE checked, {self.rerouted} rerouted, in {self.ms:.0f} ms"
        )


def add_safe_zone(rerouter: Rerouter, zone: SafeZone, *, who: str) -> ZoneAdded:
    """Add ``zone`` to the coordinator of ``rerouter`` and reroute whom it now serves better.

    Raises InputError (nothing changed) where the zone exists or cannot be snapped.
    """
    cd = rerouter.cd
    t0 = time.monotonic()
    with rerouter._apply_lock:  # one planner swap at a time (fire versions take it too)
        fresh = clone_planner(cd.planner)
        node, snap_m = fresh.add_safe_zone(zone)
        cd.planner = fresh  # one attribute store: route workers see the old or the new planner
        cd.safe_zones = [*cd.safe_zones, zone]
        st = rerouter._state
        if st is not None and st.forecast_planner is not None:
            ahead = clone_planner(st.forecast_planner)
            try:
                ahead.add_safe_zone(zone)
                st.forecast_planner = ahead
            except InputError:
                pass  # the forecast fire reaches it: forecast routes keep to the other zones
        res = VersionResult(version_id=f"+zone:{zone.id}", t_fleet_s=cd.clock.wall(), rate_mps=0.0)
        with cd.walk_lock:
            try:
                mine = cd.tracker_store.list(c_id_p=cd.c_id, statuses=[RequestStatus.ACTIVE])
            except StoreError:
                mine = []  # new requests still get the zone; the reply says none was checked
            for req in mine:
                res.checked += 1
                pos = remaining_route(req)[0]
                try:
                    route = route_for(fresh, pos[0], pos[1], mode=cd.mode_for(req))
                except (NoEscapeRoute, OutsideGroundMap):
                    continue  # no better refuge from here than none: the route stays
                if route.safe_zone.id != zone.id or req.safe_zone_id == zone.id:
                    continue
                rerouter.apply_route(
                    req,
                    route,
                    pos=pos,
                    cause="safe_zone",
                    planned_on="current",
                    t_fleet_s=cd.clock.wall(),
                    res=res,
                )
    out = ZoneAdded(
        zone_id=zone.id,
        node=int(node),
        snap_m=float(snap_m),
        checked=res.checked,
        rerouted=res.rerouted,
        store_failures=res.store_failures,
        ms=(time.monotonic() - t0) * 1e3,
    )
    cd.events.write(
        "safe_zone_added",
        c_id=cd.c_id,
        zone_id=zone.id,
        lat=zone.lat_deg,
        lon=zone.lon_deg,
        name=zone.name,
        added_by=who,
        node=out.node,
        snap_m=round(out.snap_m, 1),
        checked=out.checked,
        rerouted=out.rerouted,
        store_failures=out.store_failures,
        ms=round(out.ms, 1),
    )
    return out


def zone_handler(rerouter: Rerouter) -> Any:
    """The ``AddSafeZone`` RPC's handler (``CoordinatorService(on_add_zone=...)``); the
    service has checked the id and the position."""

    def on_add_zone(request: Any) -> str:
        lat, lon = float(request.location.lat_deg), float(request.location.lon_deg)
        zone = SafeZone(id=str(request.zone_id), lat_deg=lat, lon_deg=lon, name=str(request.name))
        who = str(request.added_by) or "unknown"
        return add_safe_zone(rerouter, zone, who=who).detail(who=who)

    return on_add_zone
