"""Mission items with ``MISSION_ITEM_INT`` semantics: the seam between planning and MAVLink.

Latitude and longitude are stored as degE7 integers exactly as they travel,
so a file round-trip and an upload/download round-trip are lossless.

>>> it = MissionItem.waypoint(seq=1, lat_deg=34.0452, lon_deg=-118.5253, alt_m=40.0)
>>> it.x, it.y, it.lat_deg
(340452000, -1185253000, 34.0452)
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, replace

# MAVLink enum values we use (pymavlink's mavutil.mavlink names them the same).
MAV_FRAME_GLOBAL = 0
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_FRAME_GLOBAL_INT = 5
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
MAV_FRAME_GLOBAL_TERRAIN_ALT = 10
MAV_FRAME_GLOBAL_TERRAIN_ALT_INT = 11
# Each _INT frame and the plain frame MISSION_ITEM (and mission files) name it by.
INT_TO_PLAIN_FRAME = {
    MAV_FRAME_GLOBAL_INT: MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: MAV_FRAME_GLOBAL_TERRAIN_ALT,
}
# Frames whose x, y are latitude and longitude (1e-7 degree integers in a MissionItem).
GLOBAL_FRAMES = frozenset(INT_TO_PLAIN_FRAME) | frozenset(INT_TO_PLAIN_FRAME.values())

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_LOITER_UNLIM = 17
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_NAV_FENCE_RETURN_POINT = 5000
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION = 5001
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION = 5002
MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION = 5003
MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION = 5004
MAV_CMD_NAV_RALLY_POINT = 5100


class MissionType(enum.IntEnum):
    """MAV_MISSION_TYPE: one protocol engine serves all three."""

    MISSION = 0
    FENCE = 1
    RALLY = 2


def deg_to_e7(deg: float) -> int:
    return round(deg * 1e7)


@dataclass(frozen=True)
class MissionItem:
    """One item as ``MISSION_ITEM_INT`` carries it."""

    seq: int
    command: int
    frame: int = MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0  # latitude degE7 (or a plain integer for non-global frames)
    y: int = 0  # longitude degE7
    z: float = 0.0  # altitude m in ``frame``
    mission_type: MissionType = MissionType.MISSION

    @property
    def lat_deg(self) -> float:
        return self.x / 1e7

    @property
    def lon_deg(self) -> float:
        return self.y / 1e7

    @property
    def alt_m(self) -> float:
        return self.z

    def with_seq(self, seq: int) -> MissionItem:
        return replace(self, seq=seq)

    @classmethod
    def waypoint(
        cls,
        *,
        seq: int,
        lat_deg: float,
        lon_deg: float,
        alt_m: float,
        hold_s: float = 0.0,
        frame: int = MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    ) -> MissionItem:
        return cls(
            seq=seq,
            command=MAV_CMD_NAV_WAYPOINT,
            frame=frame,
            param1=hold_s,
            x=deg_to_e7(lat_deg),
            y=deg_to_e7(lon_deg),
            z=alt_m,
        )
