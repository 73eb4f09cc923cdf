"""SD missions follow the perimeter: a new version is surveyed where it is not yet surveyed.

When the fire moves (a confirmed version, :mod:`groundstation.basestation.firefollow`), the
base station:

1. densifies the new version's outline as the first plan does (spot fires within reach
   included, :func:`missions.densify.survey_outline`, the plan's waypoint spacing);
2. drops the new waypoints that lie within ``covered_m`` of a waypoint some SD has already
   flown (the autopilot's current item decides, :mod:`missions.progress`): that stretch of
   perimeter did not move;
3. re-partitions what is left among the SDs from where they are, with the first plan's
   energy check (each sortie position -> route -> base against the drone's *remaining*
   energy, from its battery). A sortie that does not fit is, with ``on_short="refuse"``,
   an :class:`~missions.partition.InsufficientFleet` and nothing is uploaded (the SDs keep
   flying missions they can finish); with ``"split"`` (the responder's choice) the drone
   flies the longest start of its leg that fits and the rest is reported as ``left_over``
   (announced: more drones, or the next sortie, must fly it);
4. uploads and starts the new missions on every SD at once (the loss re-partition's
   airborne missions: no takeoff).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from groundstation.planning.replan import repartition_after_sd_loss, repartition_missions
from groundstation.replan.sd_loss import SD_SPEED_MPS, SdReplan
from groundstation.replan.vehicles import MissionSink, all_drones
from groundstation.replan.waypoints import flown_waypoints
from missions.clock import Clock
from missions.densify import DEFAULT_SPACING_M, outline_waypoints, survey_outline
from missions.energy import Airframe
from missions.geodesy import LocalENU, haversine_m_vec
from missions.items import MissionItem
from missions.perimeter import Perimeter

LatLon = tuple[float, float]
COVERED_M = 60.0  # a new waypoint this close to a flown one is already surveyed


def unsurveyed_waypoints(
    perimeter: Perimeter,
    *,
    flown: Sequence[LatLon],
    spacing_m: float = DEFAULT_SPACING_M,
    covered_m: float = COVERED_M,
) -> list[LatLon]:
    """The new version's survey waypoints, in perimeter order, minus those already flown."""
    wps = outline_waypoints(survey_outline(perimeter.geometry), max_spacing_m=spacing_m)
    pts = np.asarray(wps.latlon, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return []
    if len(flown):
        enu = LocalENU(lat0_deg=float(pts[:, 0].mean()), lon0_deg=float(pts[:, 1].mean()))
        f = np.asarray(flown, dtype=np.float64).reshape(-1, 2)
        fe = np.column_stack(enu.to_en(f[:, 0], f[:, 1]))
        pe = np.column_stack(enu.to_en(pts[:, 0], pts[:, 1]))
        dist, _ = cKDTree(fe).query(pe, k=1)
        pts = pts[dist > covered_m]
    return [(float(a), float(b)) for a, b in pts]


def remaining_wh(airframe: Airframe, battery_pct: Mapping[str, float]) -> dict[str, float]:
    """Energy each SD may still spend above its reserve, from its battery (unknown: a full pack)."""
    out: dict[str, float] = {}
    for sd, pct in battery_pct.items():
        if pct >= 0:
            out[sd] = max(0.0, airframe.battery_wh * (pct / 100.0 - airframe.reserve_frac))
    return out


def split_to_energy(
    route: Sequence[LatLon],
    *,
    here: LatLon,
    base_latlon: LatLon,
    have_wh: float,
    airframe: Airframe,
    speed_mps: float,
) -> tuple[list[LatLon], list[LatLon]]:
    """The longest start of ``route`` a drone at ``here`` can fly and still reach the base,
    and the rest (the planner's sortie energy: here -> route -> base at ``speed_mps``)."""
    pts = [here, *route]
    lat = np.asarray([p[0] for p in pts])
    lon = np.asarray([p[1] for p in pts])
    legs = haversine_m_vec(lat[:-1], lon[:-1], lat[1:], lon[1:])
    out_m = np.concatenate([[0.0], np.cumsum(legs)])[1:]  # along the route to each waypoint
    home_m = haversine_m_vec(lat[1:], lon[1:], base_latlon[0], base_latlon[1])
    need = airframe.energy_wh(distance_m=1.0, speed_mps=speed_mps) * (out_m + home_m)
    n = int(np.searchsorted(need > have_wh, True))  # first waypoint that does not fit
    return list(route[:n]), list(route[n:])


@dataclass
class PerimeterReplan(SdReplan):
    """An :class:`SdReplan` for a new perimeter version."""

    version_id: str = ""
    new_waypoints: int = 0
    left_over: dict[str, list[LatLon]] = field(default_factory=dict)  # split off: not flown

    def summary(self) -> dict[str, Any]:
        return {
            **super().summary(),
            "version": self.version_id,
            "new_waypoints": self.new_waypoints,
            "left_over": sum(len(v) for v in self.left_over.values()),
        }


async def replan_for_perimeter(
    *,
    perimeter: Perimeter,
    missions: Mapping[str, Sequence[MissionItem]],
    positions: Mapping[str, LatLon],
    mission_seq: Mapping[str, int | None],
    base_latlon: LatLon,
    sink: MissionSink,
    clock: Clock,
    airframe: Airframe | None = None,
    battery_pct: Mapping[str, float] | None = None,
    already_flown: Sequence[LatLon] = (),
    alt_m: float = 40.0,
    speed_mps: float = SD_SPEED_MPS,
    spacing_m: float = DEFAULT_SPACING_M,
    covered_m: float = COVERED_M,
    seed: int = 0,
    on_short: str = "refuse",
) -> PerimeterReplan:
    """Re-plan the SDs over ``perimeter``'s unsurveyed part and fly it (module docstring).

    Raises
    ------
    InsufficientFleet
        ``on_short="refuse"`` and a new sortie does not fit a drone's remaining energy;
        nothing is uploaded.
    """
    if on_short not in ("refuse", "split"):
        raise ValueError(f"on_short must be 'refuse' or 'split', got {on_short!r}")
    t0 = time.perf_counter()
    flown = list(already_flown)
    for sd, items in missions.items():
        flown += flown_waypoints(items, mission_seq.get(sd))
    todo = unsurveyed_waypoints(perimeter, flown=flown, spacing_m=spacing_m, covered_m=covered_m)
    af = airframe or Airframe()
    have = remaining_wh(af, battery_pct or {})
    survivors = {sd: positions[sd] for sd in missions if sd in positions}
    parts = repartition_after_sd_loss(
        unsurveyed=todo,
        survivors=survivors,
        base_latlon=base_latlon,
        seed=seed,
        airframe=af if on_short == "refuse" else None,  # the first plan's check: refuse
        remaining_wh=have,
        speed_mps=speed_mps,
    )
    left: dict[str, list[LatLon]] = {}
    if on_short == "split":
        for sd, route in parts.items():
            fit, rest = split_to_energy(
                route,
                here=survivors[sd],
                base_latlon=base_latlon,
                have_wh=have.get(sd, af.usable_wh),
                airframe=af,
                speed_mps=speed_mps,
            )
            parts[sd] = fit
            if rest:
                left[sd] = rest
    new = repartition_missions(parts, base_latlon=base_latlon, alt_m=alt_m, speed_mps=speed_mps)
    plan_ms = (time.perf_counter() - t0) * 1000.0
    t1 = time.perf_counter()
    uploaded, failed = await all_drones(
        {sd: sink.upload_and_start(sd, items) for sd, items in new.items() if parts[sd]}
    )
    return PerimeterReplan(
        lost=[],
        parts=parts,
        before={sd: [] for sd in missions},
        missions=new,
        uploaded=uploaded,
        failed=failed,
        plan_ms=plan_ms,
        upload_ms=(time.perf_counter() - t1) * 1000.0,
        version_id=str(perimeter.version_id),
        new_waypoints=len(todo),
        left_over=left,
    )
