"""Shared by the failsafe tests: the base station's mission sink and mover, recording only
(the survivors there have no vehicle)."""

from __future__ import annotations

from collections.abc import Sequence

from missions.items import MissionItem


class Recorder:
    """A ``MissionSink`` and ``Mover`` that keeps what it was told to fly."""

    def __init__(self) -> None:
        self.missions: dict[str, list[MissionItem]] = {}
        self.moves: dict[str, tuple[float, float]] = {}

    async def upload_and_start(self, drone_id: str, items: Sequence[MissionItem]) -> None:
        self.missions[drone_id] = list(items)

    async def goto(self, drone_id: str, *, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        self.moves[drone_id] = (lat_deg, lon_deg)
