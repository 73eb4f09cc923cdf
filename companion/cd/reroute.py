"""Replanning on every perimeter version: the coordinator's :class:`Rerouter`.

The paper plans each route once, on a fire frozen at mission start. A real fire
moves, so on every new perimeter version the coordinator:

1. **rebuilds** the planner for the new fire (ground-map pruning + the fast
   planner's tree) on a *copy* of the planner and swaps it in at once, so route
   workers keep serving new requests during the rebuild (on the old version
   until the swap; requests they routed before the swap are checked when stored);
2. **checks the remaining route** of every ACTIVE request it owns, from the
   evacuee's current position λ_f through waypoints ``ind..``, against the new
   fire plus a safety margin (:class:`~companion.escape.blocked.FireCheck`).
   A route the fire has reached ahead of the walker is **replaced** by a new
   route from the current position (waypoints, length and zone written to the
   store with the same ownership epoch, ``ind = 0`` on the new λ_esc,
   ``reroutes + 1``); a route cut only behind the walker is left alone, since
   the remaining part is all that is checked;
3. reports an evacuee with **no way out** any more to the base station at
   once (``NoEscapeRoute`` with the current position; the request goes back to
   PENDING with no route, like a new request without one).

Lookahead
---------
With two dated versions the outward spread rate ``r`` (m/s of fire time,
:func:`~missions.perimeter_source.spread_rate_mps`) gives forecasts
``predicted(current, r, H)`` at a few horizons ``H`` (``lookahead_s``). A
remaining route is *threatened* when a part of it the walker reaches only after
``H`` (walking distance ≥ v·H) lies in the forecast for ``H``: the fire gets
there first. This under-approximates the threat (never a false alarm, it may
miss one between horizons). A cut or threatened route is replanned on the
forecast at the largest horizon, so new routes keep out of the fire's path;
if the forecast leaves no way out, or its route touches the current fire, the
plain current-fire planner decides (and a threatened-only route with no
better option is kept: it is still clear now). Forecast geometries are
simplified by ``forecast_simplify_m`` first (buffering 40k vertices per
version would cost more than the whole rebuild).
"""

from __future__ import annotations

import copy
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.cd.coordinator import Coordinator
from companion.escape.blocked import FireCheck
from companion.escape.modal import route_for
from companion.escape.route import EVACUEE_SPEED_MPS, NoEscapeRoute, OutsideGroundMap, Route
from companion.store.base import LatLon, Request, RequestStatus, StaleOwner, StoreError
from missions.errors import AeroResQError, InputError, PerimeterError
from missions.geodesy import EARTH_RADIUS_M, haversine_m_vec
from missions.jsontext import loads_bounded
from missions.perimeter import Perimeter, perimeters_from_geojson
from missions.perimeter_source import predicted, spread_rate_mps

log = logging.getLogger(__name__)

DEFAULT_LOOKAHEAD_S = (600.0, 1800.0)
_DEG_PER_M = 180.0 / (math.pi * EARTH_RADIUS_M)


class RerouteError(AeroResQError):
    """The coordinator cannot replan for a new fire version (its planner takes no fire updates)."""


@dataclass(frozen=True)
class RerouteEvent:
    """What happened to one request on one perimeter version."""

    r_id: str
    kind: str  # "rerouted" or "no_way_out"
    cause: str  # "fire" (the route is cut) or "forecast" (the fire will get there first)
    version_id: str
    position: LatLon
    t_fleet_s: float
    len_m: float = 0.0
    safe_zone_id: str | None = None
    planned_on: str = ""  # "forecast" or "current"
    reason: str = ""
    host_s: float = 0.0  # host monotonic time the store write finished
    exit_m: float = 0.0  # metres of the new route inside the fire: the person was in it or boxed in


@dataclass
class VersionResult:
    """One perimeter version applied by one coordinator."""

    version_id: str
    t_fleet_s: float
    rate_mps: float
    rebuild_ms: float = 0.0  # pruning + fast tree on the new fire
    forecast_ms: float = 0.0  # forecasts and the forecast planner
    check_ms: float = 0.0
    checked: int = 0  # ACTIVE requests looked at
    cut_by_fire: int = 0
    threatened: int = 0  # clear now, but the fire gets there first
    rerouted: int = 0
    kept_threatened: int = 0
    no_way_out: int = 0
    store_failures: int = 0
    update_to_all_rerouted_ms: float = 0.0
    cpu_ms: float = 0.0  # process CPU time of apply (robust when other jobs share the cores)
    events: list[RerouteEvent] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        d = {k: v for k, v in self.__dict__.items() if k != "events"}
        return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in d.items()}


def clone_planner(planner: Any) -> Any:
    """A copy of a planner that can take ``update_fire`` while the original keeps routing.

    The ground map and arc arrays are shared (read-only); per-fire state is
    replaced wholesale by ``update_fire``, and the list cache is copied so the
    original's is not touched.
    """
    if not callable(getattr(planner, "update_fire", None)):
        raise RerouteError(
            f"planner {getattr(planner, 'name', planner)!r} cannot take a new fire version"
        )
    twin = copy.copy(planner)
    lists = getattr(planner, "_lists", None)
    if isinstance(lists, dict):
        twin._lists = dict(lists)
    return twin


def remaining_route(req: Request) -> list[LatLon]:
    """The route still ahead of the walker: λ_f, then waypoints ``ind..``."""
    ahead = list(req.lambda_esc[req.ind :])
    pos = (
        req.lambda_f
        if req.lambda_f is not None
        else (req.lambda_esc[0] if req.lambda_esc else req.lambda_d)
    )
    first: LatLon = (float(pos[0]), float(pos[1]))
    return [first, *ahead]


def walked_m(route: Sequence[LatLon]) -> np.ndarray[Any, np.dtype[np.float64]]:
    """Cumulative walking distance at each waypoint of ``route`` (0 at the first)."""
    a = np.asarray(route, dtype=np.float64)
    if len(a) < 2:
        return np.zeros(len(a))
    seg = haversine_m_vec(a[:-1, 0], a[:-1, 1], a[1:, 0], a[1:, 1])
    return np.concatenate([[0.0], np.cumsum(seg)])


@dataclass
class _FireState:
    perimeter: Perimeter
    check: FireCheck
    forecasts: list[tuple[float, FireCheck]]  # (horizon_s, check), increasing horizon
    forecast_planner: Any | None
    swapped_mono_s: float


class Rerouter:
    """Replans a coordinator's ACTIVE routes on every new perimeter version.

    Parameters
    ----------
    cd : the coordinator (its planner must have ``update_fire``).
    margin_m : safety margin of the route check; default the planner's fire buffer.
    lookahead_s : forecast horizons (fire seconds); empty disables lookahead.
    walk_speed_mps : walking speed for the lookahead (the guided walk's).
    forecast_simplify_m : simplification of the fire before forecasting.
    enabled : False keeps the paper's behaviour: the planner learns the new fire for new
        requests, but routes already given are never changed (the no-replanning baseline).
    on_event : called with every :class:`RerouteEvent` (reports, figures).
    """

    def __init__(
        self,
        cd: Coordinator,
        *,
        margin_m: float | None = None,
        lookahead_s: Sequence[float] = DEFAULT_LOOKAHEAD_S,
        walk_speed_mps: float = EVACUEE_SPEED_MPS,
        forecast_simplify_m: float = 10.0,
        enabled: bool = True,
        on_event: Callable[[RerouteEvent], None] | None = None,
    ) -> None:
        clone_planner(cd.planner)  # fail now, not on the first version
        self.cd = cd
        pruned = getattr(cd.planner, "pruned", None)
        self.margin_m = float(
            margin_m if margin_m is not None else getattr(pruned, "buffer_m", 0.0)
        )
        self.lookahead_s = sorted(float(h) for h in lookahead_s if h > 0)
        self.walk_speed_mps = float(walk_speed_mps)
        self.forecast_simplify_m = float(forecast_simplify_m)
        self.enabled = enabled
        self.on_event = on_event
        self.results: list[VersionResult] = []
        self.previous: Perimeter | None = None
        self._state: _FireState | None = None
        self._apply_lock = threading.Lock()
        self._chained = cd.on_stored
        cd.on_stored = self._on_stored

    # ---- a new version ----------------------------------------------------------------------
    def apply(self, perimeter: Perimeter, *, received_mono_s: float | None = None) -> VersionResult:
        """Apply one perimeter version: rebuild, swap, check and reroute every owned ACTIVE request.

        ``received_mono_s`` (host ``time.monotonic``) is when the update arrived; the
        update → all-rerouted time is measured from it.
        """
        t0 = received_mono_s if received_mono_s is not None else time.monotonic()
        cpu0 = time.process_time()
        with self._apply_lock:
            rate = self._rate(perimeter)
            res = VersionResult(
                version_id=perimeter.version_id, t_fleet_s=self.cd.clock.wall(), rate_mps=rate
            )
            t = time.perf_counter()
            fresh = clone_planner(self.cd.planner)
            fresh.update_fire(perimeter)
            self.cd.planner = (
                fresh  # one attribute store: route workers see the old or the new planner
            )
            res.rebuild_ms = (time.perf_counter() - t) * 1e3
            t = time.perf_counter()
            forecasts: list[tuple[float, FireCheck]] = []
            forecast_planner = None
            if self.enabled and rate > 0 and self.lookahead_s:
                simple = perimeter.with_geometry(
                    perimeter.geometry.simplify(
                        self.forecast_simplify_m * _DEG_PER_M, preserve_topology=True
                    ),
                    version_id=perimeter.version_id,
                    source=perimeter.source,
                    time_utc=perimeter.time_utc,
                )
                grown = [predicted(simple, rate_mps=rate, horizon_s=h) for h in self.lookahead_s]
                forecasts = [
                    (h, FireCheck(g, margin_m=self.margin_m))
                    for h, g in zip(self.lookahead_s, grown, strict=True)
                ]
                forecast_planner = clone_planner(fresh)
                forecast_planner.update_fire(grown[-1])
            res.forecast_ms = (time.perf_counter() - t) * 1e3
            self._state = _FireState(
                perimeter=perimeter,
                check=FireCheck(perimeter, margin_m=self.margin_m),
                forecasts=forecasts,
                forecast_planner=forecast_planner,
                swapped_mono_s=time.monotonic(),
            )
            self.previous = perimeter
            if self.enabled:
                t = time.perf_counter()
                with self.cd.walk_lock:
                    try:
                        mine = self.cd.tracker_store.list(
                            c_id_p=self.cd.c_id, statuses=[RequestStatus.ACTIVE]
                        )
                    except StoreError as exc:
                        log.warning(
                            "%s: cannot list ACTIVE requests for %s: %s",
                            self.cd.c_id,
                            perimeter.version_id,
                            exc,
                        )
                        mine = []
                    for req in mine:
                        self._check_one(req, res)
                res.check_ms = (time.perf_counter() - t) * 1e3
            res.update_to_all_rerouted_ms = (time.monotonic() - t0) * 1e3
            res.cpu_ms = (time.process_time() - cpu0) * 1e3
            self.results.append(res)
        self.cd.events.write("perimeter_applied", c_id=self.cd.c_id, **res.summary())
        return res

    def on_update_perimeter(self, request: Any) -> str:
        """The ``UpdatePerimeter`` RPC's handler (``CoordinatorService(on_perimeter=...)``).

        ``request`` carries ``version_id`` and ``geojson`` (a Feature, FeatureCollection or
        geometry; the last feature is the version). Raises InputError (nothing changed) on
        unreadable GeoJSON.
        """
        received = time.monotonic()
        data = loads_bounded(request.geojson, where="geojson")
        if not isinstance(data, dict):
            raise InputError("holds no perimeter (not a GeoJSON object)")
        try:
            versions = perimeters_from_geojson(data, source=f"UpdatePerimeter {request.version_id}")
        except PerimeterError as exc:
            raise InputError(str(exc)) from exc
        v = versions[-1]
        if v.version_id != request.version_id:
            v = v.with_geometry(
                v.geometry, version_id=request.version_id, source=v.source, time_utc=v.time_utc
            )
        res = self.apply(v, received_mono_s=received)
        return (
            f"fire version {res.version_id}: rebuilt in {res.rebuild_ms:.0f} ms; {res.checked} ACTIVE "
            f"checked, {res.rerouted} rerouted, {res.no_way_out} without a way out, in "
            f"{res.update_to_all_rerouted_ms:.0f} ms"
        )

    def _rate(self, perimeter: Perimeter) -> float:
        prev = self.previous
        if prev is None or prev.time_utc is None or perimeter.time_utc is None:
            return self.results[-1].rate_mps if self.results else 0.0
        if perimeter.time_utc <= prev.time_utc:
            return self.results[-1].rate_mps if self.results else 0.0
        return spread_rate_mps(prev, perimeter)

    # ---- one request ------------------------------------------------------------------------
    def threat(self, req: Request) -> str | None:
        """``"fire"`` if the current fire (+ margin) reaches the remaining route, ``"forecast"``
        if the fire gets to a part of it before the walker would, else None."""
        st = self._state
        if st is None or not req.lambda_esc:
            return None
        rest = remaining_route(req)
        if st.check.blocked(rest):
            return "fire"
        if st.forecasts and len(rest) >= 2:
            s = walked_m(rest)
            for h, check in st.forecasts:
                k = int(np.searchsorted(s, self.walk_speed_mps * h))
                if k >= len(rest):
                    break  # the walker is safe before the fire could get there
                tail = rest[max(0, k - 1) :]
                if check.blocked(tail):
                    return "forecast"
        return None

    def _check_one(self, req: Request, res: VersionResult) -> None:
        res.checked += 1
        cause = self.threat(req)
        if cause is None:
            return
        if cause == "fire":
            res.cut_by_fire += 1
        else:
            res.threatened += 1
        self._reroute(req, cause, res)

    def _plan(self, pos: LatLon, mode: str = "foot") -> tuple[Route, str]:
        st = self._state
        assert st is not None
        if st.forecast_planner is not None:
            try:
                r: Route = route_for(st.forecast_planner, pos[0], pos[1], mode=mode)
                # a way out of the *forecast* fire may run through the real one: not taken
                if r.exit_length_m == 0 and not st.check.blocked(r.waypoints):
                    return r, "forecast"
            except (NoEscapeRoute, OutsideGroundMap):
                pass
        r = route_for(self.cd.planner, pos[0], pos[1], mode=mode)
        return r, "current"

    def _reroute(self, req: Request, cause: str, res: VersionResult) -> None:
        st = self._state
        assert st is not None
        pos = remaining_route(req)[0]
        now = self.cd.clock.wall()
        try:
            route, planned_on = self._plan(pos, self.cd.mode_for(req))
        except (NoEscapeRoute, OutsideGroundMap) as exc:
            if cause == "forecast":
                res.kept_threatened += 1  # still clear now; nothing better exists
                return
            self._no_way_out(req, pos, str(exc), list(getattr(exc, "tried_zones", [])), res)
            return
        if cause == "forecast" and planned_on == "current" and self._same_path(route, req):
            res.kept_threatened += 1
            return
        self.apply_route(
            req, route, pos=pos, cause=cause, planned_on=planned_on, t_fleet_s=now, res=res
        )

    def apply_route(
        self,
        req: Request,
        route: Route,
        *,
        pos: LatLon,
        cause: str,
        planned_on: str,
        t_fleet_s: float,
        res: VersionResult,
    ) -> bool:
        """Store ``req`` rerouted from ``pos`` onto ``route`` and log it; False if refused."""
        new = req.copy(
            lambda_esc=list(route.waypoints),
            len_m=float(route.length_m),
            safe_zone_id=route.safe_zone.id,
            lambda_f=pos,
            ind=0,
            reroutes=req.reroutes + 1,
            status=RequestStatus.ACTIVE,
        )
        if not self._put(new, res):
            return False
        self.cd.note_route_speed(req.r_id, route)
        res.rerouted += 1
        self._event(
            res,
            RerouteEvent(
                r_id=req.r_id,
                kind="rerouted",
                cause=cause,
                version_id=res.version_id,
                position=pos,
                t_fleet_s=t_fleet_s,
                len_m=new.len_m,
                safe_zone_id=new.safe_zone_id,
                planned_on=planned_on,
                host_s=time.monotonic(),
                exit_m=float(route.exit_length_m),
            ),
        )
        return True

    @staticmethod
    def _same_path(route: Route, req: Request) -> bool:
        ahead = req.lambda_esc[req.ind :]
        return (
            len(ahead) > 0
            and len(route.waypoints) >= len(ahead)
            and [tuple(p) for p in route.waypoints[-len(ahead) :]] == [tuple(p) for p in ahead]
        )

    def _no_way_out(
        self, req: Request, pos: LatLon, reason: str, tried: list[str], res: VersionResult
    ) -> None:
        now = self.cd.clock.wall()
        held = req.copy(status=RequestStatus.PENDING, lambda_esc=[], len_m=0.0, lambda_f=pos, ind=0)
        self._put(held, res)
        res.no_way_out += 1
        bs = self.cd.base_station
        if bs is not None:
            try:
                # the report's location is where the person is now, not where they were detected
                bs.no_escape_route(
                    req.copy(lambda_d=pos),
                    tried_zones=tried,
                    reason=f"fire version {res.version_id} cut every way out: {reason}",
                )
            except Exception as exc:  # the event is logged either way
                log.warning(
                    "%s: cannot tell the base station about %s: %s", self.cd.c_id, req.r_id, exc
                )
        self._event(
            res,
            RerouteEvent(
                r_id=req.r_id,
                kind="no_way_out",
                cause="fire",
                version_id=res.version_id,
                position=pos,
                t_fleet_s=now,
                reason=reason,
                host_s=time.monotonic(),
            ),
        )

    def _put(self, req: Request, res: VersionResult) -> bool:
        delay_s = 0.02
        for _ in range(4):
            try:
                self.cd.tracker_store.put(req)
                self.cd.note_stored(req)
                return True
            except StaleOwner:
                return False  # moved to another coordinator meanwhile: its owner replans it
            except StoreError as exc:
                log.warning(
                    "%s: reroute write of %s failed (%s); retrying", self.cd.c_id, req.r_id, exc
                )
                time.sleep(delay_s)
                delay_s *= 2
        res.store_failures += 1
        return False

    def _event(self, res: VersionResult, ev: RerouteEvent) -> None:
        res.events.append(ev)
        self.cd.events.write(
            "reroute",
            c_id=self.cd.c_id,
            r_id=ev.r_id,
            what=ev.kind,
            cause=ev.cause,
            version_id=ev.version_id,
            lat=ev.position[0],
            lon=ev.position[1],
            t_fleet_s=ev.t_fleet_s,
            len_m=ev.len_m,
            planned_on=ev.planned_on,
        )
        if self.on_event is not None:
            self.on_event(ev)

    # ---- requests routed on an older version, stored after the swap ----------------------------
    def _on_stored(self, req: Request) -> None:
        st = self._state
        if (
            self.enabled
            and st is not None
            and req.status is RequestStatus.ACTIVE
            and req.stamps.get("route_start", math.inf) < st.swapped_mono_s
        ):
            with self._apply_lock, self.cd.walk_lock:
                try:
                    cur = self.cd.tracker_store.get(
                        req.r_id
                    )  # apply() may have rerouted it already
                except StoreError:
                    cur = req.copy()
                if (
                    cur is not None
                    and cur.status is RequestStatus.ACTIVE
                    and cur.reroutes == req.reroutes
                ):
                    res = (
                        self.results[-1]
                        if self.results
                        else VersionResult(st.perimeter.version_id, 0.0, 0.0)
                    )
                    self._check_one(cur, res)
        if self._chained is not None:
            self._chained(req)
