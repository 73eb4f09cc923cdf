"""What a mission file holds (:class:`MissionFile`), its error, and the frame numbers files use."""

from __future__ import annotations

from dataclasses import dataclass, field

from missions.errors import InputError
from missions.fence import Fence, validate_fence
from missions.items import (
    MissionItem,
    MissionType,
)

MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_ARDUPILOTMEGA = 3


class MissionFileError(InputError):
    """A mission file cannot be read or written; the message names the file and the place."""


@dataclass
class MissionFile:
    """What a mission file holds. ``items[0]`` is home."""

    items: list[MissionItem]
    fence: Fence | None = None
    rally: list[tuple[float, float, float]] = field(default_factory=list)
    cruise_speed_mps: float = 5.0
    hover_speed_mps: float = 5.0
    vehicle_type: int = MAV_TYPE_QUADROTOR
    firmware_type: int = MAV_AUTOPILOT_ARDUPILOTMEGA

    @property
    def home_latlon(self) -> tuple[float, float]:
        return self.items[0].lat_deg, self.items[0].lon_deg

    def validate(self) -> None:
        """Raise :class:`MissionFileError` (or ``FenceError``) unless this is safe to write."""
        if not self.items:
            raise MissionFileError("a mission needs at least the home item (seq 0)")
        for i, it in enumerate(self.items):
            if it.seq != i:
                raise MissionFileError(
                    f"item {i} has seq {it.seq}; items must be numbered 0, 1, 2, ..."
                )
            if it.mission_type != MissionType.MISSION:
                raise MissionFileError(
                    f"item {i} is of mission type {it.mission_type.name}, not MISSION"
                )
        if self.fence is not None:
            validate_fence(
                self.fence,
                home_latlon=self.home_latlon,
                rally_latlon=[(r[0], r[1]) for r in self.rally],
            )
