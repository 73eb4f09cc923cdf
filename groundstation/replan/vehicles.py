"""The seams between replanning and the vehicles, and their MAVLink implementation."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol, runtime_checkable

import grpc

from missions.items import MissionItem, MissionType
from missions.mavlink import GCS_CONFIG, RetryPolicy, Vehicle
from missions.mavlink.envelope import Envelope, check_items
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.convert import item_to_pb
from missions.proto.rpc import FleetTLS, make_channel

# A base station holding links to a whole fleet: 1 Hz telemetry per drone is plenty, and a
# loaded host must not declare links lost after a short stall.
FLEET_LINK_CONFIG = replace(GCS_CONFIG, stream_rate_hz=1.0, link_timeout_s=15.0, tick_s=0.05)
# Re-partition uploads: on a busy host every round trip waits for two processes to be scheduled,
# so items go 16 ahead of the vehicle's requests (~n/16 round trips instead of n; LARGE: 168
# items per survivor). Pass as ``Vehicle.connect(..., retry=FLEET_RETRY)``.
FLEET_RETRY = RetryPolicy(ahead=16)


async def all_drones(calls: Mapping[str, Awaitable[None]]) -> tuple[list[str], dict[str, str]]:
    """Run one call per drone at once; (drones that succeeded, drone -> error of the others)."""
    names = sorted(calls)
    results = await asyncio.gather(*(calls[n] for n in names), return_exceptions=True)
    done, failed = [], {}
    for n, r in zip(names, results, strict=True):
        if isinstance(r, BaseException):
            failed[n] = f"{type(r).__name__}: {r}"
        else:
            done.append(n)
    return done, failed


@runtime_checkable
class MissionSink(Protocol):
    """Uploads a mission to one drone and starts it."""

    async def upload_and_start(self, drone_id: str, items: Sequence[MissionItem]) -> None: ...


@runtime_checkable
class Mover(Protocol):
    """Sends one drone to a point (GUIDED reposition)."""

    async def goto(
        self, drone_id: str, *, lat_deg: float, lon_deg: float, alt_m: float
    ) -> None: ...


@dataclass
class VehicleFleet:
    """Both seams over open :class:`missions.mavlink.Vehicle` links, one per drone id."""

    vehicles: Mapping[str, Vehicle]
    verify: bool = False

    def _vehicle(self, drone_id: str) -> Vehicle:
        try:
            return self.vehicles[drone_id]
        except KeyError:
            raise KeyError(
                f"no MAVLink link to {drone_id!r}; have {sorted(self.vehicles)}"
            ) from None

    async def upload_and_start(self, drone_id: str, items: Sequence[MissionItem]) -> None:
        v = self._vehicle(drone_id)
        await v.upload_mission(items, verify=self.verify)
        await v.start_mission()

    async def goto(self, drone_id: str, *, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        await self._vehicle(drone_id).goto(lat_deg=lat_deg, lon_deg=lon_deg, alt_m=alt_m)


class GrpcMissionSink:
    """Missions through each SD's companion (``ServiceDrone.AssignMission``), which uploads and
    starts them over its own MAVLink link — for when the base station has no direct link."""

    def __init__(
        self,
        targets: Mapping[str, str],
        *,
        tls: FleetTLS | None = None,
        speed_mps: float = 5.0,
        timeout_s: float = 10.0,
        envelope: Envelope | None = None,
    ) -> None:
        self.targets = dict(targets)
        self.tls = tls
        self.speed_mps = speed_mps
        self.timeout_s = timeout_s
        self.envelope = envelope
        self._channels: dict[str, grpc.Channel] = {}

    def retarget(self, targets: Mapping[str, str]) -> None:
        """New addresses (a registry's); channels to an SD that moved are reopened."""
        for sd, addr in targets.items():
            if self.targets.get(sd) != addr and sd in self._channels:
                self._channels.pop(sd).close()
        self.targets.update(targets)

    def _stub(self, drone_id: str) -> Any:
        if drone_id not in self.targets:
            raise KeyError(f"no gRPC address for {drone_id!r}; have {sorted(self.targets)}")
        ch = self._channels.get(drone_id)
        if ch is None:
            ch = self._channels[drone_id] = make_channel(self.targets[drone_id], tls=self.tls)
        return pbg.ServiceDroneStub(ch)

    def _assign(self, drone_id: str, items: Sequence[MissionItem]) -> None:
        # The safe envelope here too: a bad mission is refused before it leaves the base station
        # (the SD's link checks again before its autopilot gets it).
        check_items(
            items, mission_type=MissionType.MISSION, envelope=self.envelope, first_is_home=True
        )
        msg = pb.MissionAssignment(
            sd_id=drone_id,
            version=f"replan-{len(items)}",
            speed_mps=self.speed_mps,
            items=[item_to_pb(it.with_seq(i)) for i, it in enumerate(items)],
        )
        ack = self._stub(drone_id).AssignMission(msg, timeout=self.timeout_s)
        if not ack.ok:
            raise RuntimeError(f"{drone_id} refused its mission: {ack.detail}")

    async def upload_and_start(self, drone_id: str, items: Sequence[MissionItem]) -> None:
        await asyncio.to_thread(self._assign, drone_id, list(items))

    def close(self) -> None:
        for ch in self._channels.values():
            ch.close()
        self._channels.clear()
