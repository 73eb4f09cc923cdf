"""Flight planning at the base station: partition, placement, feasibility, replanning.

The public entry points:

* :func:`plan_fleet` -> :class:`FleetPlan` (per-drone mission items, fence,
  rally point, distances, flight time, energy, waypoint indices);
* :mod:`groundstation.planning.replan`: ``repartition_after_sd_loss``,
  ``replace_hover_points``, ``reassign_hover_points`` for the fleet runtime;
* :class:`InsufficientFleet` (from :mod:`missions.partition`), raised with the
  minimum service-drone count that would work.
"""

from __future__ import annotations

from groundstation.planning.fleet_plan import CoordinatorDronePlan, FleetPlan, ServiceDronePlan
from groundstation.planning.partitioning import minimum_feasible_sd
from groundstation.planning.planner import FLEETS, fleet_counts, plan_fleet
from groundstation.planning.siting import default_base_station, hover_points
from missions.partition import InsufficientFleet

__all__ = [
    "FLEETS",
    "CoordinatorDronePlan",
    "FleetPlan",
    "InsufficientFleet",
    "ServiceDronePlan",
    "default_base_station",
    "fleet_counts",
    "hover_points",
    "minimum_feasible_sd",
    "plan_fleet",
]
