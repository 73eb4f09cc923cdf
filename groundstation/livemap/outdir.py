"""An emulation's out folder read into the live map's picture.

What an emulation writes (``aeroresq emulate --out OUT``) and what the map takes from it:

================================ ==================================================
``events/cdN.jsonl``             requests stored/routed/processed, duplicates, no route,
                                 take-overs, hover moves, reroutes, fire versions applied
``events/bs.jsonl``              lost drones, hover plans, fire reports, no escape route
``events/telemetry.jsonl``       the fleet's autopilot telemetry (written by every
                                 emulation, ``sitl.emulate.livefeed``): a ``start``
                                 line (clock, fire, store URIs), then ``tel`` lines
``events/replans.jsonl``         the base station's re-partitions and hover replans
``events/operator.jsonl``        the operator's actions from the map
``status/cdN.json``              each CD's recoveries (which requests it took over)
``plan.json``                    SD segments and CD hover points
``perimeter.geojson``            the fire version the fleet planned on
``report.json``                  the config (fire, speedup, store URIs)
stores (``store_uris``)          every request's route, owner, position (λ_f)
================================ ==================================================

Every record is put on one time axis, fleet seconds since the SITL fleet started
(:class:`TimeBase`): host wall stamps (``t_wall_s``) scale by the speedup, fleet wall
stamps (``t_d_s``, ``t_fleet_s``) shift by the fleet time at the start.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from groundstation.livemap.state import LiveState, SafeZoneView
from missions.errors import InputError

log = logging.getLogger(__name__)
TELEMETRY_NAME = "telemetry.jsonl"


@dataclass(frozen=True)
class TimeBase:
    """Host wall and fleet wall stamps -> fleet seconds since the mission start."""

    speedup: float
    h0: float  # host wall time (time.time()) at the mission start
    f0: float  # fleet wall time (Clock.wall()) at the mission start

    @classmethod
    def from_anchor(cls, *, speedup: float, h0: float, anchor_wall_s: float) -> TimeBase:
        return cls(speedup=speedup, h0=h0, f0=anchor_wall_s + speedup * (h0 - anchor_wall_s))

    def host_s(self, t_wall_s: float) -> float:
        return (t_wall_s - self.h0) * self.speedup

    def fleet_s(self, t_fleet_wall_s: float) -> float:
        return t_fleet_wall_s - self.f0


class JsonlTail:
    """Reads the lines appended to a JSON-lines file since the last call (a cut last line waits)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._offset = 0
        self._partial = b""

    def read(self) -> list[dict[str, Any]]:
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self._offset)
                data = fh.read()
        except OSError:
            return []
        self._offset += len(data)
        data = self._partial + data
        lines = data.split(b"\n")
        self._partial = lines.pop()
        out = []
        for line in lines:
            if line.strip():
                try:
                    out.append(json.loads(line))
                except ValueError:
                    continue  # a line cut by a killed process
        return out


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def load_safe_zones(path: str | Path) -> list[SafeZoneView]:
    # deferred: loads scipy, shapely only when needed
    from companion.escape.safezones import load_safe_zones as _load

    return [SafeZoneView(id=z.id, lat=z.lat_deg, lon=z.lon_deg, name=z.name) for z in _load(path)]


def perimeter_features(fire: str | None, in_force: dict[str, Any] | None) -> list[dict[str, Any]]:
    """Every dated version of ``fire`` as GeoJSON Features, plus the one in force if it is new."""
    feats: list[dict[str, Any]] = []
    if fire:
        try:
            # deferred: loads shapely only when needed
            from missions.fires import fire_versions

            feats = [json.loads(json.dumps(p.to_feature())) for p in fire_versions(fire)]
        except Exception as exc:  # an unknown fire shows only the version in force
            log.warning("no perimeter versions for %r: %s", fire, exc)
    if in_force is not None:
        vid = in_force.get("properties", {}).get("version_id")
        if not any(f.get("properties", {}).get("version_id") == vid for f in feats):
            feats.append(in_force)
    return feats


class OutDirFeed:
    """Turns an out folder's records into :class:`LiveState` changes.

    ``poll_events`` tails every event log (live); :meth:`records` reads them all at
    once (replay). ``apply`` takes one record (already on the map's time axis).
    """

    def __init__(
        self, out: str | Path, state: LiveState, *, timebase: TimeBase | None = None
    ) -> None:
        self.out = Path(out)
        if not self.out.is_dir():
            raise InputError(f"{self.out} is not an emulation's out folder (no such directory)")
        self.state = state
        self.tb = timebase
        self._tails: dict[str, JsonlTail] = {}
        self._no_route: set[str] = set()
        self.final_owner: dict[str, str] = {}  # r_id -> cID_p at the end (a replay's store)
        self.report = _read_json(self.out / "report.json") or {}
        # An interrupted run has no report: the telemetry's start line names fire and stores.
        self.config: dict[str, Any] = self.report.get("config") or self._telemetry_head()

    # ---- static parts ---------------------------------------------------------------------
    def load_static(self, *, fire: str | None = None, safe_zones: str | Path | None = None) -> None:
        """Segments, hover points, the fire versions and the safe zones."""
        fire = fire or self.config.get("fire")
        plan = _read_json(self.out / "plan.json") or {}
        with self.state.lock():
            for sd, route in plan.get("sd_routes", {}).items():
                d = self.state.drone(sd, role="sd")
                d.segment = [(float(a), float(b)) for a, b in route]
                if route and d.lat == 0.0:
                    d.lat, d.lon = float(route[0][0]), float(route[0][1])
            for cd, (lat, lon) in plan.get("cd_hover", {}).items():
                d = self.state.drone(cd, role="cd")
                d.hover = (float(lat), float(lon))
                if d.lat == 0.0:
                    d.lat, d.lon = float(lat), float(lon)
        in_force = None
        pg = _read_json(self.out / "perimeter.geojson")
        if pg and pg.get("features"):
            in_force = pg["features"][-1]
        feats = perimeter_features(fire, in_force)
        self.state.set_perimeters(
            feats,
            in_force=None if in_force is None else in_force.get("properties", {}).get("version_id"),
        )
        zones_path = safe_zones or self.config.get("extra", {}).get("safe_zones")
        if zones_path is None and fire:
            # deferred: loads shapely only when needed
            from missions.fires import safe_zones_path

            try:
                zones_path = safe_zones_path(fire)
            except InputError as exc:
                log.warning("%s", exc)
        if zones_path is not None:
            self.state.set_safe_zones(load_safe_zones(zones_path))
        mark_burnt(self.state)

    def _telemetry_head(self) -> dict[str, Any]:
        try:
            with open(self.out / "events" / TELEMETRY_NAME) as fh:
                head = json.loads(fh.readline())
        except (OSError, ValueError):
            return {}
        return head if isinstance(head, dict) and head.get("kind") == "start" else {}

    # ---- the time axis ----------------------------------------------------------------------
    def timebase(self) -> TimeBase | None:
        """From the telemetry's ``start`` line, else from the report's speedup and a walk round."""
        if self.tb is not None:
            return self.tb
        tel = self.out / "events" / TELEMETRY_NAME
        if tel.exists():
            with open(tel) as fh:
                first = fh.readline()
            try:
                head = json.loads(first)
            except ValueError:
                head = {}
            if head.get("kind") == "start":
                self.tb = TimeBase.from_anchor(
                    speedup=float(head["speedup"]),
                    h0=float(head["t_wall_s"]),
                    anchor_wall_s=float(head["anchor_wall_s"]),
                )
                return self.tb
        k = float(self.config.get("speedup", 0) or 0)
        if k <= 0 or k == 1.0:
            return None
        for p in sorted((self.out / "events").glob("cd*.jsonl")):
            for ev in JsonlTail(p).read():
                if ev.get("kind") == "walk_round":
                    h, f = float(ev["t_wall_s"]), float(ev["t_fleet_s"])
                    anchor = (f - k * h) / (1.0 - k)
                    h0 = min(h, self._first_host_s())
                    self.tb = TimeBase.from_anchor(speedup=k, h0=h0, anchor_wall_s=anchor)
                    return self.tb
        return None

    def _first_host_s(self) -> float:
        t = float("inf")
        for p in (self.out / "events").glob("*.jsonl"):
            for ev in JsonlTail(p).read()[:1]:
                t = min(t, float(ev.get("t_wall_s", t)))
        return t

    # ---- records ------------------------------------------------------------------------------
    def _on_axis(self, src: str, evs: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
        tb = self.timebase()
        out = []
        for ev in evs:
            if tb is None or "t_wall_s" not in ev:
                continue
            out.append({**ev, "src": src, "t_s": tb.host_s(float(ev["t_wall_s"]))})
        return out

    def poll_events(self) -> list[dict[str, Any]]:
        """New records of every log (new logs found as they appear), oldest first."""
        recs: list[dict[str, Any]] = []
        for p in sorted((self.out / "events").glob("*.jsonl")):
            tail = self._tails.get(p.name)
            if tail is None:
                tail = self._tails[p.name] = JsonlTail(p)
            recs.extend(self._on_axis(p.stem, tail.read()))
        recs.sort(key=lambda r: r["t_s"])
        return recs

    def records(self) -> list[dict[str, Any]]:
        """Every record of the run, oldest first (a replay)."""
        return self.poll_events()

    # ---- one record ---------------------------------------------------------------------------
    def apply(self, rec: dict[str, Any], *, positions: bool = True) -> None:
        """Apply one record; ``positions=False`` leaves evacuee positions and owners to the store."""
        k = rec.get("kind")
        t = float(rec["t_s"])
        st = self.state
        tb = self.tb
        if k == "tel":
            apply_telemetry(st, rec, t_s=t)
        elif k == "stored":
            r_id = rec["r_id"]
            state = rec.get("status", "PENDING")
            if state == "PENDING" and r_id in self._no_route:
                state = "NO_ROUTE"
            fields: dict[str, Any] = {
                "state": state,
                "s_id": rec.get("s_id", ""),
                "c_id_e": rec.get("c_id", ""),
                "len_m": float(rec.get("len_m") or 0.0),
                "safe_zone_id": rec.get("safe_zone_id"),
                "mode": rec.get("travel_mode") or None,  # older logs: unknown
                "t_d_s": tb.fleet_s(float(rec["t_d_s"])) if tb and rec.get("t_d_s") else t,
                "t_e_s": tb.fleet_s(float(rec["t_e_s"])) if tb and rec.get("t_e_s") else t,
            }
            if positions or r_id not in st.evacuees:
                fields["c_id"] = rec.get("c_id", "")
            lat, lon = float(rec["lat"]), float(rec["lon"])
            known = st.evacuees.get(r_id)
            if known is not None and not positions:
                lat, lon = known.lat, known.lon
            st.upsert_evacuee(r_id, lat=lat, lon=lon, **fields)
            st.note_history(
                r_id, {"t_s": round(t, 1), "what": f"stored {state} by {rec.get('c_id')}"}
            )
            st.add_latency(rec.get("latency_ms", {}))
        elif k == "no_route":
            self._no_route.add(rec["r_id"])
            ev = st.evacuees.get(rec["r_id"])
            if ev is not None:
                st.upsert_evacuee(ev.r_id, lat=ev.lat, lon=ev.lon, state="NO_ROUTE")
        elif k == "duplicate":
            with st.lock():
                st.outcomes["duplicates"] += 1
            st.note_history(
                rec["r_id"], {"t_s": round(t, 1), "what": f"seen again by {rec.get('s_id')}"}
            )
        elif k == "processed":
            ev = st.evacuees.get(rec["r_id"])
            if ev is not None:
                end = ev.route[-1] if ev.route else (ev.lat, ev.lon)
                lat, lon = end if positions else (ev.lat, ev.lon)
                st.upsert_evacuee(ev.r_id, lat=lat, lon=lon, state="PROCESSED")
                st.note_history(ev.r_id, {"t_s": round(t, 1), "what": "reached the safe zone"})
        elif k == "take_over":
            c = rec.get("c_id", "")
            recovered = self._recovered()
            mine = [
                r for r, lost in recovered.items() if self.final_owner.get(r, c) == c and lost != c
            ]
            losts = sorted({recovered[r] for r in mine})
            lost_cd = ",".join(losts) if losts else "a lost CD"
            st.add_event(
                "reassignment",
                f"{c} took over {rec.get('accepted', 0)} requests of {lost_cd}",
                t_s=t,
                count=int(rec.get("accepted", 0)),
                c_id=c,
                lost=lost_cd,
            )
            for r_id in mine:
                ev = st.evacuees.get(r_id)
                if ev is None or ev.c_id == c:
                    continue
                if positions:
                    st.upsert_evacuee(r_id, lat=ev.lat, lon=ev.lon, c_id=c)
                st.note_history(
                    r_id, {"t_s": round(t, 1), "what": f"reassigned {recovered[r_id]} -> {c}"}
                )
        elif k == "hover_moved":
            with st.lock():
                d = st.drone(rec["c_id"], role="cd")
                d.hover = (float(rec["lat"]), float(rec["lon"]))
            st.touch_meta()
            st.add_event(
                "hover", f"{rec['c_id']} flies to its new hover point", t_s=t, c_id=rec["c_id"]
            )
        elif k == "reroute":
            r_id = rec["r_id"]
            what = rec.get("what", "rerouted")
            st.note_history(
                r_id,
                {
                    "t_s": round(t, 1),
                    "what": f"{what} ({rec.get('cause')}, fire {rec.get('version_id')})",
                    "len_m": round(float(rec.get("len_m") or 0.0), 1),
                },
            )
            ev = st.evacuees.get(r_id)
            if ev is not None and positions:
                st.upsert_evacuee(
                    r_id,
                    lat=float(rec.get("lat", ev.lat)),
                    lon=float(rec.get("lon", ev.lon)),
                    reroutes=ev.reroutes + (what == "rerouted"),
                    state="NO_ROUTE" if what == "no_way_out" else ev.state,
                )
        elif k == "perimeter_applied":
            st.add_event(
                "reroute",
                f"{rec.get('c_id')} applied fire {rec.get('version_id')}: {rec.get('rerouted', 0)} "
                f"rerouted, {rec.get('no_way_out', 0)} without a way out",
                t_s=t,
                c_id=rec.get("c_id"),
                version_id=rec.get("version_id"),
                count=int(rec.get("rerouted", 0)),
            )
        elif k == "lost_drone":
            did = rec.get("drone_id", "")
            with st.lock():
                d = st.drone(did, role=rec.get("role", "sd"))
                first = not d.lost
                d.lost, d.lost_reason = True, rec.get("reason", "")
                if first:
                    d.lost_at_s = t
            if first:
                st.add_event(
                    "failure",
                    f"{did} lost (reported by {rec.get('reported_by')}): {rec.get('reason', '')}",
                    t_s=t,
                    drone=did,
                )
        elif k == "fire_report":
            loc = rec.get("location", {})
            st.add_fire_report(
                {
                    "sd": rec.get("sd_id"),
                    "lat": loc.get("lat_deg"),
                    "lon": loc.get("lon_deg"),
                    "label": rec.get("label"),
                    "t_s": round(t, 1),
                }
            )
        elif k in ("replan", "upload", "operator"):
            st.add_event(k, str(rec.get("text", k)), t_s=t, count=rec.get("count"))
            if rec.get("parts"):  # a re-partition: the SDs' new segments
                with st.lock():
                    for sd, pts in rec["parts"].items():
                        st.drone(sd, role="sd").segment = [(float(a), float(b)) for a, b in pts]
                st.touch_meta()

    def _recovered(self) -> dict[str, str]:
        """r_id -> the lost CD it was taken from (every CD's recoveries in its status file)."""
        out: dict[str, str] = {}
        for p in sorted((self.out / "status").glob("cd*.json")):
            for rec in (_read_json(p) or {}).get("recoveries", []):
                for r_id in rec.get("r_ids", []):
                    out[r_id] = str(rec.get("lost_cd", "?"))
        return out

    # ---- the store (live positions, owners and routes) ---------------------------------------
    def apply_requests(self, requests: Iterable[Any]) -> int:
        """Positions, states, owners and routes from the store's rows; returns how many changed."""
        st = self.state
        tb = self.tb
        n = 0
        for r in requests:
            ev = st.evacuees.get(r.r_id)
            status = r.status.value
            if status == "PENDING" and (
                r.r_id in self._no_route or (ev and ev.state == "NO_ROUTE")
            ):
                status = "NO_ROUTE"
            pos = r.lambda_f or r.lambda_d
            route = [tuple(p) for p in r.lambda_esc]
            if (
                ev is not None
                and (ev.lat, ev.lon) == (pos[0], pos[1])
                and ev.state == status
                and ev.c_id == r.c_id_p
                and ev.route == route
                and ev.reroutes == r.reroutes
                and ev.mode == (r.travel_mode or ev.mode)
            ):
                continue
            n += 1
            st.upsert_evacuee(
                r.r_id,
                lat=pos[0],
                lon=pos[1],
                route=route,
                state=status,
                c_id=r.c_id_p,
                c_id_e=r.c_id_e,
                s_id=r.s_id,
                lat_d=r.lambda_d[0],
                lon_d=r.lambda_d[1],
                len_m=r.len_m,
                safe_zone_id=r.safe_zone_id,
                reroutes=r.reroutes,
                mode=r.travel_mode or (ev.mode if ev else None),
                t_d_s=tb.fleet_s(r.t_d_s) if tb else 0.0,
                t_e_s=tb.fleet_s(r.t_e_s) if tb and r.t_e_s else None,
            )
        return n


def apply_telemetry(st: LiveState, rec: dict[str, Any], *, t_s: float) -> None:
    """One ``tel`` line: ``d`` = [[id, lat, lon, alt_m, heading, mode, battery %, seq, count,
    (autopilot)], ...]; the 10th column names real firmware (``"arducopter"``), if any."""
    with st.lock():
        for row in rec.get("d", []):
            did = str(row[0])
            d = st.drone(did, role="cd" if did.startswith("cd") else "sd")
            d.lat, d.lon, d.alt_m, d.heading_deg = (float(x) for x in row[1:5])
            d.mode, d.battery_pct = str(row[5]), float(row[6])
            d.mission_seq, d.mission_count = int(row[7]), int(row[8])
            d.autopilot = str(row[9]) if len(row) > 9 else ""
            d.t_s = t_s
        st.set_time(max(st.t_s, t_s))
        st.rev += 1


def telemetry_row(drone_id: str, s: Any) -> list[Any]:
    """A ``tel`` row from a vehicle state (``sitl.vehicle.autopilot.VehicleState``'s fields)."""
    return [
        drone_id,
        round(s.lat_deg, 7),
        round(s.lon_deg, 7),
        round(s.alt_rel_m, 1),
        round(s.heading_deg, 1),
        "KILLED" if s.killed else s.mode,
        round(s.battery_remaining_pct, 1),
        s.mission_seq,
        s.mission_count,
    ]


def mark_burnt(st: LiveState) -> None:
    """A safe zone the fire in force covers turns red (``burnt``)."""
    feat = st.perimeter()
    if feat is None:
        return
    # deferred: loads shapely only when needed
    from shapely.geometry import Point, shape

    geom = shape(feat["geometry"])
    with st.lock():
        for z in st.safe_zones.values():
            z.burnt = bool(geom.covers(Point(z.lon, z.lat)))
    st.touch_meta()
