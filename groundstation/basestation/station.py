"""The base station's side of a mission: hand each service drone its plan.

Missions come from :func:`groundstation.planning.plan_fleet`. They travel to
each SD's companion over gRPC (``ServiceDrone.AssignMission``, as in §6.1),
and the companion uploads them to its own autopilot over MAVLink (an autopilot
port serves one client at a time, so the companion owns the link). Where the
base station has the autopilot link itself, ``groundstation.upload`` uploads
directly.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence

import grpc

from missions.errors import AeroResQError
from missions.items import MissionItem
from missions.proto import aeroresq_pb2 as pb
from missions.proto import aeroresq_pb2_grpc as pbg
from missions.proto.convert import item_to_pb
from missions.proto.rpc import FleetTLS, make_channel


class AssignmentError(AeroResQError):
    """A service drone refused or did not take its mission."""


def assign_missions(
    missions: Mapping[str, Sequence[MissionItem]],
    targets: Mapping[str, str],
    *,
    speed_mps: float,
    version: str,
    tls: FleetTLS | None = None,
    timeout_s: float = 30.0,
    preloaded: Collection[str] = (),
) -> dict[str, str]:
    """Send every SD its mission; returns each SD's acknowledgement text.

    ``preloaded``: SDs whose autopilot the base station already gave the mission over its
    own MAVLink link (:mod:`groundstation.upload`); they check it is there and fly it.

    Raises
    ------
    AssignmentError : an SD has no address, refused its mission, or did not answer.
    """
    acks = {}
    for sd_id, items in missions.items():
        if sd_id not in targets:
            raise AssignmentError(f"no address for {sd_id}: cannot assign its mission")
        with make_channel(targets[sd_id], tls=tls) as ch:
            stub = pbg.ServiceDroneStub(ch)
            try:
                ack = stub.AssignMission(
                    pb.MissionAssignment(
                        sd_id=sd_id,
                        version=version,
                        items=[item_to_pb(it) for it in items],
                        speed_mps=speed_mps,
                        preloaded=sd_id in preloaded,
                    ),
                    timeout=timeout_s,
                )
            except grpc.RpcError as exc:
                raise AssignmentError(
                    f"{sd_id} did not take its mission: {exc.code()}: {exc.details()}"
                ) from exc
        if not ack.ok:
            raise AssignmentError(f"{sd_id} refused its mission: {ack.detail}")
        acks[sd_id] = ack.detail
    return acks
