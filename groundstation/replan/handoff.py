"""Carry out the battery watch's decisions: launch the spare, move the work, send the old one home.

:class:`~groundstation.replan.battery.BatteryWatch` decides; :class:`HandoffExecutor` acts:

* :class:`~groundstation.replan.battery.SpareHandoff` of an **SD**: the spare is started
  (``launch``) and given a mission from the base over the old drone's unflown waypoints
  (takeoff, waypoints, RTL); the old SD keeps surveying until the spare is due there
  (``arrives_at_s``), then flies home, so the perimeter is never left unwatched.
* of a **CD**: the spare is started and flown to the old CD's hover point, and the old
  CD's open requests move to it by the failover's ownership move
  (:func:`companion.fleet.recovery.recover_lost_cd`, one batch under a fencing epoch
  above theirs); the old CD then flies home.
* :class:`~groundstation.replan.battery.RepartitionAnnounced` (no spare): recorded now,
  with the time it will happen; at that time the old drone is sent home and its work is
  handed to ``repartition`` (the loss responder's re-partition among the survivors).

Every step is an event in :attr:`HandoffExecutor.events` (and ``events_path`` as JSON lines),
so the operator sees a handoff announced before it happens.
"""

from __future__ import annotations

import asyncio
import json
import threading
from collections.abc import Callable, Coroutine, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.fleet.recovery import OPEN_STATUSES, recover_lost_cd
from companion.store.base import RequestStore
from groundstation.replan.battery import RepartitionAnnounced, Role, SpareHandoff
from groundstation.replan.vehicles import MissionSink
from groundstation.replan.waypoints import unflown
from missions.clock import Clock
from missions.items import MissionItem
from missions.plan_items import cd_mission_items, sd_mission_items

LatLon = tuple[float, float]
Decision = SpareHandoff | RepartitionAnnounced


def home_items(*, base_latlon: LatLon, alt_m: float, speed_mps: float) -> list[MissionItem]:
    """An airborne drone's way home: home, speed, RTL (no waypoints)."""
    return sd_mission_items(
        home_latlon=base_latlon, route_latlon=[], alt_m=alt_m, speed_mps=speed_mps, takeoff=False
    )


@dataclass
class HandoffExecutor:
    """See the module docstring.

    Parameters
    ----------
    base_latlon : where spares take off and old drones land.
    sink : uploads and starts a mission on a drone (a spare's takeoff mission, a way home).
    clock : fleet clock (decisions' times are on it).
    launch : starts a spare's drone process / vehicle and returns once it takes missions.
    store : the request store (CD handoffs move requests in it).
    hover : CD -> hover point (kept up to date: the spare takes the old one's).
    repartition : ``repartition(drone_id, role)`` after an announced re-partition's time.
    on_moved : ``on_moved(old, spare, waypoints)`` after an SD handoff (the loss responder's
        missions follow it).
    home : ``home(drone_id)`` sends a drone home (RTL) over a direct link; without it the way
        home goes through ``sink`` (home, speed, RTL: an SD companion flies that as RTL now).
    spare_cd_flies_itself : a spare CD's companion flies to the hover point its drone file
        names once ``launch`` started it (the emulation); else ``sink`` uploads the hover mission.
    """

    base_latlon: LatLon
    sink: MissionSink
    clock: Clock
    launch: Callable[[str, Role], None] = lambda drone_id, role: None
    store: RequestStore | None = None
    hover: dict[str, LatLon] = field(default_factory=dict)
    repartition: Callable[[str, Role], None] | None = None
    on_moved: Callable[[str, str, Sequence[LatLon]], None] | None = None
    home: Callable[[str], None] | None = None
    spare_cd_flies_itself: bool = False
    sd_alt_m: float = 40.0
    cd_alt_m: float = 60.0
    sd_speed_mps: float = 5.0
    cd_speed_mps: float = 10.0
    events_path: Path | None = None
    run: Callable[[Coroutine[Any, Any, Any]], Any] = asyncio.run
    events: list[dict[str, Any]] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        self._homeward: list[tuple[float, str, Role]] = []  # (fleet s, drone, role) to send home
        self._announced: list[RepartitionAnnounced] = []

    # ------------------------------------------------------------------ decisions in
    def handle(self, decisions: Sequence[Decision]) -> None:
        """Act on :meth:`BatteryWatch.decide`'s output (each step reported as an event)."""
        for d in decisions:
            try:
                if isinstance(d, SpareHandoff):
                    self._handoff(d)
                else:
                    self._event(
                        "repartition_announced", d.old, role=d.role.value, at_s=d.happens_at_s
                    )
                    with self._lock:
                        self._announced.append(d)
            except Exception as exc:  # one failed handoff must not stop the watch
                self.errors.append(f"{d.old}: {type(exc).__name__}: {exc}")
                self._event("handoff_failed", d.old, error=f"{type(exc).__name__}: {exc}")

    def due(self, *, now_s: float) -> None:
        """Send home the drones whose spare is there; carry out announced re-partitions due."""
        with self._lock:
            home = [h for h in self._homeward if h[0] <= now_s]
            self._homeward = [h for h in self._homeward if h[0] > now_s]
            rep = [a for a in self._announced if a.happens_at_s <= now_s]
            self._announced = [a for a in self._announced if a.happens_at_s > now_s]
        for _, drone, role in home:
            self._send_home(drone, role)
        for a in rep:
            self._send_home(a.old, a.role)
            if self.repartition is not None:
                self.repartition(a.old, a.role)
            self._event("repartitioned", a.old, role=a.role.value)

    def pending(self) -> int:
        with self._lock:
            return len(self._homeward) + len(self._announced)

    # ------------------------------------------------------------------ the moves
    def _handoff(self, d: SpareHandoff) -> None:
        self._event("handoff", d.old, spare=d.spare, role=d.role.value, arrives_at_s=d.arrives_at_s)
        self.launch(d.spare, d.role)
        if d.role is Role.SD:
            items = sd_mission_items(
                home_latlon=self.base_latlon,
                route_latlon=list(d.waypoints),
                alt_m=self.sd_alt_m,
                speed_mps=self.sd_speed_mps,
            )
            self.run(self.sink.upload_and_start(d.spare, items))
            if self.on_moved is not None:
                self.on_moved(d.old, d.spare, d.waypoints)
            self._event("spare_flying", d.spare, replaces=d.old, waypoints=len(d.waypoints))
        else:
            self._cd_handoff(d)
        if d.send_home:  # a failsafe's autopilot is flying it home (or down) already
            with self._lock:
                self._homeward.append((d.arrives_at_s, d.old, d.role))

    def _cd_handoff(self, d: SpareHandoff) -> None:
        point = self.hover.get(d.old)
        if point is None:
            raise KeyError(f"CD {d.old!r} has no known hover point")
        if not self.spare_cd_flies_itself:
            items = cd_mission_items(
                home_latlon=self.base_latlon,
                hover_latlon=point,
                alt_m=self.cd_alt_m,
                speed_mps=self.cd_speed_mps,
            )
            self.run(self.sink.upload_and_start(d.spare, items))
        moved = lost = 0
        move_ms = 0.0
        if self.store is not None:
            open_rows = self.store.owned(c_id_p=d.old, statuses=list(OPEN_STATUSES))
            if open_rows:
                # Above every epoch of what moves: a stale write of the old owner is refused.
                epoch = max(r.epoch for r in open_rows) + 1
                res = recover_lost_cd(
                    store=self.store,
                    lost_cd=d.old,
                    survivors_loads_m={d.spare: 0.0},
                    epoch=epoch,
                    clock=self.clock,
                )
                moved, lost, move_ms = res.reassigned, res.lost, res.rebalance_ms
        self.hover[d.spare] = self.hover.pop(d.old)
        self._event(
            "spare_on_station",
            d.spare,
            replaces=d.old,
            requests_moved=moved,
            lost=lost,
            move_ms=round(move_ms, 1),
        )

    def _send_home(self, drone: str, role: Role) -> None:
        alt = self.sd_alt_m if role is Role.SD else self.cd_alt_m
        speed = self.sd_speed_mps if role is Role.SD else self.cd_speed_mps
        try:
            if self.home is not None:
                self.home(drone)
            else:
                items = home_items(base_latlon=self.base_latlon, alt_m=alt, speed_mps=speed)
                self.run(self.sink.upload_and_start(drone, items))
            self._event("home", drone, role=role.value)
        except Exception as exc:
            self.errors.append(f"{drone} home: {type(exc).__name__}: {exc}")
            self._event("home_failed", drone, error=f"{type(exc).__name__}: {exc}")

    def _event(self, kind: str, drone: str, **fields: Any) -> None:
        ev = {"t_s": round(self.clock.monotonic(), 3), "event": kind, "drone": drone, **fields}
        with self._lock:
            self.events.append(ev)
            if self.events_path is not None:
                with self.events_path.open("a") as f:
                    f.write(json.dumps(ev) + "\n")


def unflown_by_drone(
    missions: Mapping[str, Sequence[MissionItem]], seqs: Mapping[str, int | None]
) -> dict[str, list[LatLon]]:
    """Each SD's waypoints not yet flown, from its mission and current mission item."""
    return {sd: unflown(items, seqs.get(sd)) for sd, items in missions.items()}
