"""Escape planners over one ground map: the paper's Algorithm 3 and an exact fast planner.

How both put a person and the safe zones on the graph, and the arc costs, is
:class:`~companion.escape.planner_base.PlannerBase`.

``paper`` sorts the usable zones by distance and runs weighted A* to each in
turn; the first route found wins. ``fast`` keeps a multi-source Dijkstra tree
from all zones on the reversed graph (rebuilt by :meth:`update_fire`), so a
request is one walk up the tree and gives the cheapest route over *all* zones.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from companion.escape.congestion import TrafficLoad
from companion.escape.groundmap import GroundMap
from companion.escape.modes import CONNECTOR_SPEED_MPS, max_speed_mps
from companion.escape.planner_base import (
    DEFAULT_BETA,
    DEFAULT_MAX_SNAP_M,
    DEFAULT_ZONE_SNAP_M,
    Fire,
    PlannerBase,
    ZoneStop,
)
from companion.escape.route import NoEscapeRoute, Route, SafeZone
from missions.errors import InputError
from missions.geodesy import EARTH_RADIUS_M, haversine_m


class PaperPlanner(PlannerBase):
    """The paper's Algorithm 3: nearest node, zones by distance, weighted A*, first route wins."""

    name = "paper"

    def _after_update(self) -> np.ndarray[Any, np.dtype[np.bool_]]:
        for name in ("ok", "lat_r", "lon_r"):
            self._list(name)
        return super()._after_update()

    def _astar(self, s: int, t: int) -> tuple[float, list[int], list[int]] | None:
        indptr, dst, cost, ok = (
            self._list("indptr"),
            self._list("dst"),
            self._list("cost"),
            self._list("ok"),
        )
        lat_r, lon_r = self._list("lat_r"), self._list("lon_r")
        tl, tg = lat_r[t], lon_r[t]
        ct = math.cos(tl)
        # alpha * great-circle distance at the mode's top speed: never more than the true cost
        k = 2 * EARTH_RADIUS_M * self.alpha / max_speed_mps(self.groundmap, self.mode)

        def h(u: int) -> float:
            a = (
                math.sin((lat_r[u] - tl) / 2) ** 2
                + math.cos(lat_r[u]) * ct * math.sin((lon_r[u] - tg) / 2) ** 2
            )
            return k * math.asin(min(1.0, math.sqrt(a)))

        g = {s: 0.0}
        pred: dict[int, tuple[int, int]] = {}
        heap = [(h(s), 0.0, s)]
        closed: set[int] = set()
        while heap:
            _, gu, u = heapq.heappop(heap)
            if u in closed:
                continue
            if u == t:
                nodes, arcs = [u], []
                while u in pred:
                    u, a = pred[u]
                    nodes.append(u)
                    arcs.append(a)
                return gu, nodes[::-1], arcs[::-1]
            closed.add(u)
            for a in range(indptr[u], indptr[u + 1]):
                if not ok[a]:
                    continue
                v = dst[a]
                if v in closed:
                    continue
                nv = gu + cost[a]
                if nv < g.get(v, math.inf):
                    g[v] = nv
                    pred[v] = (u, a)
                    heapq.heappush(heap, (nv + h(v), nv, v))
        return None

    def _stops_by_distance(self, node: int) -> list[ZoneStop]:
        gm = self.groundmap
        la, lo = float(gm.node_lat_deg[node]), float(gm.node_lon_deg[node])
        return sorted(
            self.zone_stops, key=lambda s: haversine_m(la, lo, s.zone.lat_deg, s.zone.lon_deg)
        )

    def route(self, lat_deg: float, lon_deg: float) -> Route:
        origin = (lat_deg, lon_deg)
        start = self._start(lat_deg, lon_deg)
        for stop in self._stops_by_distance(start.node):
            found = self._astar(start.node, stop.node)
            if found is not None:
                return self._assemble(origin, start, found[1], found[2], stop)
        raise self._no_route(origin, "every safe zone is cut off by the fire")

    def route_to_zone(self, lat_deg: float, lon_deg: float, zone_id: str) -> Route | None:
        """The A* route to one safe zone (None when it is cut off); for checks and comparisons."""
        try:
            start = self._start(lat_deg, lon_deg)
        except NoEscapeRoute:
            return None
        for stop in self.zone_stops:
            if stop.zone.id == zone_id:
                found = self._astar(start.node, stop.node)
                return (
                    None
                    if found is None
                    else self._assemble((lat_deg, lon_deg), start, found[1], found[2], stop)
                )
        return None


class FastPlanner(PlannerBase):
    """Exact over all safe zones: a multi-source Dijkstra tree, one walk up it per request."""

    name = "fast"

    def _after_update(self) -> np.ndarray[Any, np.dtype[np.bool_]]:
        gm = self.groundmap
        n = gm.n_nodes
        ok = self.arc_usable
        # a super source (index n) joined to each zone node by the zone's walk-in cost
        best: dict[int, ZoneStop] = {}
        for s in self.zone_stops:
            if s.node not in best or s.connector_m < best[s.node].connector_m:
                best[s.node] = s
        self._stop_at = best
        zn = np.fromiter(best, dtype=np.int64, count=len(best))
        zc = np.array(
            [self.alpha * best[int(x)].connector_m / CONNECTOR_SPEED_MPS for x in zn],
            dtype=np.float64,
        )
        # reversed graph: an arc u -> v becomes v -> u, so distances are "cost to reach a zone"
        rows = np.concatenate([gm.arc_dst[ok], np.full(len(zn), n, dtype=np.int64)])
        cols = np.concatenate([gm.arc_src[ok], zn])
        data = np.concatenate([self.arc_cost[ok], zc])
        rev = csr_matrix((data, (rows, cols)), shape=(n + 1, n + 1))
        dist, pred = dijkstra(rev, directed=True, indices=n, return_predecessors=True)
        self.dist_to_safety: np.ndarray[Any, np.dtype[np.float64]] = dist[:n]
        self._pred = pred[:n].tolist()
        # the forward arc each node takes toward safety (x -> pred[x])
        nxt = pred[:n]
        arc_ok_idx = np.flatnonzero(ok)
        src = gm.arc_src[arc_ok_idx]
        on_tree = nxt[src] == gm.arc_dst[arc_ok_idx]
        pred_arc = np.full(n, -1, dtype=np.int64)
        cand = arc_ok_idx[on_tree]
        # of parallel arcs to the same next node, the cheapest is the tree's
        order = np.argsort(-self.arc_cost[cand], kind="stable")
        pred_arc[gm.arc_src[cand[order]]] = cand[order]
        self._pred_arc = pred_arc.tolist()
        reach: np.ndarray[Any, np.dtype[np.bool_]] = (
            np.isfinite(self.dist_to_safety) & ~self.pruned.node_removed
        )
        return reach

    def route(self, lat_deg: float, lon_deg: float) -> Route:
        origin = (lat_deg, lon_deg)
        start = self._start(lat_deg, lon_deg)
        s = start.node
        if not math.isfinite(self.dist_to_safety[s]):
            raise self._no_route(origin, "every safe zone is cut off by the fire")
        n = self.groundmap.n_nodes
        nodes, arcs = [s], []
        pred, pred_arc = self._pred, self._pred_arc
        u = s
        while pred[u] != n:
            arcs.append(pred_arc[u])
            u = pred[u]
            nodes.append(u)
        return self._assemble(origin, start, nodes, arcs, self._stop_at[u])


PLANNERS: dict[str, type[PlannerBase]] = {"paper": PaperPlanner, "fast": FastPlanner}


def make_planner(
    name: str,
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
) -> PaperPlanner | FastPlanner:
    """An escape planner by name: ``paper`` (Algorithm 3) or ``fast`` (exact, precomputed).

    Parameters
    ----------
    name : {"paper", "fast"}
    groundmap : GroundMap
        From :func:`companion.escape.load_groundmap`.
    safe_zones : sequence of SafeZone
        From :func:`companion.escape.load_safe_zones`.
    alpha, beta : float
        Arc cost ``alpha * time_s + beta * climb_m`` (β in seconds per metre of climb).
    perimeter : Perimeter or (lon, lat) geometry, optional
        The fire version; change it later with ``update_fire``.
    buffer_m : float
        Safety margin around the fire, metres.
    max_snap_m : float
        A person farther than this from every node raises OutsideGroundMap.
    zone_snap_m : float
        A safe zone farther than this from every kept node is unusable.
    mode : {"foot", "car"}
        How the evacuees this planner serves travel.
    traffic : TrafficLoad, optional
        Cars only: the fleet's routed vehicles per edge; call ``refresh_traffic(now_s)``
        to re-price the arcs by it.
    """
    try:
        cls = PLANNERS[name]
    except KeyError:
        raise InputError(f"unknown planner {name!r}; choose one of {', '.join(PLANNERS)}") from None
    planner = cls(
        groundmap,
        safe_zones,
        alpha=alpha,
        beta=beta,
        perimeter=perimeter,
        buffer_m=buffer_m,
        max_snap_m=max_snap_m,
        zone_snap_m=zone_snap_m,
        mode=mode,
        traffic=traffic,
    )
    assert isinstance(planner, PaperPlanner | FastPlanner)
    return planner
