"""A mission's survey waypoints, and which of them are flown: the autopilot's current item decides.

The rule itself is :mod:`missions.progress`; these read it off a mission's items.
"""

from __future__ import annotations

from collections.abc import Sequence

from missions import progress
from missions.items import MAV_CMD_NAV_WAYPOINT, MissionItem

LatLon = tuple[float, float]


def survey_waypoints(items: Sequence[MissionItem]) -> tuple[list[LatLon], list[int]]:
    """The survey waypoints of a mission (home excluded) and their mission seqs."""
    pts, seqs = [], []
    for i, it in enumerate(items):
        if i > 0 and it.command == MAV_CMD_NAV_WAYPOINT:
            pts.append((it.lat_deg, it.lon_deg))
            seqs.append(i)
    return pts, seqs


def unflown(items: Sequence[MissionItem], mission_seq: int | None) -> list[LatLon]:
    """Waypoints not yet reached: from the current mission item on (all when unknown)."""
    pts, seqs = survey_waypoints(items)
    return progress.unflown(pts, flown=progress.flown_before(seqs, mission_seq=mission_seq))


def flown_waypoints(items: Sequence[MissionItem], mission_seq: int | None) -> list[LatLon]:
    """The survey waypoints of a mission already flown (before the current item)."""
    pts, seqs = survey_waypoints(items)
    return pts[: progress.flown_before(seqs, mission_seq=mission_seq)]
