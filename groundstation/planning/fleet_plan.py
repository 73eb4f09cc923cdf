"""What the base station's planner returns: a :class:`FleetPlan` of per-drone plans, and its defaults.

:func:`~groundstation.planning.planner.plan_fleet` builds it; the CLI, replanning, the
emulation and the map read it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from missions.densify import DEFAULT_SPACING_M, SurveyOutline, Waypoints
from missions.energy import Airframe
from missions.fence import Fence
from missions.items import MissionItem
from missions.missionfiles import MissionFile

EnergyScope = Literal["survey", "sortie"]

DEFAULT_SD_ALT_M = 40.0
DEFAULT_CD_ALT_M = 80.0
DEFAULT_SPEED_MPS = 5.0  # paper §7


@dataclass(frozen=True)
class ServiceDronePlan:
    """One SD's survey.

    ``waypoint_indices`` index :attr:`FleetPlan.waypoints` in flight order;
    ``route_latlon`` are the same points. Distances: ``approach_m`` base to
    first waypoint, ``survey_m`` along the perimeter, ``hop_m`` between
    perimeter runs of the cluster, ``return_m`` last waypoint to base.
    """

    drone_id: str
    waypoint_indices: NDArray[np.int64]
    route_latlon: list[tuple[float, float]]
    approach_m: float
    survey_m: float
    hop_m: float
    return_m: float
    flight_time_s: float
    energy_wh: float
    survey_energy_wh: float
    feasible: bool
    sortie_feasible: bool
    items: list[MissionItem]

    @property
    def distance_m(self) -> float:
        """The whole sortie, base to base."""
        return self.approach_m + self.survey_m + self.hop_m + self.return_m

    @property
    def cluster_path_m(self) -> float:
        """First to last waypoint of the cluster (what the ``survey`` scope checks)."""
        return self.survey_m + self.hop_m


@dataclass(frozen=True)
class CoordinatorDronePlan:
    """One CD: where it hovers, and how long it can."""

    drone_id: str
    hover_latlon: tuple[float, float]
    alt_m: float
    transit_m: float
    transit_energy_wh: float
    hover_endurance_s: float
    items: list[MissionItem]


@dataclass(frozen=True)
class FleetPlan:
    """Everything the base station uploads, and the numbers behind it."""

    fire: str
    perimeter_version: str
    base_latlon: tuple[float, float]
    base_note: str
    outline: SurveyOutline
    waypoints: Waypoints
    labels: NDArray[np.int64]
    sd: list[ServiceDronePlan]
    cd: list[CoordinatorDronePlan]
    fence: Fence
    rally: list[tuple[float, float, float]]
    airframe: Airframe
    speed_mps: float
    sd_alt_m: float
    cd_alt_m: float
    seed: int
    iterations: int
    energy_scope: EnergyScope
    hover_candidates: NDArray[np.float64]
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def sd_routes_latlon(self) -> list[list[tuple[float, float]]]:
        """Each SD's survey waypoints in flight order (``sd-1`` first)."""
        return [s.route_latlon for s in self.sd]

    @property
    def cd_hover_latlon(self) -> list[tuple[float, float]]:
        """Each CD's hover point (``cd-1`` first)."""
        return [c.hover_latlon for c in self.cd]

    def drone(self, drone_id: str) -> ServiceDronePlan | CoordinatorDronePlan:
        for s in self.sd:
            if s.drone_id == drone_id:
                return s
        for c in self.cd:
            if c.drone_id == drone_id:
                return c
        raise KeyError(f"no drone {drone_id!r} in this plan")

    def mission_file(self, drone_id: str) -> MissionFile:
        """The mission, fence and rally point of one drone, ready for :mod:`missions.missionfiles`."""
        d = self.drone(drone_id)
        return MissionFile(
            items=list(d.items),
            fence=self.fence,
            rally=list(self.rally),
            cruise_speed_mps=self.speed_mps,
            hover_speed_mps=self.speed_mps,
        )

    def warnings(self) -> list[str]:
        """What an operator should know before flying this plan."""
        out: list[str] = []
        over = [s.drone_id for s in self.sd if not s.sortie_feasible]
        if over:
            out.append(
                f"{len(over)} of {len(self.sd)} SD sorties (base -> cluster -> base) exceed one battery "
                f"({self.airframe.usable_wh:.0f} Wh usable); the {self.energy_scope} scope was enforced. "
                "Move the base (--base), or enforce --energy-scope sortie"
            )
        if "inside" in self.base_note:
            out.append("the base station is inside the fire perimeter")
        if self.outline.dropped_polygons:
            out.append(
                f"{self.outline.dropped_polygons} fire polygon(s) below {self.outline.rule.min_area_m2:g} m² "
                "are not flown (outline rule)"
            )
        return out

    def summary(self) -> dict[str, Any]:
        """A JSON-able account of the plan (``plan.json``)."""
        af = self.airframe
        return {
            "fire": self.fire,
            "perimeter_version": self.perimeter_version,
            "base": {
                "lat_deg": self.base_latlon[0],
                "lon_deg": self.base_latlon[1],
                "note": self.base_note,
            },
            "outline": self.outline.summary(),
            "waypoints": {
                "count": len(self.waypoints),
                "max_spacing_m": DEFAULT_SPACING_M,
                "rings": list(self.waypoints.ring_sizes),
            },
            "assignment": {
                "method": "k-means, haversine, seeded sample of |S| waypoints as centroids",
                "seed": self.seed,
                "iterations": self.iterations,
            },
            "energy": {
                "scope_enforced": self.energy_scope,
                "airframe": af.name,
                "battery_wh": af.battery_wh,
                "reserve_frac": af.reserve_frac,
                "usable_wh": round(af.usable_wh, 2),
                "speed_mps": self.speed_mps,
                "cruise_power_w": round(af.power_w(speed_mps=self.speed_mps), 1),
                "hover_power_w": round(af.hover_power_w, 1),
                "all_sorties_feasible": all(s.sortie_feasible for s in self.sd),
            },
            "service_drones": [
                {
                    "id": s.drone_id,
                    "waypoints": len(s.waypoint_indices),
                    "waypoint_index_first": int(s.waypoint_indices[0])
                    if len(s.waypoint_indices)
                    else None,
                    "approach_m": round(s.approach_m, 1),
                    "survey_m": round(s.survey_m, 1),
                    "hop_m": round(s.hop_m, 1),
                    "return_m": round(s.return_m, 1),
                    "distance_m": round(s.distance_m, 1),
                    "flight_time_s": round(s.flight_time_s, 1),
                    "energy_wh": round(s.energy_wh, 2),
                    "survey_energy_wh": round(s.survey_energy_wh, 2),
                    "feasible": s.feasible,
                    "sortie_feasible": s.sortie_feasible,
                    "mission_items": len(s.items),
                }
                for s in self.sd
            ],
            "coordinator_drones": [
                {
                    "id": c.drone_id,
                    "hover_lat_deg": c.hover_latlon[0],
                    "hover_lon_deg": c.hover_latlon[1],
                    "alt_m": c.alt_m,
                    "transit_m": round(c.transit_m, 1),
                    "transit_energy_wh": round(c.transit_energy_wh, 2),
                    "hover_endurance_s": round(c.hover_endurance_s, 1),
                }
                for c in self.cd
            ],
            "fence": {"vertices": len(self.fence.inclusion), "max_alt_m": self.fence.max_alt_m},
            "warnings": self.warnings(),
            "rally": [list(r) for r in self.rally],
            "timings_ms": {k: round(v, 2) for k, v in self.timings_ms.items()},
        }
