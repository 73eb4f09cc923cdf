"""The operator's safe-zone changes survive a CD restart: kept in the datastore, applied at start.

The live map's actions reach a CD as ``AddSafeZone`` (a new zone) and ``UpdatePerimeter``
(the fire in force plus a no-go disc over each closed zone; opening sends it without the
disc: :mod:`groundstation.livemap.actions`). A CD that restarts starts from its drone file
and would forget both. :class:`ZoneMemory` wraps the two handlers: once a change is
applied, it is written to the store's :class:`~companion.store.base.ZoneChangeLog` (SQLite:
the CD's own file; IoTDB: the fleet's database, so a CD that joins later gets it too).
:meth:`ZoneMemory.restore`, called before the CD serves, adds the zones again and then
applies the last perimeter (when it is not older than the one the CD started with), with
the same code the RPCs run, and logs ``zones_restored``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from companion.cd.reroute import Rerouter
from companion.cd.zones import add_safe_zone
from companion.escape.route import SafeZone
from companion.store.base import StoreError, ZoneChange, ZoneChangeLog
from missions.errors import InputError
from missions.proto import aeroresq_pb2 as pb

log = logging.getLogger(__name__)
PERIMETER_KEY = "perimeter"
Handler = Callable[[Any], str]


@dataclass
class Restored:
    """What :meth:`ZoneMemory.restore` applied (and what it could not)."""

    zones: list[str] = field(default_factory=list)
    perimeter: str | None = None
    skipped: dict[str, str] = field(default_factory=dict)  # key -> why


class ZoneMemory:
    """Records applied safe-zone changes in ``log`` and applies them again after a restart.

    Parameters
    ----------
    log : the CD's store (its ``ZoneChangeLog`` side).
    rerouter : the CD's :class:`~companion.cd.reroute.Rerouter` (its planner swaps).
    events : the CD's event log (``zone_change_not_kept``, ``zones_restored``).
    """

    def __init__(self, log: ZoneChangeLog, *, rerouter: Rerouter, events: Any) -> None:
        self.log = log
        self.rerouter = rerouter
        self.events = events

    def _keep(self, change: ZoneChange) -> None:
        try:
            self.log.put_zone_change(change)
        except StoreError as exc:  # applied here; a restart before the store is back loses it
            log.warning("safe-zone change %s not kept: %s", change.key, exc)
            self.events.write("zone_change_not_kept", key=change.key, error=str(exc))

    def on_perimeter(self, handler: Handler) -> Handler:
        """``UpdatePerimeter``'s handler, recording each version it applied."""

        def wrapped(request: Any) -> str:
            detail = handler(request)  # raises (nothing kept) where the version is refused
            payload = {
                "version_id": str(request.version_id),
                "geojson": str(request.geojson),
                "t_wall_s": float(request.t_wall_s),
            }
            self._keep(ZoneChange(PERIMETER_KEY, "perimeter", payload, t_wall_s=time.time()))
            return detail

        return wrapped

    def on_add_zone(self, handler: Handler) -> Handler:
        """``AddSafeZone``'s handler, recording each zone it took."""

        def wrapped(request: Any) -> str:
            detail = handler(request)
            zone: dict[str, Any] = {
                "id": str(request.zone_id),
                "lat": float(request.location.lat_deg),
                "lon": float(request.location.lon_deg),
                "name": str(request.name),
                "added_by": str(request.added_by) or "unknown",
            }
            self._keep(ZoneChange(str(request.zone_id), "added", zone, t_wall_s=time.time()))
            return detail

        return wrapped

    def restore(self, *, started_version_wall_s: float | None) -> Restored:
        """Apply the kept changes: zones first, then the last perimeter unless it is older
        than ``started_version_wall_s`` (the fire version the CD started with)."""
        out = Restored()
        try:
            changes = self.log.zone_changes()
        except StoreError as exc:
            log.warning("no safe-zone changes read back: %s", exc)
            self.events.write("zones_restored", zones=[], perimeter=None, error=str(exc))
            return out
        cd = self.rerouter.cd
        for ch in changes:
            if ch.kind != "added":
                continue
            z = ch.payload
            if any(s.id == z["id"] for s in cd.safe_zones):
                out.skipped[ch.key] = "known"
                continue
            zone = SafeZone(id=z["id"], lat_deg=z["lat"], lon_deg=z["lon"], name=z.get("name", ""))
            try:
                add_safe_zone(self.rerouter, zone, who=z.get("added_by", "unknown"))
                out.zones.append(zone.id)
            except InputError as exc:  # e.g. the fire has reached it since
                out.skipped[ch.key] = str(exc)
        last = next((c for c in reversed(changes) if c.kind == "perimeter"), None)
        if last is not None:
            p = last.payload
            if started_version_wall_s and 0 < p["t_wall_s"] < started_version_wall_s:
                out.skipped[PERIMETER_KEY] = "older than the fire version the CD started with"
            else:
                req = pb.UpdatePerimeterRequest(
                    version_id=p["version_id"], geojson=p["geojson"], t_wall_s=p["t_wall_s"]
                )
                try:
                    self.rerouter.on_update_perimeter(req)
                    out.perimeter = p["version_id"]
                except InputError as exc:
                    out.skipped[PERIMETER_KEY] = str(exc)
        self.events.write(
            "zones_restored",
            c_id=cd.c_id,
            zones=out.zones,
            perimeter=out.perimeter,
            skipped=out.skipped,
        )
        return out
