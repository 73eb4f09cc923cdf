"""What both escape planners share: arc costs, and how a person and the safe zones are put on
the graph under a fire.

Arc cost is ``alpha * time_s + beta * climb_m``: the travel time of the
planner's mode (:mod:`companion.escape.modes`: foot at 1.35 m/s, cars at the
edge's OSM speed, slowed by the fleet's own traffic when a
:class:`~companion.escape.congestion.TrafficLoad` is given) plus β seconds per
metre of climb in the travel direction (the paper's ``α·d(s_i) + β·g`` with
time in place of length, so one β prices a hill for walkers and drivers alike).

Both planners share how a person and the safe zones are put on the graph:

* **Safe zones** snap to the nearest kept node within ``zone_snap_m`` whose
  straight walk to the zone does not touch the fire (+ buffer). Zones in the
  fire are unusable. The walk node → zone adds ``alpha * metres`` to the cost.
* **A person outside the fire** snaps the same way (within ``max_snap_m``;
  farther than that from *any* node raises :class:`OutsideGroundMap`).
* **A person inside the fire** (or boxed in, with no node reachable without
  crossing the fire line) first gets the shortest way out over the *unpruned*
  graph to the nearest kept node that still leads to a safe zone, then the
  escape route from there. The route records that part as ``exit_length_m``.
  Both planners share this, so they agree on cost for such people too.
* **A person outside the fire on roads the fire has cut off** from every
  zone gets :class:`NoEscapeRoute` (for the base station), not a route
  through the fire.

The searches themselves are in :mod:`companion.escape.planners`.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeAlias

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from shapely.geometry.base import BaseGeometry

from companion.escape.congestion import TrafficLoad
from companion.escape.groundmap import GroundMap, PrunedMap
from companion.escape.modes import CONNECTOR_SPEED_MPS, check_mode, edge_time_s
from companion.escape.route import NoEscapeRoute, OutsideGroundMap, Route, SafeZone
from missions.errors import InputError
from missions.geodesy import haversine_m
from missions.perimeter import Perimeter

DEFAULT_MAX_SNAP_M = 1000.0
DEFAULT_ZONE_SNAP_M = 1000.0
DEFAULT_BETA = 1.0  # seconds per metre of climb
_SNAP_K = 16

Fire: TypeAlias = Perimeter | BaseGeometry | None


@dataclass(frozen=True)
class ZoneStop:
    """A usable safe zone: the kept node it snaps to and the walk from there, metres."""

    zone: SafeZone
    node: int
    connector_m: float


@dataclass(frozen=True)
class Start:
    """Where a person joins the kept graph (after the way out of the fire, if inside)."""

    node: int
    connector_m: float
    exit_nodes: tuple[int, ...] = ()  # nodes of the way out of the fire, ending at ``node``
    exit_arcs: tuple[int, ...] = ()
    inside: bool = False


class PlannerBase:
    """Arc costs, the fire update and snapping for one ground map; subclasses search.

    A subclass sets :attr:`name`, rebuilds its search state in ``_after_update`` and
    implements ``route(lat_deg, lon_deg) -> Route``.
    """

    name = "base"

    def __init__(
        self,
        groundmap: GroundMap,
        safe_zones: Sequence[SafeZone],
        *,
        alpha: float = 1.0,
        beta: float = DEFAULT_BETA,
        perimeter: Fire = None,
        buffer_m: float = 0.0,
        max_snap_m: float = DEFAULT_MAX_SNAP_M,
        zone_snap_m: float = DEFAULT_ZONE_SNAP_M,
        mode: str = "foot",
        traffic: TrafficLoad | None = None,
    ) -> None:
        if not (alpha > 0 and math.isfinite(alpha)):
            raise InputError(
                f"alpha must be > 0 (it keeps the A* heuristic admissible), got {alpha}"
            )
        if not (beta >= 0 and math.isfinite(beta)):
            raise InputError(f"beta must be >= 0, got {beta}")
        if not safe_zones:
            raise InputError("an escape planner needs at least one safe zone")
        self.groundmap = groundmap.warm()
        self.safe_zones = list(safe_zones)
        self.alpha = float(alpha)
        self.beta = float(beta)
        self.max_snap_m = float(max_snap_m)
        self.zone_snap_m = float(zone_snap_m)
        gm = self.groundmap
        self.mode = check_mode(mode)
        self.traffic = traffic if self.mode == "car" else None
        self._edge_time0 = edge_time_s(gm, self.mode)
        self.mode_ok: np.ndarray[Any, np.dtype[np.bool_]] = np.isfinite(
            self._edge_time0[gm.arc_edge]
        )
        self._set_costs(None)
        self._lists: dict[str, list[Any]] = {}
        for name in (
            "indptr",
            "dst",
            "cost",
        ):  # the way-out search must not pay for them mid-request
            self._list(name)
        self.pruned: PrunedMap = gm.with_fire(None)
        self.zone_stops: list[ZoneStop] = []
        self.unusable_zones: dict[str, str] = {}
        self.can_reach_safety: np.ndarray[Any, np.dtype[np.bool_]] = np.zeros(0, dtype=bool)
        self.update_fire(perimeter, buffer_m=buffer_m)

    def _set_costs(self, now_s: float | None) -> None:
        gm = self.groundmap
        t = self._edge_time0
        if self.traffic is not None and now_s is not None:
            t = t * self.traffic.delay_factor(now_s)
        arc_t = t[gm.arc_edge]
        self.arc_time_s = np.where(self.mode_ok, arc_t, np.inf)
        self.arc_cost = self.alpha * self.arc_time_s + self.beta * gm.arc_gain_m

    def refresh_traffic(self, now_s: float) -> None:
        """Re-price car arcs by the fleet's traffic in the window ending ``now_s`` (BPR)."""
        if self.traffic is None:
            return
        self._set_costs(now_s)
        self._lists.pop("cost", None)
        self._list("cost")
        self.can_reach_safety = self._after_update()

    @property
    def arc_usable(self) -> np.ndarray[Any, np.dtype[np.bool_]]:
        """Arcs kept by the fire that this planner's mode may use."""
        ok: np.ndarray[Any, np.dtype[np.bool_]] = self.pruned.arc_ok & self.mode_ok
        return ok

    def _list(self, name: str) -> list[Any]:
        """Plain-list copies the Python search loops index per step (made on first use: memory)."""
        got = self._lists.get(name)
        if got is None:
            gm = self.groundmap
            arrays: dict[str, Callable[[], np.ndarray[Any, Any]]] = {
                "indptr": lambda: gm.arc_indptr,
                "dst": lambda: gm.arc_dst,
                "cost": lambda: self.arc_cost,
                "lat_r": lambda: np.radians(gm.node_lat_deg),
                "lon_r": lambda: np.radians(gm.node_lon_deg),
                "ok": lambda: self.arc_usable,
            }
            got = self._lists[name] = arrays[name]().tolist()
        return got

    # fire versions ----------------------------------------------------------
    def update_fire(self, perimeter: Fire, *, buffer_m: float | None = None) -> None:
        """Apply a new fire version: prune the map and re-snap the safe zones."""
        b = self.pruned.buffer_m if buffer_m is None else buffer_m
        self.pruned = self.groundmap.with_fire(perimeter, buffer_m=b)
        self._lists.pop("ok", None)
        self.zone_stops, self.unusable_zones = [], {}
        for z in self.safe_zones:
            stop = self._snap_zone(z)
            if isinstance(stop, str):
                self.unusable_zones[z.id] = stop
            else:
                self.zone_stops.append(stop)
        self.can_reach_safety = self._after_update()

    def add_safe_zone(self, zone: SafeZone) -> tuple[int, float]:
        """Take one more safe zone on the fire in force, snapped like the others.

        Returns its (node, connector metres); raises InputError (nothing changed) where
        the zone cannot be used. Lists are replaced, not changed, so a planner copied
        before (:func:`companion.cd.reroute.clone_planner`) keeps its zones.
        """
        if any(z.id == zone.id for z in self.safe_zones):
            raise InputError(f"safe zone {zone.id!r} exists")
        stop = self._snap_zone(zone)
        if isinstance(stop, str):
            raise InputError(
                f"safe zone {zone.id!r} at ({zone.lat_deg:.5f}, {zone.lon_deg:.5f}): {stop}"
            )
        self.safe_zones = [*self.safe_zones, zone]
        self.zone_stops = [*self.zone_stops, stop]
        self.can_reach_safety = self._after_update()
        return stop.node, stop.connector_m

    def _after_update(self) -> np.ndarray[Any, np.dtype[np.bool_]]:
        """Rebuild per-fire state; returns which nodes can reach some safe zone."""
        # arcs come in pairs, so that is the zone nodes' connected components of the pruned graph
        gm = self.groundmap
        ok = self.arc_usable
        adj = csr_matrix(
            (np.ones(int(ok.sum())), (gm.arc_src[ok], gm.arc_dst[ok])),
            shape=(gm.n_nodes, gm.n_nodes),
        )
        _, labels = connected_components(adj, directed=False)
        good = np.zeros(labels.max() + 1, dtype=bool)
        good[[labels[s.node] for s in self.zone_stops]] = True
        reach: np.ndarray[Any, np.dtype[np.bool_]] = good[labels] & ~self.pruned.node_removed
        return reach

    # snapping ---------------------------------------------------------------
    def _candidates(
        self, lat: float, lon: float, limit_m: float
    ) -> tuple[float, float, list[tuple[float, int]]]:
        gm = self.groundmap
        e, n = gm.enu.to_en(lat, lon)
        e_f, n_f = float(e), float(n)
        k = min(_SNAP_K, gm.n_nodes)
        d, idx = gm.kdtree.query([e_f, n_f], k=k, distance_upper_bound=limit_m)
        d, idx = np.atleast_1d(d), np.atleast_1d(idx)
        return (
            e_f,
            n_f,
            [(float(a), int(b)) for a, b in zip(d, idx, strict=True) if math.isfinite(a)],
        )

    def _snap_clear(
        self,
        e: float,
        n: float,
        cands: list[tuple[float, int]],
        usable: np.ndarray[Any, np.dtype[np.bool_]] | None = None,
    ) -> tuple[int, float] | None:
        """The nearest candidate node that is kept, ``usable``, and reached without touching the fire."""
        gm, pm = self.groundmap, self.pruned
        ok = [(d, x) for d, x in cands if not pm.node_removed[x] and (usable is None or usable[x])]
        if not ok:
            return None
        crosses = pm.segments_cross_fire(
            e, n, gm.node_e_m[[x for _, x in ok]], gm.node_n_m[[x for _, x in ok]]
        )
        for (dist, node), bad in zip(ok, crosses, strict=True):
            if dist == 0 or not bad:
                return node, self._walk_m(e, n, node)
        return None

    def _walk_m(self, e: float, n: float, node: int) -> float:
        """Great-circle metres from a metric point to a node (edge lengths are great-circle too)."""
        gm = self.groundmap
        la, lo = gm.enu.to_latlon(e, n)
        return haversine_m(
            float(la), float(lo), float(gm.node_lat_deg[node]), float(gm.node_lon_deg[node])
        )

    def _snap_zone(self, z: SafeZone) -> ZoneStop | str:
        if self.pruned.inside_fire(z.lat_deg, z.lon_deg):
            return "inside the fire (+ buffer)"
        e, n, cands = self._candidates(z.lat_deg, z.lon_deg, self.zone_snap_m)
        if not cands:
            return f"more than {self.zone_snap_m:.0f} m from the ground map"
        hit = self._snap_clear(e, n, cands)
        if hit is None:
            return "no road node reachable without crossing the fire"
        return ZoneStop(z, hit[0], hit[1])

    def _start(self, lat: float, lon: float) -> Start:
        """Where the graph part of a route starts (see the module notes)."""
        origin = (lat, lon)
        e, n, cands = self._candidates(lat, lon, self.max_snap_m)
        if not cands:
            d, _ = self.groundmap.kdtree.query([e, n], k=1)
            raise OutsideGroundMap(origin, float(d), self.max_snap_m)
        inside = self.pruned.inside_fire(lat, lon)
        if not inside:
            hit = self._snap_clear(e, n, cands, self.can_reach_safety)
            if hit is not None:
                return Start(hit[0], hit[1])
            if self._snap_clear(e, n, cands) is not None:
                raise self._no_route(
                    origin, "the roads here are cut off from every safe zone by the fire"
                )
        # inside (or boxed in): the shortest way out over the unpruned graph
        first = cands[0][1]
        reach = self.can_reach_safety
        way = self._exit_path(first, lambda x: bool(reach[x]))
        if way is None:
            raise NoEscapeRoute(
                origin,
                [s.zone.id for s in self.zone_stops],
                "no way out of the fire on the ground map",
            )
        nodes, arcs = way
        return Start(nodes[-1], self._walk_m(e, n, first), tuple(nodes), tuple(arcs), inside=True)

    def _exit_path(
        self, source: int, accept: Callable[[int], bool]
    ) -> tuple[list[int], list[int]] | None:
        """Dijkstra on the unpruned graph from ``source`` to the cheapest node ``accept`` takes."""
        dist = {source: 0.0}
        pred: dict[int, tuple[int, int]] = {}
        heap = [(0.0, source)]
        indptr, dst, cost = self._list("indptr"), self._list("dst"), self._list("cost")
        while heap:
            d, u = heapq.heappop(heap)
            if d > dist[u]:
                continue  # a stale heap entry
            if accept(u):
                nodes, arcs = [u], []
                while u in pred:
                    u, a = pred[u]
                    nodes.append(u)
                    arcs.append(a)
                return nodes[::-1], arcs[::-1]
            for a in range(indptr[u], indptr[u + 1]):
                v = dst[a]
                nd = d + cost[a]
                if nd < dist.get(v, math.inf):
                    dist[v] = nd
                    pred[v] = (u, a)
                    heapq.heappush(heap, (nd, v))
        return None

    # route assembly ---------------------------------------------------------
    def _assemble(
        self,
        origin: tuple[float, float],
        start: Start,
        nodes: list[int],
        arcs: list[int],
        stop: ZoneStop,
    ) -> Route:
        gm = self.groundmap
        all_arcs = list(start.exit_arcs) + arcs
        all_nodes = list(start.exit_nodes[:-1]) + nodes if start.exit_nodes else nodes
        pts: list[tuple[float, float]] = [origin]
        first_node = all_nodes[0]
        pts.append((float(gm.node_lat_deg[first_node]), float(gm.node_lon_deg[first_node])))
        length = start.connector_m + stop.connector_m
        gain = 0.0
        time_s = (start.connector_m + stop.connector_m) / CONNECTOR_SPEED_MPS
        cost = self.alpha * time_s
        if all_arcs:
            arr = np.asarray(all_arcs, dtype=np.int64)
            edges = gm.arc_edge[arr]
            lo, hi = gm.geom_offsets[edges], gm.geom_offsets[edges + 1]
            rev = gm.arc_rev[arr]
            # each arc's vertices in walking order, without the first (the previous arc's last)
            idx = np.concatenate(
                [
                    np.arange(h - 2, l_ - 1, -1) if r else np.arange(l_ + 1, h)
                    for l_, h, r in zip(lo.tolist(), hi.tolist(), rev.tolist(), strict=True)
                ]
            )
            pts.extend(
                zip(gm.geom_lat_deg[idx].tolist(), gm.geom_lon_deg[idx].tolist(), strict=True)
            )
            length += float(gm.arc_length_m[arr].sum())
            gain += float(gm.arc_gain_m[arr].sum())
            cost += float(self.arc_cost[arr].sum())
            time_s += float(self.arc_time_s[arr].sum())
        pts.append((stop.zone.lat_deg, stop.zone.lon_deg))
        exit_len = (
            start.connector_m + sum(float(gm.arc_length_m[a]) for a in start.exit_arcs)
            if start.inside
            else 0.0
        )
        notes = (
            ("started inside the fire: first leg is the shortest way out",) if start.inside else ()
        )
        return Route(
            waypoints=pts,
            node_ids=[int(gm.node_osmid[x]) for x in all_nodes],
            length_m=length,
            gain_m=gain,
            cost=cost,
            safe_zone=stop.zone,
            planner=self.name,
            exit_length_m=exit_len,
            notes=notes,
            mode=self.mode,
            travel_time_s=time_s,
            edges=tuple(int(x) for x in gm.arc_edge[np.asarray(all_arcs, dtype=np.int64)])
            if all_arcs
            else (),
        )

    def _no_route(self, origin: tuple[float, float], reason: str) -> NoEscapeRoute:
        tried = [s.zone.id for s in self.zone_stops]
        if not tried and self.unusable_zones:
            reason = (
                "every safe zone is unusable ("
                + "; ".join(f"{k}: {v}" for k, v in self.unusable_zones.items())
                + ")"
            )
        return NoEscapeRoute(origin, tried, reason)
