"""Replanning after drone losses (paper §5.1–5.2), called by the fleet runtime.

* :func:`repartition_after_sd_loss`: the not-yet-surveyed waypoints are
  shared among the surviving service drones, starting from where they are:
  one haversine k-means assignment step with the survivors' current
  positions as centroids (``iterations`` to go further), then each share
  is ordered into a route from the drone's position (perimeter runs flown
  whole, as in planning). Every waypoint is assigned exactly once.
* :func:`replace_hover_points`: the paper's farthest-first placement for
  the surviving coordinator count, from scratch.
* :func:`reassign_hover_points`: the same spread, but survivors stay close
  to where they are: the first pick is the candidate nearest a survivor
  (instead of a random one), and drones are matched to the new points by
  the Hungarian algorithm minimising the sum of squared moves.

:func:`unsurveyed_from_plan` and :func:`repartition_missions` connect these
to a :class:`~groundstation.planning.fleet_plan.FleetPlan` and to mission items.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

from groundstation.planning.fleet_plan import DEFAULT_CD_ALT_M, DEFAULT_SPEED_MPS, FleetPlan
from groundstation.planning.siting import fire_geometry, hover_points
from missions.densify import DEFAULT_SPACING_M
from missions.energy import Airframe
from missions.errors import InputError
from missions.geodesy import haversine_m, haversine_m_vec, path_length_m
from missions.items import MissionItem
from missions.partition import InsufficientFleet, kmeans_haversine, order_route
from missions.perimeter import Perimeter
from missions.placement import (
    DEFAULT_CANDIDATES,
    farthest_first,
    match_to_current,
    sample_candidates,
)
from missions.plan_items import sd_mission_items
from missions.progress import unflown

# Consecutive unsurveyed waypoints farther apart than this start a new chain.
JOIN_M = 2.5 * DEFAULT_SPACING_M
_SAME_PLACE_M = 1.0


def _chains(
    pts: NDArray[np.float64], join_m: float
) -> tuple[NDArray[np.int64], NDArray[np.int64], list[int]]:
    """Split the caller's sequence into chains of adjacent waypoints: ``ring``, ``pos``, sizes.

    A chain whose ends meet is a closed ring (runs may wrap around it). An
    open chain gets a size one larger than its length so its two ends never
    join in :func:`missions.partition.split_runs`.
    """
    n = len(pts)
    gaps = (
        haversine_m_vec(pts[:-1, 0], pts[:-1, 1], pts[1:, 0], pts[1:, 1]) if n > 1 else np.zeros(0)
    )
    starts = np.concatenate([[0], np.flatnonzero(gaps > join_m) + 1])
    ends = np.concatenate([starts[1:], [n]])
    ring = np.repeat(np.arange(len(starts), dtype=np.int64), ends - starts)
    pos = np.arange(n, dtype=np.int64) - np.repeat(starts, ends - starts)
    sizes: list[int] = []
    for s, e in zip(starts, ends, strict=True):
        closed = e - s > 2 and haversine_m(*pts[e - 1], *pts[s]) <= join_m
        sizes.append(int(e - s) if closed else int(e - s) + 1)
    return ring, pos, sizes


def repartition_after_sd_loss(
    *,
    unsurveyed: Sequence[tuple[float, float]],
    survivors: Mapping[str, tuple[float, float]],
    base_latlon: tuple[float, float],
    seed: int = 0,
    airframe: Airframe | None = None,
    iterations: int = 1,
    remaining_wh: Mapping[str, float] | None = None,
    speed_mps: float = DEFAULT_SPEED_MPS,
    join_m: float = JOIN_M,
) -> dict[str, list[tuple[float, float]]]:
    """Share the unsurveyed waypoints among the surviving SDs.

    Parameters
    ----------
    unsurveyed : sequence of (lat, lon)
        Waypoints not yet flown, in perimeter order (consecutive points
        closer than ``join_m`` are treated as one stretch of perimeter).
    survivors : mapping drone id -> (lat, lon)
        Current positions of the surviving SDs.
    base_latlon : (lat, lon)
        Where each drone returns (energy check only).
    seed : int
        Used only when several survivors are at the same place (e.g. still
        at the base): all but one of them start from seeded random waypoints
        instead, so they do not split one cluster between them.
    airframe : Airframe, optional
        If given, each new sortie (position -> route -> base) must fit
        ``remaining_wh[id]`` (default: the airframe's usable energy), else
        :class:`InsufficientFleet` is raised.
    iterations : int
        k-means steps; 1 assigns every waypoint to its nearest survivor.

    Returns
    -------
    dict drone id -> list of (lat, lon) in flight order; every survivor is a
    key, and every unsurveyed waypoint appears in exactly one list, once.
    """
    ids = list(survivors)
    pts = np.asarray(unsurveyed, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return {i: [] for i in ids}
    if not ids:
        raise InsufficientFleet(
            needed_sd=None,
            n_sd=0,
            worst_energy_wh=float("nan"),
            usable_wh=float("nan"),
            detail=f"no surviving service drone for {len(pts)} unsurveyed waypoints",
        )
    cent = np.asarray([survivors[i] for i in ids], dtype=np.float64).reshape(-1, 2)
    rng = np.random.default_rng(seed)
    for k in range(1, len(cent)):
        d = haversine_m_vec(cent[k, 0], cent[k, 1], cent[:k, 0], cent[:k, 1])
        if float(d.min()) < _SAME_PLACE_M:
            cent[k] = pts[int(rng.integers(len(pts)))]
    labels, _ = kmeans_haversine(
        pts, n_clusters=len(cent), iterations=iterations, init_centroids=cent
    )
    ring, pos, sizes = _chains(pts, join_m)
    out: dict[str, list[tuple[float, float]]] = {}
    short: list[tuple[float, float, float, str]] = []  # (deficit, need, have, id)
    for k, sid in enumerate(ids):
        here = (float(survivors[sid][0]), float(survivors[sid][1]))
        order = order_route(
            np.flatnonzero(labels == k),
            latlon=pts,
            ring=ring,
            pos=pos,
            ring_sizes=sizes,
            start_latlon=here,
            end_latlon=(float(base_latlon[0]), float(base_latlon[1])),
        )
        route = [(float(a), float(b)) for a, b in pts[order]]
        out[sid] = route
        if airframe is not None and route:
            dist = path_length_m([here, *route, base_latlon])
            need = airframe.energy_wh(distance_m=dist, speed_mps=speed_mps)
            have = remaining_wh.get(sid, airframe.usable_wh) if remaining_wh else airframe.usable_wh
            if need > have:
                short.append((need - have, need, have, sid))
    if short:
        _, need, have, sid = max(short)
        raise InsufficientFleet(
            needed_sd=None,
            n_sd=len(ids),
            worst_energy_wh=need,
            usable_wh=have,
            detail=f"{sid} would need {need:.1f} Wh but has {have:.1f} Wh "
            f"({len(short)} drone(s) short); send more service drones",
        )
    return out


def _region(perimeter: Perimeter | BaseGeometry) -> BaseGeometry:
    return fire_geometry(perimeter)[2]


def replace_hover_points(
    *,
    perimeter: Perimeter | BaseGeometry,
    n_cd: int,
    seed: int = 0,
    alt_m: float = DEFAULT_CD_ALT_M,
    n_candidates: int = DEFAULT_CANDIDATES,
) -> list[tuple[float, float]]:
    """Farthest-first hover points for ``n_cd`` coordinators (paper §4.2, §5.1).

    The same seeded procedure as planning, so ``n_cd`` equal to the planned
    count gives the planned points. ``alt_m`` is validated; the points are
    ``(lat, lon)`` flown at that altitude.
    """
    if not alt_m > 0:
        raise InputError(f"hover altitude must be > 0 m, got {alt_m}")
    pts, _ = hover_points(
        region=_region(perimeter), n_cd=n_cd, seed=seed, n_candidates=n_candidates
    )
    return [(float(a), float(b)) for a, b in pts]


def reassign_hover_points(
    *,
    perimeter: Perimeter | BaseGeometry,
    current: Mapping[str, tuple[float, float]],
    seed: int = 0,
    alt_m: float = DEFAULT_CD_ALT_M,
    n_candidates: int = DEFAULT_CANDIDATES,
) -> dict[str, tuple[float, float]]:
    """New hover points for the surviving CDs that keep each close to where it is.

    Farthest-first over the same seeded candidates, started from the
    candidate nearest a survivor, then a min-sum-of-squared-moves matching.
    """
    if not alt_m > 0:
        raise InputError(f"hover altitude must be > 0 m, got {alt_m}")
    ids = list(current)
    if not ids:
        return {}
    cur = np.asarray([current[i] for i in ids], dtype=np.float64)
    rng = np.random.default_rng(seed)
    cands = sample_candidates(_region(perimeter), n=max(n_candidates, len(ids)), rng=rng)
    d = haversine_m_vec(cands[:, None, 0], cands[:, None, 1], cur[None, :, 0], cur[None, :, 1])
    first = int(d.min(axis=1).argmin())
    chosen = cands[farthest_first(cands, k=len(ids), first=first)]
    match = match_to_current(cur, chosen)
    return {
        sid: (float(chosen[match[k], 0]), float(chosen[match[k], 1])) for k, sid in enumerate(ids)
    }


def unsurveyed_from_plan(
    plan: FleetPlan, *, surveyed: Mapping[str, int]
) -> list[tuple[float, float]]:
    """The waypoints no SD has flown yet, in perimeter order.

    ``surveyed[id]`` is how many of that SD's route waypoints it has flown
    (missing ids: none). Lost and surviving drones alike contribute their
    remaining waypoints.
    """
    rest: list[NDArray[np.int64]] = []
    for s in plan.sd:
        k = int(surveyed.get(s.drone_id, 0))
        if not 0 <= k <= len(s.waypoint_indices):
            raise InputError(f"{s.drone_id}: surveyed={k} is outside 0..{len(s.waypoint_indices)}")
        rest.append(np.asarray(unflown(s.waypoint_indices.tolist(), flown=k), dtype=np.int64))
    idx = np.sort(np.concatenate(rest)) if rest else np.zeros(0, dtype=np.int64)
    return [(float(a), float(b)) for a, b in plan.waypoints.latlon[idx]]


def repartition_missions(
    assignment: Mapping[str, Sequence[tuple[float, float]]],
    *,
    base_latlon: tuple[float, float],
    alt_m: float,
    speed_mps: float = DEFAULT_SPEED_MPS,
) -> dict[str, list[MissionItem]]:
    """Mission items for airborne SDs (no takeoff): home, speed, waypoints, RTL."""
    return {
        sid: sd_mission_items(
            home_latlon=base_latlon,
            route_latlon=list(route),
            alt_m=alt_m,
            speed_mps=speed_mps,
            takeoff=False,
        )
        for sid, route in assignment.items()
    }


__all__ = [
    "JOIN_M",
    "reassign_hover_points",
    "repartition_after_sd_loss",
    "repartition_missions",
    "replace_hover_points",
    "unsurveyed_from_plan",
]
