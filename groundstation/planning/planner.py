"""The base station's flight planner (paper §4.1–4.2): one call from a perimeter to every mission.

:func:`plan_fleet` chains the pure pieces in ``missions``:

1. the flown outline (:func:`missions.densify.survey_outline`, rule stated
   in the summary) and 10 m waypoints (:func:`missions.densify.densify_rings`);
2. one seeded haversine k-means iteration (``iterations`` to go further),
   one cluster per service drone (SD), ordered into a route from the base
   station with return to launch (:func:`missions.partition.order_route`);
3. energy feasibility with :class:`missions.energy.Airframe` at 5 m/s with
   the airframe's reserve, raising :class:`InsufficientFleet` with the
   minimum SD count that works;
4. coordinator (CD) hover points by farthest-first over random candidates
   in the fire region (:mod:`missions.placement`);
5. mission items, an inclusion geofence with ceiling, and the base station
   as rally point, validated.

Energy scope
------------
The paper checks "that the assigned cluster of waypoints can be fully
traversed" by its SD. With ``energy_scope="survey"`` (default) that is what
is enforced: the cluster path from its first to its last waypoint. The
sortie (climb, flight from the base, the cluster, flight back) is always
computed and reported; ``energy_scope="sortie"`` enforces it instead. From
a single base outside a 12–17 km wide fire, the longest sorties of Hughes,
Eaton and Palisades are 18–36 km at 5 m/s, beyond a multirotor battery
(~11.6 km here), so the sortie scope rejects every paper fleet there; see
:mod:`groundstation.planning.feasibility`.

Default base station
--------------------
Without ``base_latlon`` the base is put ``base_offset_m`` (500 m) outside
the flown outline, at the point of that offset ring that minimises the
distance to the farthest waypoint (so the longest sortie is as short as it
can be from outside the fire). It is a geometric choice: check it against
roads and terrain before flying (``--base LAT,LON`` overrides it).
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from groundstation.planning.fleet_plan import (
    DEFAULT_CD_ALT_M,
    DEFAULT_SD_ALT_M,
    DEFAULT_SPEED_MPS,
    CoordinatorDronePlan,
    EnergyScope,
    FleetPlan,
    ServiceDronePlan,
)
from groundstation.planning.partitioning import MAX_SEARCH_SD, assign_routes, minimum_feasible_sd
from groundstation.planning.siting import (
    DEFAULT_BASE_OFFSET_M,
    default_base_station,
    fire_geometry,
    hover_points,
)
from missions.densify import DEFAULT_SPACING_M, OutlineRule, outline_waypoints, survey_outline
from missions.energy import Airframe
from missions.errors import InputError
from missions.fence import DEFAULT_FENCE_MARGIN_M, DEFAULT_MAX_ALT_M, build_fence, validate_fence
from missions.geodesy import haversine_m, haversine_m_vec
from missions.partition import InsufficientFleet, farthest_round_trip_m, round_trip_limit_m
from missions.perimeter import Perimeter
from missions.placement import DEFAULT_CANDIDATES
from missions.plan_items import cd_mission_items, sd_mission_items

# The paper's fleets (§7): (service drones, coordinator drones).
FLEETS: dict[str, tuple[int, int]] = {"small": (10, 3), "medium": (20, 5), "large": (40, 8)}
# Plans above this many survey waypoints are refused before any partitioning: 2 000 km of
# flown outline at 10 m (the largest 2025 WFIGS fires are a few hundred km around).
MAX_PLAN_WAYPOINTS = 200_000


def outline_length_m(rings: Sequence[Sequence[tuple[float, float]]]) -> float:
    """Total length of closed lat/lon rings, in metres."""
    total = 0.0
    for ring in rings:
        a = np.asarray(ring, dtype=np.float64).reshape(-1, 2)
        if len(a) > 1:
            b = np.roll(a, -1, axis=0)
            total += float(haversine_m_vec(a[:, 0], a[:, 1], b[:, 0], b[:, 1]).sum())
    return total


def check_plan_size(rings: Sequence[Sequence[tuple[float, float]]], *, spacing_m: float) -> None:
    """Refuse an outline that would densify to more than :data:`MAX_PLAN_WAYPOINTS`."""
    length_m = outline_length_m(rings)
    n = length_m / spacing_m
    if n > MAX_PLAN_WAYPOINTS:
        raise InputError(
            f"the flown outline is {length_m / 1000:,.0f} km long: {n:,.0f} waypoints at "
            f"{spacing_m:g} m, more than the {MAX_PLAN_WAYPOINTS:,} planned at once; plan a "
            "part of the fire (a smaller --perimeter), or raise --min-area to drop small polygons"
        )


def plan_fleet(
    *,
    perimeter: Perimeter | BaseGeometry,
    n_sd: int,
    n_cd: int,
    base_latlon: tuple[float, float] | None = None,
    seed: int = 0,
    iterations: int = 1,
    airframe: Airframe | None = None,
    speed_mps: float = DEFAULT_SPEED_MPS,
    sd_alt_m: float = DEFAULT_SD_ALT_M,
    cd_alt_m: float = DEFAULT_CD_ALT_M,
    spacing_m: float = DEFAULT_SPACING_M,
    outline_rule: OutlineRule | None = None,
    energy_scope: EnergyScope = "survey",
    check_energy: bool = True,
    n_candidates: int = DEFAULT_CANDIDATES,
    fence_margin_m: float = DEFAULT_FENCE_MARGIN_M,
    max_alt_m: float = DEFAULT_MAX_ALT_M,
    base_offset_m: float = DEFAULT_BASE_OFFSET_M,
) -> FleetPlan:
    """Plan a fleet's missions for one perimeter.

    Parameters
    ----------
    perimeter : Perimeter or shapely geometry
        The fire, (lon, lat) inside.
    n_sd, n_cd : int
        Service and coordinator drones (``FLEETS`` has the paper's three).
    base_latlon : (lat, lon) or None
        The base station (home and rally point of every drone); ``None``
        places it by the rule of :func:`default_base_station`.
    seed : int
        Seeds the SD centroid sample and the CD candidates.
    iterations : int
        k-means iterations; 1 is the paper's.
    airframe : Airframe, optional
        Defaults to ``Airframe()`` (DJI M350 RTK class; see :mod:`missions.energy`).
    speed_mps, sd_alt_m, cd_alt_m : float
        Survey speed (paper: 5 m/s), SD survey altitude and CD hover altitude (m above home).
    energy_scope : {"survey", "sortie"}
        What must fit the usable battery (see the module docstring).
    check_energy : bool
        Raise :class:`InsufficientFleet` when a route does not fit.

    Raises
    ------
    InsufficientFleet
        With ``needed_sd``, the minimum SD count (same seed and rule) that works.
    InputError, FenceError
        Bad counts or altitudes; a fence that fails validation.
    """
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    af = airframe or Airframe()
    if n_sd < 1:
        raise InputError(f"need at least one service drone, got n_sd={n_sd}")
    if energy_scope not in ("survey", "sortie"):
        raise InputError(f"energy_scope must be 'survey' or 'sortie', got {energy_scope!r}")
    for name, alt in (("sd_alt_m", sd_alt_m), ("cd_alt_m", cd_alt_m)):
        if not 0 < alt <= max_alt_m:
            raise InputError(f"{name}={alt} must be in (0, max_alt_m={max_alt_m}]")
    fire, version, geom = fire_geometry(perimeter)
    outline = survey_outline(geom, rule=outline_rule)
    check_plan_size(outline.rings, spacing_m=spacing_m)
    wps = outline_waypoints(outline, max_spacing_m=spacing_m)
    if n_sd > len(wps):
        raise InputError(f"{n_sd} service drones for only {len(wps)} waypoints")
    timings["outline_densify"] = (time.perf_counter() - t0) * 1e3
    t1 = time.perf_counter()
    if base_latlon is None:
        base, base_note = default_base_station(outline, wps, offset_m=base_offset_m)
    else:
        base = (float(base_latlon[0]), float(base_latlon[1]))
        base_note = "given"
        if shapely.contains_xy(geom, base[1], base[0]):
            base_note = "given (inside the fire perimeter: check it is safe)"
    timings["base"] = (time.perf_counter() - t1) * 1e3
    t1 = time.perf_counter()
    leg_max = spacing_m + 0.05
    labels, routes, survey_e, sortie_e = assign_routes(
        wps, n_sd, seed, iterations, base, leg_max, af, speed_mps, sd_alt_m, energy_scope
    )
    timings["partition_route"] = (time.perf_counter() - t1) * 1e3
    usable = af.usable_wh
    enforced = survey_e if energy_scope == "survey" else sortie_e
    if check_energy and float(enforced.max()) > usable:
        needed = minimum_feasible_sd(
            waypoints=wps,
            start=n_sd + 1,
            seed=seed,
            iterations=iterations,
            base_latlon=base,
            airframe=af,
            speed_mps=speed_mps,
            sd_alt_m=sd_alt_m,
            energy_scope=energy_scope,
            spacing_m=spacing_m,
        )
        detail = f"energy scope {energy_scope}, seed {seed}, {iterations} k-means iteration(s)"
        far_m = farthest_round_trip_m(wps.latlon, base)
        limit_m = round_trip_limit_m(airframe=af, speed_mps=speed_mps, climb_m=sd_alt_m)
        if needed is None and (energy_scope == "survey" or far_m <= limit_m):
            detail = f"no fleet of up to {MAX_SEARCH_SD} SDs fits the battery ({detail})"
        elif needed is None:
            far = far_m / 1000
            detail = (
                f"the farthest waypoint is a {far:.1f} km round trip from the base, beyond the "
                f"{round_trip_limit_m(airframe=af, speed_mps=speed_mps, climb_m=sd_alt_m) / 1000:.1f} km "
                f"one battery flies ({detail})"
            )
        raise InsufficientFleet(
            needed_sd=needed,
            n_sd=n_sd,
            worst_energy_wh=float(enforced.max()),
            usable_wh=usable,
            detail=detail,
        )
    t1 = time.perf_counter()
    hover, cands = hover_points(region=geom, n_cd=n_cd, seed=seed, n_candidates=n_candidates)
    timings["hover_points"] = (time.perf_counter() - t1) * 1e3
    t1 = time.perf_counter()
    sds: list[ServiceDronePlan] = []
    for k in range(n_sd):
        r = routes.order[k]
        pts = [(a, b) for a, b in wps.latlon[r].tolist()]
        dist = routes.approach[k] + routes.survey[k] + routes.hop[k] + routes.ret[k]
        sds.append(
            ServiceDronePlan(
                drone_id=f"sd-{k + 1}",
                waypoint_indices=r,
                route_latlon=pts,
                approach_m=float(routes.approach[k]),
                survey_m=float(routes.survey[k]),
                hop_m=float(routes.hop[k]),
                return_m=float(routes.ret[k]),
                flight_time_s=float(dist / speed_mps),
                energy_wh=float(sortie_e[k]),
                survey_energy_wh=float(survey_e[k]),
                feasible=bool(enforced[k] <= usable),
                sortie_feasible=bool(sortie_e[k] <= usable),
                items=sd_mission_items(
                    home_latlon=base, route_latlon=pts, alt_m=sd_alt_m, speed_mps=speed_mps
                ),
            )
        )
    cds: list[CoordinatorDronePlan] = []
    hover_w = af.hover_power_w
    for j, (lat, lon) in enumerate(hover):
        hp = (float(lat), float(lon))
        d = haversine_m(base[0], base[1], hp[0], hp[1])
        e = af.energy_wh(distance_m=d, speed_mps=speed_mps, climb_m=cd_alt_m)
        back = af.energy_wh(distance_m=d, speed_mps=speed_mps)
        endurance = max(0.0, (usable - e - back) * 3600.0 / hover_w)
        cds.append(
            CoordinatorDronePlan(
                drone_id=f"cd-{j + 1}",
                hover_latlon=hp,
                alt_m=cd_alt_m,
                transit_m=d,
                transit_energy_wh=e,
                hover_endurance_s=endurance,
                items=cd_mission_items(
                    home_latlon=base, hover_latlon=hp, alt_m=cd_alt_m, speed_mps=speed_mps
                ),
            )
        )
    timings["mission_items"] = (time.perf_counter() - t1) * 1e3
    t1 = time.perf_counter()
    fence = build_fence(
        region=outline.geometry,
        base_latlon=base,
        margin_m=fence_margin_m,
        max_alt_m=max_alt_m,
        extra_latlon=[c.hover_latlon for c in cds],
    )
    validate_fence(fence, home_latlon=base, rally_latlon=[base], waypoints_latlon=wps.latlon)
    rally = [(base[0], base[1], sd_alt_m)]
    timings["fence"] = (time.perf_counter() - t1) * 1e3
    timings["total"] = (time.perf_counter() - t0) * 1e3
    return FleetPlan(
        fire=fire,
        perimeter_version=version,
        base_latlon=base,
        base_note=base_note,
        outline=outline,
        waypoints=wps,
        labels=labels,
        sd=sds,
        cd=cds,
        fence=fence,
        rally=rally,
        airframe=af,
        speed_mps=speed_mps,
        sd_alt_m=sd_alt_m,
        cd_alt_m=cd_alt_m,
        seed=seed,
        iterations=iterations,
        energy_scope=energy_scope,
        hover_candidates=cands,
        timings_ms=timings,
    )


def fleet_counts(fleet: str | None, *, n_sd: int | None, n_cd: int | None) -> tuple[int, int]:
    """``(n_sd, n_cd)`` from ``--fleet small|medium|large`` or explicit counts."""
    if fleet is not None:
        if n_sd is not None or n_cd is not None:
            raise InputError("give either --fleet or --sd/--cd, not both")
        try:
            return FLEETS[fleet.lower()]
        except KeyError:
            raise InputError(f"unknown fleet {fleet!r}; choose {', '.join(FLEETS)}") from None
    if n_sd is None or n_cd is None:
        raise InputError("give --fleet small|medium|large, or both --sd N and --cd M")
    return n_sd, n_cd
