"""A CD whose autopilot takes over (failsafe RTL/LAND) leaves the fleet at once.

Without this the CD's requests wait for the heartbeat timeout: its companion still answers
beats while the vehicle flies home. :func:`leave_fleet` instead

1. refuses new SD requests (they go to the next CD, as from an evicted one);
2. as the heartbeat client (holding its lease), moves its own open requests to the other
   CDs of the view by the failover's ownership move (:func:`~companion.fleet.recovery.recover_lost_cd`:
   bin packing on the load list, one batch under a fresh fencing epoch, ``Reassign`` to
   each new owner); as a server, the client does that same move on its next beat;
3. leaves the heartbeat view (:meth:`CoordinatorNode.leave`): it stops beating, and answers
   every beat with ``leaving``, which the client counts as lost now, not after the window;
4. tells the base station itself first (``ReportLostDrone``, cause ``AUTOPILOT_FAILSAFE``),
   so the hover points are re-planned without waiting for the move or the client's report.

A client that leaves leaves no client behind: the servers elect one after ``timeout_s`` as
for any lost client, and it finds nothing left to move.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import grpc

from companion.fleet.election import Role
from companion.fleet.heartbeat import FleetError
from companion.fleet.recovery import Reassignment, recover_lost_cd
from missions.clock import Clock
from missions.proto import aeroresq_pb2 as pb

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FleetLeave:
    """What :func:`leave_fleet` did."""

    cd_id: str
    reason: str
    was_client: bool
    t_s: float  # fleet clock (monotonic), when it left
    moved: Reassignment | None  # the move it made itself (as the client); None: the client's
    reported: bool  # the base station took the report
    error: str | None = None

    def summary(self) -> dict[str, Any]:
        return {
            "cd_id": self.cd_id,
            "reason": self.reason,
            "was_client": self.was_client,
            "t_s": round(self.t_s, 3),
            "moved_by_itself": None if self.moved is None else self.moved.reassigned,
            "moved_to": {}
            if self.moved is None
            else {cd: len(ids) for cd, ids in sorted(self.moved.moved.items())},
            "rebalance_ms": None if self.moved is None else round(self.moved.rebalance_ms, 1),
            "reported": self.reported,
            "error": self.error,
        }


def leave_fleet(
    member: Any,
    *,
    reason: str,
    clock: Clock,
    base_station: Any = None,
    refuse: Any = None,
) -> FleetLeave:
    """Take ``member`` (a :class:`companion.fleet.runtime.FleetMember`) out of the fleet.

    Parameters
    ----------
    member : the CD's fleet layer.
    reason : why (``AutopilotTakeover.describe()``); in the beats and the loss report.
    clock : the fleet clock.
    base_station : a ``BaseStationStub`` to report to, or None.
    refuse : ``refuse(reason)`` makes the CD refuse SD requests from now on.
    """
    node = member.node
    if refuse is not None:
        refuse(reason)
    t_s = clock.monotonic()
    moved: Reassignment | None = None
    error = None
    with node._lock:  # no beat between the move and the leave
        was_client = node.role is Role.CLIENT and node.has_lease()
        survivors = {m: node.loads_m.get(m, 0.0) for m in node.members if m != node.cd_id}
        epoch = node.next_epoch() if was_client else 0
        node.leave(reason)
    reported = False
    if base_station is not None:
        try:
            base_station.ReportLostDrone(
                pb.LostDrone(
                    drone_id=node.cd_id,
                    role="cd",
                    reported_by=node.cd_id,
                    last_seen_wall_s=clock.wall(),
                    reason=reason,
                    cause=pb.LOSS_CAUSE_AUTOPILOT_FAILSAFE,
                ),
                timeout=5.0,
            )
            reported = True
        except grpc.RpcError as exc:
            log.warning("%s: base station did not take the leave report: %s", node.cd_id, exc)
    if was_client and survivors:
        try:
            with member.recovery._lock:
                moved = recover_lost_cd(
                    store=member.recovery.store,
                    lost_cd=node.cd_id,
                    survivors_loads_m=survivors,
                    epoch=epoch,
                    clock=clock,
                    detected_at_s=t_s,
                    method=member.recovery.method,
                    notify=member.recovery.notify,
                )
        except FleetError as exc:  # superseded: a newer client moved them already
            error = str(exc)
    log.warning(
        "%s left the fleet (%s)%s",
        node.cd_id,
        reason,
        f"; moved {moved.reassigned} requests itself" if moved is not None else "",
    )
    return FleetLeave(
        cd_id=node.cd_id,
        reason=reason,
        was_client=was_client,
        t_s=t_s,
        moved=moved,
        reported=reported,
        error=error,
    )
