"""Partition the survey waypoints among the SDs, route and price each cluster, size the fleet.

One seeded haversine k-means over the main rings (spot-fire rings go whole to the cluster
that flies them cheapest), :func:`missions.partition.order_route` per cluster, and the
energy of each route under both scopes (see :mod:`groundstation.planning.planner`).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from groundstation.planning.fleet_plan import DEFAULT_SD_ALT_M, DEFAULT_SPEED_MPS, EnergyScope
from missions.densify import DEFAULT_SPACING_M, Waypoints
from missions.energy import Airframe
from missions.geodesy import haversine_m, haversine_m_vec
from missions.partition import (
    farthest_round_trip_m,
    kmeans_haversine,
    order_route,
    round_trip_limit_m,
)

# The minimum-fleet search tries at most this many SDs (a fleet, not an air force).
MAX_SEARCH_SD = 256


@dataclass(frozen=True)
class Routes:
    order: list[NDArray[np.int64]]
    approach: NDArray[np.float64]
    survey: NDArray[np.float64]
    hop: NDArray[np.float64]
    ret: NDArray[np.float64]


def _routes(
    wps: Waypoints,
    labels: NDArray[np.int64],
    n: int,
    base: tuple[float, float],
    survey_leg_max_m: float,
) -> Routes:
    ll = wps.latlon
    order, app, sur, hop, ret = [], np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    by_label = np.argsort(labels, kind="stable")
    counts = np.bincount(labels, minlength=n)
    starts = np.cumsum(counts) - counts
    for k in range(n):
        idx = by_label[starts[k] : starts[k] + counts[k]]
        r = order_route(
            idx, latlon=ll, ring=wps.ring, pos=wps.pos, ring_sizes=wps.ring_sizes, start_latlon=base
        )
        order.append(r)
        if len(r) == 0:
            continue
        p = ll[r]
        legs = haversine_m_vec(p[:-1, 0], p[:-1, 1], p[1:, 0], p[1:, 1])
        is_survey = legs <= survey_leg_max_m
        sur[k] = float(legs[is_survey].sum())
        hop[k] = float(legs[~is_survey].sum())
        app[k] = haversine_m(base[0], base[1], float(p[0, 0]), float(p[0, 1]))
        ret[k] = haversine_m(float(p[-1, 0]), float(p[-1, 1]), base[0], base[1])
    return Routes(order=order, approach=app, survey=sur, hop=hop, ret=ret)


def _energies(
    r: Routes, af: Airframe, speed: float, alt: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    per_m = af.energy_wh(distance_m=1.0, speed_mps=speed)
    climb = af.energy_wh(distance_m=0.0, speed_mps=speed, climb_m=alt)
    survey_e = (r.survey + r.hop) * per_m
    sortie_e = (r.approach + r.survey + r.hop + r.ret) * per_m + climb
    return survey_e, sortie_e


def _labels(
    wps: Waypoints,
    n: int,
    seed: int,
    iterations: int,
    base: tuple[float, float],
    survey_leg_max_m: float,
    limit_m: float = float("inf"),
) -> NDArray[np.int64]:
    """Cluster labels: k-means over the main rings, then each spot-fire ring whole to a cluster.

    Spot fires leave the main draw as it is. Each goes, largest first, to the cluster whose
    survey so far plus the detour (there and back from its nearest waypoint, and the spot's
    ring) is shortest, so a long route is not made longer when a neighbour can fly it.
    """
    main = wps.main_mask
    if main.all():
        labels, _ = kmeans_haversine(wps.latlon, n_clusters=n, seed=seed, iterations=iterations)
        return labels
    main_labels, _ = kmeans_haversine(
        wps.latlon[main], n_clusters=n, seed=seed, iterations=iterations
    )
    labels = np.full(len(wps), -1, dtype=np.int64)
    labels[main] = main_labels
    next_leg = _next_leg_m(wps)
    n_main = len(wps.ring_sizes) - wps.spot_rings
    main_wps = Waypoints(
        latlon=wps.latlon[main],
        ring=wps.ring[main],
        pos=wps.pos[main],
        ring_sizes=wps.ring_sizes[:n_main],
    )
    flown = _routes(main_wps, main_labels, n, base, survey_leg_max_m)
    load_m = flown.survey + flown.hop
    main_ll = wps.latlon[main]
    spots = [int(r) for r in np.unique(wps.ring[~main])]
    spots.sort(key=lambda r: -float(next_leg[wps.ring == r].sum()))
    for r in spots:
        on = wps.ring == r
        ring_m = float(next_leg[on].sum())
        c = wps.latlon[on].mean(axis=0)
        d = haversine_m_vec(main_ll[:, 0], main_ll[:, 1], np.full(len(main_ll), c[0]), c[1])
        nearest_m = np.full(n, np.inf)
        np.minimum.at(nearest_m, main_labels, d)
        cost = load_m + 2.0 * nearest_m + ring_m
        k = int(np.argmin(np.where(cost <= limit_m, cost, cost + 1e12)))
        labels[on] = k
        load_m[k] = cost[k]
    return labels


def assign_routes(
    wps: Waypoints,
    n_sd: int,
    seed: int,
    iterations: int,
    base: tuple[float, float],
    survey_leg_max_m: float,
    af: Airframe,
    speed: float,
    alt: float,
    scope: EnergyScope,
    labels: NDArray[np.int64] | None = None,
) -> tuple[NDArray[np.int64], Routes, NDArray[np.float64], NDArray[np.float64]]:
    """Partition, route and price; ``labels`` from :func:`_labels` when the caller has them."""
    if labels is None:
        limit_m = af.usable_wh / af.energy_wh(distance_m=1.0, speed_mps=speed)
        labels = _labels(wps, n_sd, seed, iterations, base, survey_leg_max_m, limit_m)
    routes = _routes(wps, labels, n_sd, base, survey_leg_max_m)
    survey_e, sortie_e = _energies(routes, af, speed, alt)
    # The detour estimate can be short of the routed one: a spot fire that pushed its route
    # past one battery moves to the route with the most energy left, if that one still fits.
    for r in np.unique(wps.ring[~wps.main_mask]) if wps.spot_rings else ():
        on = wps.ring == r
        k = int(labels[on][0])
        e = survey_e if scope == "survey" else sortie_e
        if e[k] <= af.usable_wh:
            continue
        trial = labels.copy()
        trial[on] = int(np.argmin(e))
        t_routes = _routes(wps, trial, n_sd, base, survey_leg_max_m)
        t_survey, t_sortie = _energies(t_routes, af, speed, alt)
        t_e = t_survey if scope == "survey" else t_sortie
        if t_e.max() < e.max():
            labels, routes, survey_e, sortie_e = trial, t_routes, t_survey, t_sortie
    return labels, routes, survey_e, sortie_e


@dataclass(frozen=True)
class PartitionAssessment:
    """The most demanding SD of one partition, under both energy scopes."""

    n_sd: int
    seed: int
    worst_cluster_m: float
    worst_sortie_m: float
    worst_survey_wh: float
    worst_sortie_wh: float
    usable_wh: float

    @property
    def survey_feasible(self) -> bool:
        return self.worst_survey_wh <= self.usable_wh

    @property
    def sortie_feasible(self) -> bool:
        return self.worst_sortie_wh <= self.usable_wh


def assess_partition(
    *,
    waypoints: Waypoints,
    n_sd: int,
    seed: int,
    iterations: int,
    base_latlon: tuple[float, float],
    airframe: Airframe,
    speed_mps: float = DEFAULT_SPEED_MPS,
    sd_alt_m: float = DEFAULT_SD_ALT_M,
    spacing_m: float = DEFAULT_SPACING_M,
) -> PartitionAssessment:
    """Partition and route as :func:`plan_fleet` does, and report the worst routes."""
    _, r, survey_e, sortie_e = assign_routes(
        waypoints,
        n_sd,
        seed,
        iterations,
        base_latlon,
        spacing_m + 0.05,
        airframe,
        speed_mps,
        sd_alt_m,
        "survey",
    )
    return PartitionAssessment(
        n_sd=n_sd,
        seed=seed,
        worst_cluster_m=float((r.survey + r.hop).max()),
        worst_sortie_m=float((r.approach + r.survey + r.hop + r.ret).max()),
        worst_survey_wh=float(survey_e.max()),
        worst_sortie_wh=float(sortie_e.max()),
        usable_wh=airframe.usable_wh,
    )


def minimum_feasible_sd(
    *,
    waypoints: Waypoints,
    start: int,
    seed: int,
    iterations: int,
    base_latlon: tuple[float, float],
    airframe: Airframe,
    speed_mps: float,
    sd_alt_m: float,
    energy_scope: EnergyScope,
    spacing_m: float = DEFAULT_SPACING_M,
    max_sd: int = MAX_SEARCH_SD,
) -> int | None:
    """The smallest SD count ``>= start`` whose every route fits the battery (same seed and rule).

    ``None`` when none can: under the ``sortie`` scope, a waypoint beyond
    round-trip range of the base, or when no count up to ``max_sd`` does. The
    search is linear because a seeded k-means is not monotone in the count;
    it shows progress on a terminal.
    """
    usable = airframe.usable_wh
    if energy_scope == "sortie":
        limit = round_trip_limit_m(airframe=airframe, speed_mps=speed_mps, climb_m=sd_alt_m)
        if farthest_round_trip_m(waypoints.latlon, base_latlon) > limit:
            return None
    per_m = airframe.energy_wh(distance_m=1.0, speed_mps=speed_mps)
    next_leg = _next_leg_m(waypoints)
    counts = range(max(1, start), min(len(waypoints), max_sd) + 1)
    for n in tqdm(
        counts,
        desc="minimum fleet",
        unit="SD count",
        file=sys.stderr,
        disable=not sys.stderr.isatty(),
        leave=False,
    ):
        labels = _labels(
            waypoints, n, seed, iterations, base_latlon, spacing_m + 0.05, usable / per_m
        )
        # a lower bound that needs no routing: the legs between ring neighbours of the same cluster
        # are flown whatever the order; a count that fails it is out without routing every cluster
        # (less one leg per ring: a cluster that owns a whole ring does not fly its closing leg)
        slack = float(next_leg.max()) * len(waypoints.ring_sizes)
        if (
            float(_survey_m_by_label(waypoints, labels, n, next_leg).max()) - slack
        ) * per_m > usable:
            continue
        _, _, survey_e, sortie_e = assign_routes(
            waypoints,
            n,
            seed,
            iterations,
            base_latlon,
            spacing_m + 0.05,
            airframe,
            speed_mps,
            sd_alt_m,
            energy_scope,
            labels=labels,  # already clustered for the lower bound
        )
        e = survey_e if energy_scope == "survey" else sortie_e
        if float(e.max()) <= usable:
            return int(n)
    return None


def _next_leg_m(wps: Waypoints) -> NDArray[np.float64]:
    """Length of the leg from each waypoint to the next one along its ring (closing leg included)."""
    nxt = np.arange(len(wps)) + 1
    ends = wps.ring_starts + np.asarray(wps.ring_sizes) - 1
    nxt[ends] = wps.ring_starts
    a, b = wps.latlon, wps.latlon[nxt]
    return np.asarray(haversine_m_vec(a[:, 0], a[:, 1], b[:, 0], b[:, 1]))


def _survey_m_by_label(
    wps: Waypoints, labels: NDArray[np.int64], n: int, next_leg: NDArray[np.float64]
) -> NDArray[np.float64]:
    nxt = np.arange(len(wps)) + 1
    ends = wps.ring_starts + np.asarray(wps.ring_sizes) - 1
    nxt[ends] = wps.ring_starts
    same = labels == labels[nxt]
    return np.asarray(
        np.bincount(labels[same], weights=next_leg[same], minlength=n), dtype=np.float64
    )
