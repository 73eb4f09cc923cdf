"""The operator's safe-zone actions from the map, sent to the coordinators.

Closing a zone goes to every CD as a perimeter update (``UpdatePerimeter``, the path a
moving fire takes): the fire in force plus a no-go disc over each closed zone, under a
version id naming the closures. Each CD's :class:`~companion.cd.reroute.Rerouter` then
does what it does for fire: its planner drops a zone inside the fire, and every ACTIVE
route whose remaining part ends in the disc is replanned to another zone (the store gets
the new route, ``reroutes + 1``). Opening sends the version without that disc: new
requests may go there again; routes already moved are not moved back.

Adding a zone goes to every CD as ``AddSafeZone``: each snaps it to its ground map
(:mod:`companion.cd.zones`), routes new requests there where it is the better refuge, and
reroutes every ACTIVE request it owns for which it now is. A zone no CD could take (inside
the fire, off the ground map) is refused and not drawn.

Every action is logged with who did it: the map's event timeline, and a JSON line in
``log_path`` (an emulation's ``events/operator.jsonl``, which a replay shows).
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from shapely import affinity
from shapely.geometry import Point
from shapely.ops import unary_union

from groundstation.livemap.state import LiveState, SafeZoneView
from missions.errors import AeroResQError, InputError
from missions.perimeter import Perimeter, as_multipolygon, perimeters_from_geojson
from missions.proto import aeroresq_pb2 as pb

log = logging.getLogger(__name__)
CLOSED_RADIUS_M = 250.0  # the no-go disc over a closed zone (more than the planners' snap)


class ActionError(AeroResQError):
    """An operator action could not reach the coordinators."""


def closure_perimeter(
    fire: Perimeter, closed: Mapping[str, tuple[float, float]], *, radius_m: float
) -> Perimeter:
    """``fire`` plus a disc of ``radius_m`` over each closed zone ((lat, lon)), as a new version."""
    discs = []
    for lat, lon in closed.values():
        # a circle in degrees, stretched in longitude for the latitude
        r_lat = radius_m / 111_320.0
        r_lon = r_lat / max(0.1, math.cos(math.radians(lat)))
        c = Point(lon, lat).buffer(1.0, 32)
        discs.append(affinity.scale(c, xfact=r_lon, yfact=r_lat, origin=(lon, lat)))
    geom = as_multipolygon(unary_union([fire.geometry, *discs]))
    tag = "+closed:" + ",".join(sorted(closed)) if closed else "+open"
    return fire.with_geometry(
        geom,
        version_id=fire.version_id.split("+", 1)[0] + tag,
        source=f"operator closures over {fire.version_id}",
        time_utc=fire.time_utc,
    )


class SafeZoneActions:
    """``close``/``open``/``add`` for :class:`~groundstation.livemap.server.LiveMapServer`.

    Parameters
    ----------
    state : the map's picture (zones, the fire in force, the timeline).
    targets : returns c_id -> ``host:port`` of every live CD's Coordinator service.
    tls : the fleet's mTLS material for those links, if they use it.
    log_path : JSON-lines record of every action.
    """

    def __init__(
        self,
        state: LiveState,
        *,
        targets: Callable[[], Mapping[str, str]],
        tls: Any = None,
        log_path: str | Path | None = None,
        radius_m: float = CLOSED_RADIUS_M,
        timeout_s: float = 60.0,
    ) -> None:
        self.state = state
        self.targets = targets
        self.tls = tls
        self.log_path = Path(log_path) if log_path else None
        self.radius_m = radius_m
        self.timeout_s = timeout_s
        self._lock = threading.Lock()
        self._added = 0

    def table(self) -> dict[str, Callable[[str, dict[str, Any], str], dict[str, Any]]]:
        return {"close": self.close, "open": self.open, "add": self.add}

    # ---- actions ------------------------------------------------------------------------
    def close(self, zone_id: str, _body: dict[str, Any], who: str) -> dict[str, Any]:
        return self._set(zone_id, open_=False, who=who)

    def open(self, zone_id: str, _body: dict[str, Any], who: str) -> dict[str, Any]:
        return self._set(zone_id, open_=True, who=who)

    def add(self, _target: str, body: dict[str, Any], who: str) -> dict[str, Any]:
        try:
            lat, lon = float(body["lat"]), float(body["lon"])
        except (KeyError, TypeError, ValueError):
            raise InputError("a new safe zone needs numeric 'lat' and 'lon'") from None
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise InputError(f"safe zone at ({lat}, {lon}) is not a position")
        name = str(body.get("name", ""))
        with self._lock:
            self._added += 1
            zid = str(body.get("id") or f"op{self._added}")
            while not body.get("id") and zid in self.state.safe_zones:
                self._added += 1
                zid = f"op{self._added}"
            if zid in self.state.safe_zones:
                raise InputError(f"safe zone {zid!r} exists")
            targets = dict(self.targets())
            if not targets:
                raise ActionError("no coordinator to send the new safe zone to")
            msg = _add_zone_msg(zid, lat=lat, lon=lon, name=name, who=who)
            with ThreadPoolExecutor(max_workers=len(targets)) as pool:
                futs = {
                    c: pool.submit(self._call, t, "AddSafeZone", msg) for c, t in targets.items()
                }
                replies = {c: f.result() for c, f in futs.items()}
            took = [c for c, r in replies.items() if r["ok"]]
            if not took:
                why = "; ".join(f"{c}: {r['detail']}" for c, r in replies.items())
                raise InputError(f"no coordinator took safe zone {zid}: {why}")
            with self.state.lock():
                self.state.safe_zones[zid] = SafeZoneView(
                    id=zid, lat=lat, lon=lon, name=name, added_by=who
                )
            self.state.touch_meta()
        rerouted = sum(r.get("rerouted", 0) for r in replies.values() if r["ok"])
        failed = [c for c in replies if c not in took]
        text = (
            f"{who} added safe zone {zid} at {lat:.5f}, {lon:.5f}: taken by {len(took)} CDs, "
            f"{rerouted} evacuees rerouted"
            + (f"; not taken by: {', '.join(failed)}" if failed else "")
        )
        self._log("add", who, text, zone=zid, lat=lat, lon=lon, rerouted=rerouted, replies=replies)
        return {
            "zone": zid,
            "sent_to": took,
            "rerouted": rerouted,
            "replies": replies,
            "text": text,
        }

    def _set(self, zone_id: str, *, open_: bool, who: str) -> dict[str, Any]:
        st = self.state
        with self._lock:
            z = st.safe_zones.get(zone_id)
            if z is None:
                raise InputError(f"no safe zone {zone_id!r} (known: {', '.join(st.safe_zones)})")
            was = z.open
            z.open = open_
            try:
                replies = self._send()
            except BaseException:
                z.open = was
                raise
            st.touch_meta()
        verb = "opened" if open_ else "closed"
        rerouted = sum(r.get("rerouted", 0) for r in replies.values() if r["ok"])
        failed = [c for c, r in replies.items() if not r["ok"]]
        text = (
            f"{who} {verb} safe zone {zone_id}: sent to {len(replies) - len(failed)} CDs, "
            f"{rerouted} evacuees rerouted"
            + (f"; not reached: {', '.join(failed)}" if failed else "")
        )
        self._log(verb, who, text, zone=zone_id, rerouted=rerouted, replies=replies)
        return {
            "zone": zone_id,
            "open": open_,
            "rerouted": rerouted,
            "replies": replies,
            "text": text,
        }

    # ---- to the CDs ---------------------------------------------------------------------
    def _send(self) -> dict[str, dict[str, Any]]:
        feat = self.state.perimeter()
        if feat is None:
            raise ActionError("no fire version in force to send the closures with")
        fire = perimeters_from_geojson(
            {
                "type": "FeatureCollection",
                "features": [{k: v for k, v in feat.items() if k != "id"}],
            },
            source="live map",
        )[-1]
        closed = {z.id: (z.lat, z.lon) for z in self.state.safe_zones.values() if not z.open}
        version = closure_perimeter(fire, closed, radius_m=self.radius_m)
        targets = dict(self.targets())
        if not targets:
            raise ActionError("no coordinator to send the safe-zone change to")
        text = json.dumps({"type": "FeatureCollection", "features": [version.to_feature()]})
        with ThreadPoolExecutor(max_workers=len(targets)) as pool:
            futs = {c: pool.submit(self._one, t, version, text) for c, t in targets.items()}
            return {c: f.result() for c, f in futs.items()}

    def _one(self, target: str, version: Perimeter, text: str) -> dict[str, Any]:
        msg = pb.UpdatePerimeterRequest(
            version_id=version.version_id,
            geojson=text,
            t_wall_s=version.time_utc.timestamp() if version.time_utc else 0.0,
        )
        return self._call(target, "UpdatePerimeter", msg)

    def _call(self, target: str, rpc: str, msg: Any) -> dict[str, Any]:
        """One Coordinator RPC answering an Ack: its outcome and the CD's count of reroutes."""
        # deferred: loads cryptography, grpc only when needed
        import grpc

        from missions.proto import aeroresq_pb2_grpc as pbg
        from missions.proto.rpc import make_channel

        t0 = time.monotonic()
        ch = make_channel(target, tls=self.tls)
        stub: Any = pbg.CoordinatorStub(ch)  # typed or untyped stubs, depending on the generator
        try:
            ack = getattr(stub, rpc)(msg, timeout=self.timeout_s)
            detail = str(ack.detail)
            return {
                "ok": bool(ack.ok),
                "detail": detail,
                "rerouted": _count(detail, "rerouted"),
                "ms": round((time.monotonic() - t0) * 1e3, 1),
            }
        except grpc.RpcError as exc:
            return {"ok": False, "detail": f"{exc.code().name}: {exc.details()}", "rerouted": 0}
        finally:
            ch.close()

    def _log(self, what: str, who: str, text: str, **fields: Any) -> None:
        self.state.add_event("operator", text, who=who, action=what)
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.log_path, "a") as fh:
                fh.write(
                    json.dumps(
                        {
                            "kind": "operator",
                            "t_wall_s": time.time(),
                            "who": who,
                            "action": what,
                            "text": text,
                            **fields,
                        }
                    )
                    + "\n"
                )


def _add_zone_msg(zone_id: str, *, lat: float, lon: float, name: str, who: str) -> Any:
    return pb.AddSafeZoneRequest(
        zone_id=zone_id,
        location=pb.LatLon(lat_deg=lat, lon_deg=lon),
        name=name,
        added_by=who,
        t_wall_s=time.time(),
    )


def _count(detail: str, word: str) -> int:
    """The number before ``word`` in a CD's ack (``"... 3 rerouted ..."``)."""
    parts = detail.replace(",", " ").split()
    for i, p in enumerate(parts[1:], 1):
        if p == word and parts[i - 1].isdigit():
            return int(parts[i - 1])
    return 0
