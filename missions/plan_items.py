"""Mission-item builders for service and coordinator drones (``MISSION_ITEM_INT`` semantics).

Every list starts with the **home** item at ``seq 0``, as ArduPilot numbers
missions (the autopilot replaces it with its own home) and as QGC writes
files. Then:

* SD: ``NAV_TAKEOFF`` to the survey altitude, ``DO_CHANGE_SPEED`` (ground
  speed), one ``NAV_WAYPOINT`` per survey waypoint, ``NAV_RETURN_TO_LAUNCH``.
* CD: ``NAV_TAKEOFF`` to the hover altitude, ``DO_CHANGE_SPEED``, then
  ``NAV_LOITER_UNLIM`` at the hover point (Copter flies there, then holds).

Positions use the ``_INT`` frames (``GLOBAL_INT`` for home,
``GLOBAL_RELATIVE_ALT_INT`` for flight items); commands without a position
use ``MAV_FRAME_MISSION``.

>>> items = sd_mission_items(home_latlon=(34.0, -118.5), route_latlon=[(34.001, -118.5)], alt_m=40.0,
...                          speed_mps=5.0)
>>> [it.command for it in items]
[16, 22, 178, 16, 20]
>>> [it.seq for it in items]
[0, 1, 2, 3, 4]
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from missions.errors import InputError
from missions.fence import Fence
from missions.items import (
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
    MAV_CMD_NAV_LOITER_UNLIM,
    MAV_CMD_NAV_RALLY_POINT,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL_INT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MAV_FRAME_MISSION,
    MissionItem,
    MissionType,
    deg_to_e7,
)

SPEED_TYPE_GROUND = 1.0  # DO_CHANGE_SPEED param1: 0 airspeed, 1 ground speed
# A coordinator drone's cruise to its hover point: the CD's own mission and the one the base
# station preloads on a real CD's autopilot must be equal, so both take it from here.
CD_SPEED_MPS = 10.0


def home_item(*, lat_deg: float, lon_deg: float, alt_m: float = 0.0) -> MissionItem:
    """Item 0: home, absolute altitude, marked current (QGC WPL convention)."""
    return MissionItem(
        seq=0,
        command=MAV_CMD_NAV_WAYPOINT,
        frame=MAV_FRAME_GLOBAL_INT,
        current=1,
        x=deg_to_e7(lat_deg),
        y=deg_to_e7(lon_deg),
        z=alt_m,
    )


def _check_alt(alt_m: float, what: str) -> None:
    if not alt_m > 0:
        raise InputError(f"{what} must be > 0 m above home, got {alt_m}")


def takeoff_item(*, seq: int, lat_deg: float, lon_deg: float, alt_m: float) -> MissionItem:
    _check_alt(alt_m, "takeoff altitude")
    return MissionItem(
        seq=seq,
        command=MAV_CMD_NAV_TAKEOFF,
        frame=MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        x=deg_to_e7(lat_deg),
        y=deg_to_e7(lon_deg),
        z=alt_m,
    )


def speed_item(*, seq: int, speed_mps: float) -> MissionItem:
    if not speed_mps > 0:
        raise InputError(f"speed must be > 0 m/s, got {speed_mps}")
    return MissionItem(
        seq=seq,
        command=MAV_CMD_DO_CHANGE_SPEED,
        frame=MAV_FRAME_MISSION,
        param1=SPEED_TYPE_GROUND,
        param2=float(speed_mps),
        param3=-1.0,
    )


def rtl_item(*, seq: int) -> MissionItem:
    return MissionItem(seq=seq, command=MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=MAV_FRAME_MISSION)


def loiter_unlimited_item(
    *, seq: int, lat_deg: float, lon_deg: float, alt_m: float, radius_m: float = 0.0
) -> MissionItem:
    _check_alt(alt_m, "hover altitude")
    return MissionItem(
        seq=seq,
        command=MAV_CMD_NAV_LOITER_UNLIM,
        frame=MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        param3=radius_m,
        x=deg_to_e7(lat_deg),
        y=deg_to_e7(lon_deg),
        z=alt_m,
    )


def _opening(
    home_latlon: tuple[float, float],
    home_alt_m: float,
    *,
    takeoff: bool,
    alt_m: float,
    speed_mps: float,
) -> list[MissionItem]:
    """How every mission of ours starts: home, takeoff from it (unless airborne), speed."""
    items = [home_item(lat_deg=home_latlon[0], lon_deg=home_latlon[1], alt_m=home_alt_m)]
    if takeoff:
        items.append(
            takeoff_item(
                seq=len(items), lat_deg=home_latlon[0], lon_deg=home_latlon[1], alt_m=alt_m
            )
        )
    items.append(speed_item(seq=len(items), speed_mps=speed_mps))
    return items


def sd_mission_items(
    *,
    home_latlon: tuple[float, float],
    route_latlon: Sequence[tuple[float, float]],
    alt_m: float,
    speed_mps: float,
    takeoff: bool = True,
    home_alt_m: float = 0.0,
) -> list[MissionItem]:
    """A service drone's survey: home, takeoff, speed, waypoints, RTL.

    ``takeoff=False`` builds a mission for a drone already in the air (a
    re-partition after a loss): home, speed, waypoints, RTL.
    """
    _check_alt(alt_m, "survey altitude")
    items = _opening(home_latlon, home_alt_m, takeoff=takeoff, alt_m=alt_m, speed_mps=speed_mps)
    if len(route_latlon):
        # vectorised degE7 rounding: numpy and round() both round half to even, as deg_to_e7 does
        e7 = (
            np.round(np.asarray(route_latlon, dtype=np.float64).reshape(-1, 2) * 1e7)
            .astype(np.int64)
            .tolist()
        )
        base = len(items)
        z = float(alt_m)
        items.extend(
            MissionItem(
                seq=base + i,
                command=MAV_CMD_NAV_WAYPOINT,
                frame=MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                x=x,
                y=y,
                z=z,
            )
            for i, (x, y) in enumerate(e7)
        )
    items.append(rtl_item(seq=len(items)))
    return items


def cd_mission_items(
    *,
    home_latlon: tuple[float, float],
    hover_latlon: tuple[float, float],
    alt_m: float,
    speed_mps: float,
    takeoff: bool = True,
    home_alt_m: float = 0.0,
) -> list[MissionItem]:
    """A coordinator drone's mission: home, takeoff, speed, loiter unlimited at the hover point."""
    items = _opening(home_latlon, home_alt_m, takeoff=takeoff, alt_m=alt_m, speed_mps=speed_mps)
    items.append(
        loiter_unlimited_item(
            seq=len(items), lat_deg=hover_latlon[0], lon_deg=hover_latlon[1], alt_m=alt_m
        )
    )
    return items


def fence_items(fence: Fence) -> list[MissionItem]:
    """The inclusion polygon as ``FENCE``-type items (param1 = vertex count, ArduPilot/PX4)."""
    n = len(fence.inclusion)
    return [
        MissionItem(
            seq=i,
            command=MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            frame=MAV_FRAME_GLOBAL_INT,
            param1=float(n),
            x=deg_to_e7(lat),
            y=deg_to_e7(lon),
            mission_type=MissionType.FENCE,
        )
        for i, (lat, lon) in enumerate(fence.inclusion)
    ]


def rally_items(points: Sequence[tuple[float, float, float]]) -> list[MissionItem]:
    """Rally points ``(lat, lon, alt_m)`` as ``RALLY``-type items."""
    return [
        MissionItem(
            seq=i,
            command=MAV_CMD_NAV_RALLY_POINT,
            frame=MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            x=deg_to_e7(lat),
            y=deg_to_e7(lon),
            z=alt,
            mission_type=MissionType.RALLY,
        )
        for i, (lat, lon, alt) in enumerate(points)
    ]


def waypoints_of(items: Sequence[MissionItem]) -> list[tuple[float, float]]:
    """The ``(lat, lon)`` of every ``NAV_WAYPOINT`` after home: the survey route of an SD mission."""
    return [
        (it.lat_deg, it.lon_deg)
        for it in items
        if it.command == MAV_CMD_NAV_WAYPOINT and it.seq > 0
    ]


__all__ = [
    "cd_mission_items",
    "fence_items",
    "home_item",
    "loiter_unlimited_item",
    "rally_items",
    "rtl_item",
    "sd_mission_items",
    "speed_item",
    "takeoff_item",
    "waypoints_of",
]
