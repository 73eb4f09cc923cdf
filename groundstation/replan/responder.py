"""The base station's loss handler: a lost-drone report in, a replan flown out.

Plug :class:`LossResponder` into the BaseStation service::

    responder = LossResponder(missions=..., hover=..., perimeter=..., base_latlon=...,
                              sd_state=lambda: {...}, sink=VehicleFleet(...), mover=VehicleFleet(...),
                              clock=clock)
    BaseStationService(on_lost_drone=responder)

Reports are handled one at a time on the responder's own thread (the RPC returns at
once); a drone reported twice (by two CDs) is replanned for once. After an SD
replan the responder keeps the new missions, so a second loss re-partitions what is
left of *those*.
"""

from __future__ import annotations

import asyncio
import logging
import queue
import threading
from collections.abc import Callable, Collection, Coroutine, Mapping
from dataclasses import dataclass, field
from typing import Any

from groundstation.replan.cd_loss import HoverReplan, replan_after_cd_loss
from groundstation.replan.errors import ReplanError, ReplanUploadError
from groundstation.replan.perimeter_follow import PerimeterReplan, replan_for_perimeter
from groundstation.replan.sd_loss import SdReplan, replan_after_sd_loss
from groundstation.replan.vehicles import MissionSink, Mover
from groundstation.replan.waypoints import flown_waypoints, survey_waypoints, unflown
from missions.clock import Clock
from missions.items import MissionItem
from missions.partition import InsufficientFleet
from missions.perimeter import Perimeter
from missions.proto import aeroresq_pb2 as pb

log = logging.getLogger(__name__)

LatLon = tuple[float, float]
__all__ = ["LossResponder", "survey_waypoints", "unflown"]

SdState = Mapping[str, tuple[LatLon | None, int | None]]  # sd -> (position, current mission seq)

# ``LostDrone.cause`` -> the loss's reason in the responder's record and the report.
CAUSES: dict[int, str] = {
    pb.LOSS_CAUSE_UNSPECIFIED: "lost",
    pb.LOSS_CAUSE_MISSED_HEARTBEATS: "missed heartbeats",
    pb.LOSS_CAUSE_AUTOPILOT_FAILSAFE: "autopilot failsafe",
}
AUTOPILOT_FAILSAFE = CAUSES[pb.LOSS_CAUSE_AUTOPILOT_FAILSAFE]


@dataclass
class LossResponder:
    """Turns ``LostDrone`` reports into replans (see the module docstring)."""

    missions: dict[str, list[MissionItem]]
    hover: dict[str, LatLon]
    perimeter: Perimeter
    base_latlon: LatLon
    sd_state: Callable[[], SdState]
    sink: MissionSink
    mover: Mover
    clock: Clock
    sd_alt_m: float = 40.0
    cd_alt_m: float = 60.0
    seed: int = 0
    run: Callable[[Coroutine[Any, Any, Any]], Any] = asyncio.run
    results: list[SdReplan | HoverReplan | PerimeterReplan] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    lost: set[str] = field(default_factory=set)
    battery_pct: Callable[[], Mapping[str, float]] | None = None  # SD -> % (energy check)
    refused: list[str] = field(default_factory=list)  # perimeter replans the energy check refused
    flown: list[LatLon] = field(default_factory=list)  # waypoints flown under replaced missions
    not_started: set[str] = field(default_factory=set)  # SDs that did not take their last plan
    # The SDs that may fly a perimeter re-plan now (gs serve: registered and answering
    # heartbeats); None: every known SD not reported lost (the emulation).
    live_sds: Callable[[], Collection[str]] | None = None
    on_result: Callable[[SdReplan | HoverReplan | PerimeterReplan], None] | None = None
    # One entry per drone: cause ("autopilot failsafe", "missed heartbeats"), reason, when it
    # was reported and when its replan was done (fleet s), and what that did.
    causes: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._q: queue.Queue[tuple[str, str, float, str, str] | None] = queue.Queue()
        self._versions: list[Perimeter] = []
        self._thread = threading.Thread(target=self._work, name="loss-responder", daemon=True)
        self._thread.start()

    def __call__(self, msg: Any) -> None:
        """``BaseStationService(on_lost_drone=...)`` hook: queue the report."""
        self.report(
            drone_id=str(msg.drone_id),
            role=str(msg.role),
            cause=CAUSES.get(int(getattr(msg, "cause", 0)), "lost"),
            reason=str(getattr(msg, "reason", "")),
        )

    def report(self, *, drone_id: str, role: str, cause: str = "lost", reason: str = "") -> None:
        """Queue one loss; ``cause`` is a :data:`CAUSES` value (an autopilot failsafe is a
        loss like any other, reported by the drone itself before any heartbeat timeout)."""
        self._q.put((drone_id, role, self.clock.monotonic(), cause, reason))

    def handed_over(self, *, drone_id: str, role: str, cause: str, reason: str, did: str) -> None:
        """A loss someone else handles (a spare took the work): record it, plan nothing, and
        leave the drone out of every later re-partition."""
        now = self.clock.monotonic()
        self.lost.add(drone_id)
        self.causes.setdefault(
            drone_id,
            {
                "role": role,
                "cause": cause,
                "reason": reason,
                "reported_s": now,
                "done_s": now,
                "did": did,
            },
        )

    def perimeter_changed(self, version: Perimeter) -> None:
        """A new perimeter version: re-plan the SDs over its unsurveyed part (queued)."""
        self._versions.append(version)
        self._q.put((str(version.version_id), "perimeter", self.clock.monotonic(), "", ""))

    def _work(self) -> None:
        while True:
            job = self._q.get()
            try:
                if job is None:
                    return
                drone, role, t, cause, reason = job
                if role == "perimeter":
                    self.follow(self._versions.pop(0))
                else:
                    self.handle(
                        drone_id=drone, role=role, detected_at_s=t, cause=cause, reason=reason
                    )
            except Exception as exc:  # keep serving later reports; say what failed
                self.errors.append(f"{type(exc).__name__}: {exc}")
                log.warning("replan for %s (%s) failed: %s", job and job[0], job and job[1], exc)
            finally:
                self._q.task_done()

    def wait_idle(self) -> None:
        self._q.join()

    def close(self) -> None:
        self._q.put(None)
        self._thread.join(timeout=10)

    def follow(self, version: Perimeter) -> PerimeterReplan | None:
        """Re-plan the live SDs over ``version`` now; None if the energy check refused it."""
        state = self.sd_state()
        up = None if self.live_sds is None else set(self.live_sds())
        live = {
            sd: items
            for sd, items in self.missions.items()
            if sd not in self.lost and (up is None or sd in up)
        }
        if not live:
            raise ReplanError(f"no live SD to fly perimeter version {version.version_id}")
        seqs = {sd: state.get(sd, (None, None))[1] for sd in live}
        positions = {
            sd: state.get(sd, (None, None))[0]
            or (unflown(items, seqs[sd]) or [self.base_latlon])[0]
            for sd, items in live.items()
        }
        try:
            res: PerimeterReplan = self.run(
                replan_for_perimeter(
                    perimeter=version,
                    missions=live,
                    positions=positions,
                    mission_seq=seqs,
                    base_latlon=self.base_latlon,
                    sink=self.sink,
                    clock=self.clock,
                    battery_pct=self.battery_pct() if self.battery_pct is not None else None,
                    already_flown=self.flown,
                    alt_m=self.sd_alt_m,
                    seed=self.seed,
                    on_short="split",
                )
            )
        except InsufficientFleet as exc:  # keep flying what can be finished; say why
            self.refused.append(f"{version.version_id}: {exc}")
            return None
        for sd, items in live.items():
            self.flown += flown_waypoints(items, seqs[sd])
        self.missions.update({sd: list(res.missions[sd]) for sd in res.uploaded})
        self.not_started -= set(res.uploaded)
        if res.left_over:  # announced: what these drones cannot fly on this battery
            n = sum(len(v) for v in res.left_over.values())
            self.refused.append(f"{version.version_id}: {n} waypoints need more drones")
        self.perimeter = version
        self._done(res)
        return res

    def _done(self, res: SdReplan | HoverReplan | PerimeterReplan) -> None:
        self.results.append(res)
        if self.on_result is not None:
            self.on_result(res)

    def handle(
        self,
        *,
        drone_id: str,
        role: str,
        detected_at_s: float | None = None,
        cause: str = "lost",
        reason: str = "",
    ) -> SdReplan | HoverReplan | None:
        """Replan for one lost drone now (``report`` queues it instead)."""
        if drone_id in self.lost:
            return None
        t_s = self.clock.monotonic() if detected_at_s is None else detected_at_s
        rec: dict[str, Any] = {"role": role, "cause": cause, "reason": reason, "reported_s": t_s}
        self.causes.setdefault(drone_id, rec)
        try:
            res = self._replan(
                drone_id=drone_id, role=role, detected_at_s=detected_at_s, cause=cause
            )
        except Exception as exc:
            rec["done_s"], rec["did"] = self.clock.monotonic(), f"{type(exc).__name__}: {exc}"
            raise
        rec["done_s"] = self.clock.monotonic()
        rec["did"] = _what_it_did(res)
        return res

    def _replan(
        self, *, drone_id: str, role: str, detected_at_s: float | None, cause: str
    ) -> SdReplan | HoverReplan | None:
        if role == "sd":
            if drone_id not in self.missions and cause == AUTOPILOT_FAILSAFE:
                return None  # sent home after a handoff, or never planned: nothing to move
            if drone_id not in self.missions:
                raise KeyError(f"lost SD {drone_id!r} has no known mission")
            self.lost.add(drone_id)
            state = self.sd_state()
            # A drone that never took its last plan reports the seq of an older mission.
            remaining = {
                sd: unflown(
                    items, None if sd in self.not_started else state.get(sd, (None, None))[1]
                )
                for sd, items in self.missions.items()
            }
            positions = {}
            for sd in self.missions:
                pos = state.get(sd, (None, None))[0]
                positions[sd] = (
                    pos
                    if pos is not None
                    else (remaining[sd][0] if remaining[sd] else self.base_latlon)
                )
            res: SdReplan | HoverReplan = self.run(
                replan_after_sd_loss(
                    lost=sorted(self.lost & set(self.missions)),
                    remaining=remaining,
                    positions=positions,
                    base_latlon=self.base_latlon,
                    sink=self.sink,
                    clock=self.clock,
                    alt_m=self.sd_alt_m,
                    detected_at_s=detected_at_s,
                    seed=self.seed,
                    raise_on_failure=False,
                )
            )
            assert isinstance(res, SdReplan)
            # The plan stands even where an upload failed: a drone that did not take its part
            # is usually dead too, and its part is re-planned when it is reported lost.
            # Survivors with nothing left to fly stay known, with an empty mission.
            self.missions = {sd: list(res.missions.get(sd, [])) for sd in res.parts}
            self.not_started = set(res.failed)
            if res.failed:
                self._done(res)
                raise ReplanUploadError(res.failed, res.uploaded)
        elif role == "cd":
            if drone_id not in self.hover:
                raise KeyError(f"lost CD {drone_id!r} has no known hover point")
            self.lost.add(drone_id)
            res = self.run(
                replan_after_cd_loss(
                    lost=[drone_id],
                    perimeter=self.perimeter,
                    positions=self.hover,
                    mover=self.mover,
                    clock=self.clock,
                    alt_m=self.cd_alt_m,
                    seed=self.seed,
                    detected_at_s=detected_at_s,
                )
            )
            assert isinstance(res, HoverReplan)
            self.hover = dict(res.after)
        else:
            raise ValueError(f"lost drone {drone_id!r} has role {role!r}; expected 'sd' or 'cd'")
        self._done(res)
        return res


def _what_it_did(res: SdReplan | HoverReplan | None) -> str:
    if res is None:
        return "nothing to re-plan"
    if isinstance(res, SdReplan):
        return (
            f"{res.n_unsurveyed} unflown waypoints re-partitioned over {len(res.parts)} SDs"
            f" ({len(res.uploaded)} uploaded, {len(res.failed)} failed)"
        )
    return f"hover points re-planned for {len(res.after)} CDs"
