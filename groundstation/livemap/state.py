"""The live map's picture of the operation: drones, evacuees, fire, safe zones, events.

One :class:`LiveState` is shared by whoever feeds it (an emulation, a replay, the base
station) and the HTTP server that reads it. Every change bumps a revision counter, so
the push stream sends each browser only what changed since its last message:
drones every tick, evacuees on change (routes only when a route changed), events
by sequence number.

Times on the map are fleet seconds since the fleet started (``t_s``).
"""

from __future__ import annotations

import threading
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

LatLon = tuple[float, float]
EVACUEE_STATES = ("PENDING", "ACTIVE", "PROCESSED", "NO_ROUTE")
# The latency stages shown in the panel, in pipeline order (the CD's stamps).
LATENCY_STAGES = ("network", "pending_wait", "route", "store_write", "end_to_end")
_MAX_LATENCY_SAMPLES = 20000


@dataclass
class Drone:
    """One SD or CD as its autopilot and the fleet report it."""

    id: str
    role: str  # "sd" | "cd"
    lat: float = 0.0
    lon: float = 0.0
    alt_m: float = 0.0
    heading_deg: float = 0.0
    mode: str = ""
    battery_pct: float = 100.0
    mission_seq: int = 0
    mission_count: int = 0
    t_s: float = 0.0
    lost: bool = False
    lost_at_s: float | None = None
    lost_reason: str = ""
    segment: list[LatLon] | None = None  # an SD's assigned perimeter segment
    hover: LatLon | None = None  # a CD's hover point
    autopilot: str = ""  # where its telemetry came from: "arducopter" (real firmware), "" ours

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "role": self.role,
            "lat": round(self.lat, 7),
            "lon": round(self.lon, 7),
            "alt_m": round(self.alt_m, 1),
            "heading_deg": round(self.heading_deg, 1),
            "mode": self.mode,
            "battery_pct": round(self.battery_pct, 1),
            "mission_seq": self.mission_seq,
            "mission_count": self.mission_count,
            "t_s": round(self.t_s, 1),
            "lost": self.lost,
            "lost_at_s": None if self.lost_at_s is None else round(self.lost_at_s, 1),
            "lost_reason": self.lost_reason,
            "hover": list(self.hover) if self.hover else None,
            "autopilot": self.autopilot,
        }


@dataclass
class Evacuee:
    """One request as the map shows it: where the person is, its state, route and owner."""

    r_id: str
    lat: float
    lon: float
    lat_d: float
    lon_d: float
    state: str = "PENDING"
    s_id: str = ""
    c_id: str = ""  # the owning CD (cID_p)
    c_id_e: str = ""
    mode: str | None = None  # "foot" | "car" where known
    t_d_s: float = 0.0
    t_e_s: float | None = None
    len_m: float = 0.0
    safe_zone_id: str | None = None
    reroutes: int = 0
    route: list[LatLon] = field(default_factory=list)
    history: list[dict[str, Any]] = field(default_factory=list)
    rev: int = 0
    route_rev: int = 0

    def to_json(self, *, with_route: bool = True) -> dict[str, Any]:
        d: dict[str, Any] = {
            "r_id": self.r_id,
            "lat": round(self.lat, 7),
            "lon": round(self.lon, 7),
            "state": self.state,
            "c_id": self.c_id,
            "s_id": self.s_id,
            "mode": self.mode,
            "safe_zone_id": self.safe_zone_id,
            "reroutes": self.reroutes,
        }
        if with_route:
            d["route"] = [[round(a, 6), round(b, 6)] for a, b in self.route]
        return d

    def detail(self) -> dict[str, Any]:
        """The request tuple and its history (the page's click)."""
        return {
            **self.to_json(),
            "tuple": {
                "rID": self.r_id,
                "t_d": round(self.t_d_s, 1),
                "t_e": None if self.t_e_s is None else round(self.t_e_s, 1),
                "lambda_d": [self.lat_d, self.lon_d],
                "sID": self.s_id,
                "cID_e": self.c_id_e,
                "cID_p": self.c_id,
                "lambda_f": [self.lat, self.lon],
                "len_m": round(self.len_m, 1),
                "status": self.state,
                "safe_zone": self.safe_zone_id,
            },
            "history": list(self.history),
        }


@dataclass
class SafeZoneView:
    id: str
    lat: float
    lon: float
    name: str = ""
    open: bool = True
    burnt: bool = False  # the fire in force covers it
    added_by: str | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "lat": self.lat,
            "lon": self.lon,
            "name": self.name,
            "open": self.open,
            "burnt": self.burnt,
            "added_by": self.added_by,
        }


class LiveState:
    """The picture, thread-safe; :meth:`snapshot` is ``GET /api/state``."""

    def __init__(self, *, title: str = "AeroResQ") -> None:
        self.title = title
        self._lock = threading.RLock()
        self.rev = 0
        self.drones: dict[str, Drone] = {}
        self.evacuees: dict[str, Evacuee] = {}
        self.safe_zones: dict[str, SafeZoneView] = {}
        self.perimeters: list[dict[str, Any]] = []  # GeoJSON Features, oldest first
        self.perimeter_id: str | None = None
        self.fire_reports: list[dict[str, Any]] = []
        self.events: list[dict[str, Any]] = []
        self.meta_rev = 0  # fire, safe zones or fire reports changed
        self.epoch = 0  # bumped when the picture restarts (a replay seeking back)
        self.t_s = 0.0
        self.clock: dict[str, Any] = {"mode": "live"}
        self._latency: dict[str, list[float]] = defaultdict(list)
        self.outcomes: dict[str, int] = {"lost": 0, "duplicates": 0}

    def _bump(self) -> int:
        self.rev += 1
        return self.rev

    # ---- feeding ------------------------------------------------------------------------
    def set_time(self, t_s: float) -> None:
        with self._lock:
            self.t_s = float(t_s)

    def drone(self, drone_id: str, *, role: str) -> Drone:
        """The drone ``drone_id`` (created on first use); callers change it under :meth:`lock`."""
        with self._lock:
            d = self.drones.get(drone_id)
            if d is None:
                d = self.drones[drone_id] = Drone(id=drone_id, role=role)
            return d

    def lock(self) -> threading.RLock:
        return self._lock

    def upsert_evacuee(
        self,
        r_id: str,
        *,
        lat: float,
        lon: float,
        route: Sequence[LatLon] | None = None,
        **fields: Any,
    ) -> Evacuee:
        """Create or change one evacuee; ``route`` given and different bumps its route revision."""
        with self._lock:
            ev = self.evacuees.get(r_id)
            rev = self._bump()
            if ev is None:
                ev = Evacuee(r_id=r_id, lat=lat, lon=lon, lat_d=lat, lon_d=lon)
                self.evacuees[r_id] = ev
                ev.route_rev = rev
            ev.lat, ev.lon = float(lat), float(lon)
            for k, v in fields.items():
                setattr(ev, k, v)
            if route is not None:
                new = [(float(a), float(b)) for a, b in route]
                if new != ev.route:
                    ev.route = new
                    ev.route_rev = rev
            ev.rev = rev
            return ev

    def note_history(self, r_id: str, entry: dict[str, Any]) -> None:
        with self._lock:
            ev = self.evacuees.get(r_id)
            if ev is not None:
                ev.history.append(entry)
                ev.rev = self._bump()

    def add_event(self, kind: str, text: str, *, t_s: float | None = None, **fields: Any) -> None:
        """One line of the timeline (failures, reassignments, reroutes, re-partitions, uploads)."""
        with self._lock:
            self.events.append(
                {
                    "seq": len(self.events) + 1,
                    "t_s": round(self.t_s if t_s is None else t_s, 1),
                    "kind": kind,
                    "text": text,
                    **fields,
                }
            )
            self._bump()

    def add_latency(self, latency_ms: dict[str, float]) -> None:
        with self._lock:
            for k, v in latency_ms.items():
                if k in LATENCY_STAGES and len(self._latency[k]) < _MAX_LATENCY_SAMPLES:
                    self._latency[k].append(float(v))

    def set_perimeters(self, features: Iterable[dict[str, Any]], *, in_force: str | None) -> None:
        with self._lock:
            self.perimeters = list(features)
            self.perimeter_id = in_force
            self.meta_rev = self._bump()

    def add_perimeter(self, feature: dict[str, Any]) -> None:
        """A new version in force (a moving fire, an operator's closure)."""
        with self._lock:
            vid = str(feature.get("properties", {}).get("version_id"))
            self.perimeters = [
                f for f in self.perimeters if f.get("properties", {}).get("version_id") != vid
            ]
            self.perimeters.append(feature)
            self.perimeter_id = vid
            self.meta_rev = self._bump()

    def set_safe_zones(self, zones: Iterable[SafeZoneView]) -> None:
        with self._lock:
            self.safe_zones = {z.id: z for z in zones}
            self.meta_rev = self._bump()

    def touch_meta(self) -> None:
        with self._lock:
            self.meta_rev = self._bump()

    def add_fire_report(self, report: dict[str, Any]) -> None:
        with self._lock:
            self.fire_reports.append(report)
            self.meta_rev = self._bump()

    # ---- reading ------------------------------------------------------------------------
    def perimeter(self) -> dict[str, Any] | None:
        with self._lock:
            for f in self.perimeters:
                if f.get("properties", {}).get("version_id") == self.perimeter_id:
                    return {"id": self.perimeter_id, **f}
            return None

    def perimeter_version(self, version_id: str) -> dict[str, Any] | None:
        with self._lock:
            for f in self.perimeters:
                if f.get("properties", {}).get("version_id") == version_id:
                    return {"id": version_id, **f}
            return None

    def panels(self) -> dict[str, Any]:
        with self._lock:
            counts = dict.fromkeys(EVACUEE_STATES, 0)
            modes = {"foot": 0, "car": 0, "unknown": 0}
            for e in self.evacuees.values():
                counts[e.state] = counts.get(e.state, 0) + 1
                modes[e.mode if e.mode in modes else "unknown"] += 1
            lat = {k: list(v) for k, v in self._latency.items()}
            lost = sum(1 for d in self.drones.values() if d.lost)
            outcomes = dict(self.outcomes)
        latency = {}
        for k in LATENCY_STAGES:
            v = lat.get(k)
            if v:
                a = np.asarray(v)
                latency[k] = {
                    "n": len(a),
                    "p50": round(float(np.percentile(a, 50)), 2),
                    "p99": round(float(np.percentile(a, 99)), 2),
                }
        return {
            "counts": {**counts, "total": sum(counts.values())},
            "modes": modes,
            "latency_ms": latency,
            "outcomes": {
                **outcomes,
                "processed": counts["PROCESSED"],
                "no_route": counts["NO_ROUTE"],
            },
            "drones_lost": lost,
        }

    def meta(self) -> dict[str, Any]:
        with self._lock:
            return {
                "perimeter": self.perimeter(),
                "perimeter_versions": [
                    {
                        "id": f.get("properties", {}).get("version_id"),
                        "time_utc": f.get("properties", {}).get("time_utc"),
                    }
                    for f in self.perimeters
                ],
                "safe_zones": [z.to_json() for z in self.safe_zones.values()],
                "fire_reports": list(self.fire_reports),
                "segments": self.segments(),
            }

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {
                "title": self.title,
                "epoch": self.epoch,
                "rev": self.rev,
                "t_s": round(self.t_s, 1),
                "clock": dict(self.clock),
                "drones": [d.to_json() for d in self.drones.values()],
                "evacuees": [e.to_json() for e in self.evacuees.values()],
                **self.meta(),
                "events": list(self.events),
                "panels": self.panels(),
            }

    def delta(self, *, since_rev: int, since_seq: int, since_meta: int) -> dict[str, Any]:
        """What changed after ``since_rev`` (one push message); drones always."""
        with self._lock:
            changed = [
                e.to_json(with_route=e.route_rev > since_rev)
                for e in self.evacuees.values()
                if e.rev > since_rev
            ]
            msg: dict[str, Any] = {
                "epoch": self.epoch,
                "rev": self.rev,
                "t_s": round(self.t_s, 1),
                "clock": dict(self.clock),
                "drones": [d.to_json() for d in self.drones.values()],
                "evacuees": changed,
                "events": self.events[since_seq:],
                "panels": self.panels(),
            }
            if self.meta_rev > since_meta:
                msg["meta"] = self.meta()
            return msg

    def events_since(self, seq: int) -> list[dict[str, Any]]:
        with self._lock:
            return self.events[max(0, seq) :]

    def evacuee_detail(self, r_id: str) -> dict[str, Any] | None:
        with self._lock:
            e = self.evacuees.get(r_id)
            return None if e is None else e.detail()

    def segments(self) -> dict[str, list[list[float]]]:
        with self._lock:
            return {
                d.id: [[round(a, 6), round(b, 6)] for a, b in d.segment]
                for d in self.drones.values()
                if d.segment
            }
