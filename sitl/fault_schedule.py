"""The one fault scheduler: specs of :mod:`sitl.fault_spec` fired on an injected clock.

The SITL fleet (its vehicles' faults and their clearing), the fleet emulation (kills, cuts,
battery faults, DataNode kills) and ``aeroresq bench faults`` (the fleet logic on virtual
time) each build one :class:`FaultSchedule` with the :class:`FaultActions` they can carry
out, and call :meth:`FaultSchedule.run_due` from their loop (or :meth:`FaultSchedule.start`
a thread on the clock). A kind without an action is refused up front, naming the fault.

A fault with ``+DURATION`` heals at its end: a cut through ``restore``, a vehicle fault
through ``vehicle_clear``.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, TypedDict

from missions.clock import Clock
from sitl.fault_spec import VEHICLE_KINDS, FaultError, FaultKind, FaultSpec


@dataclass
class FaultActions:
    """How an injector carries out each kind; a kind without an action cannot be scheduled.

    ``resolve`` turns an alias (``client``, ``server``) into a drone id at fire time.
    ``vehicle_fault`` gets the spec addressed to the vehicle (:meth:`FaultSpec.for_vehicle`).
    """

    kill: Callable[[str], None] | None = None
    cut: Callable[[str], None] | None = None
    restore: Callable[[str], None] | None = None
    drain_battery: Callable[[str], None] | None = None
    stop_datanode: Callable[[int], None] | None = None
    vehicle_fault: Callable[[str, FaultSpec], None] | None = None
    vehicle_clear: Callable[[str, FaultSpec], None] | None = None
    resolve: Callable[[str], str] = field(default=lambda target: target)

    def action(self, kind: FaultKind) -> Callable[..., None] | None:
        """The fleet-level action of ``kind``, else the vehicle's (a SITL kills its vehicle)."""
        fleet: dict[FaultKind, Any] = {
            FaultKind.KILL: self.kill,
            FaultKind.CUT: self.cut,
            FaultKind.BATTERY: self.drain_battery,
            FaultKind.DATANODE: self.stop_datanode,
        }
        own: Callable[..., None] | None = fleet.get(kind)
        if own is not None:
            return own
        return self.vehicle_fault if kind in VEHICLE_KINDS else None

    def check(self, fault: FaultSpec) -> None:
        if self.action(fault.kind) is None:
            raise FaultError(f"this injector cannot inject {fault.kind.value!r} (fault {fault})")
        if fault.kind is FaultKind.CUT and fault.duration_s is not None and self.restore is None:
            raise FaultError(f"this injector cannot heal a cut (fault {fault})")


class FailureEntry(TypedDict):
    """One entry of ``report.json``'s ``failures``."""

    kind: str
    drone: str
    at_s: float
    detected_after_s: float | None
    reassigned: int
    rebalance_ms: float | None
    lost: int
    recovered_by: str | None  # the client (or the base station, or a spare) that took the work


@dataclass
class FiredFault:
    fault: FaultSpec
    drone: str
    at_s: float  # seconds since the schedule's start, when it fired
    t_mono_s: float
    detected_after_s: float | None = None
    reassigned: int = 0
    rebalance_ms: float | None = None
    lost: int = 0
    healed_at_s: float | None = None
    error: str | None = None
    recovered_by: str | None = None


@dataclass(order=True)
class _Event:
    at_s: float
    seq: int
    what: str = field(compare=False)
    fault: FaultSpec = field(compare=False)
    fired: FiredFault | None = field(default=None, compare=False)


class FaultSchedule:
    """Faults due at given times of ``clock``, fired by :meth:`run_due` or a thread.

    Times are relative to ``t0_s`` (the clock's monotonic time at creation unless given).
    """

    def __init__(
        self,
        faults: Sequence[FaultSpec],
        *,
        clock: Clock,
        actions: FaultActions,
        t0_s: float | None = None,
    ) -> None:
        for f in faults:
            actions.check(f)
        self.clock = clock
        self.actions = actions
        self.t0_s = clock.monotonic() if t0_s is None else t0_s
        self.fired: list[FiredFault] = []
        self._events = sorted(_Event(f.at_s, i, "fire", f) for i, f in enumerate(faults))
        self._seq = len(self._events)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def elapsed_s(self) -> float:
        return self.clock.monotonic() - self.t0_s

    def pending(self) -> int:
        with self._lock:
            return len(self._events)

    def add(self, fault: FaultSpec) -> None:
        """Schedule one more fault (its ``at_s`` counts from ``t0_s``, as the others')."""
        self.actions.check(fault)
        with self._lock:
            self._seq += 1
            self._events.append(_Event(fault.at_s, self._seq, "fire", fault))
            self._events.sort()

    def run_due(self) -> list[FiredFault]:
        """Fire every event due by now; returns the faults fired."""
        out: list[FiredFault] = []
        while True:
            with self._lock:
                if not self._events or self._events[0].at_s > self.elapsed_s():
                    return out
                ev = self._events.pop(0)
            if ev.what == "fire":
                out.append(self._fire(ev))
            else:
                self._heal(ev)

    def _fire(self, ev: _Event) -> FiredFault:
        f = ev.fault
        a = self.actions
        drone = f.target if f.kind is FaultKind.DATANODE else a.resolve(f.target)
        fired = FiredFault(
            fault=f, drone=drone, at_s=self.elapsed_s(), t_mono_s=self.clock.monotonic()
        )
        try:
            fn = a.action(f.kind)
            vf = a.vehicle_fault
            if fn is not None and fn is vf:
                spec = f.for_vehicle(drone)
                if spec is not None:
                    vf(drone, spec)
            elif fn is not None and f.kind is FaultKind.DATANODE:
                fn(int(drone))
            elif fn is not None:
                fn(drone)
        except Exception as exc:  # the run goes on; the report says what failed
            fired.error = f"{type(exc).__name__}: {exc}"
        heals = f.end_s is not None and (
            f.kind is FaultKind.CUT
            or (a.vehicle_clear is not None and f.kind is not FaultKind.KILL)
        )
        with self._lock:
            self.fired.append(fired)
            if heals:
                assert f.duration_s is not None
                self._seq += 1
                self._events.append(_Event(fired.at_s + f.duration_s, self._seq, "heal", f, fired))
                self._events.sort()
        return fired

    def _heal(self, ev: _Event) -> None:
        assert ev.fired is not None
        a = self.actions
        try:
            if ev.fault.kind is FaultKind.CUT and a.restore is not None:
                a.restore(ev.fired.drone)
            elif a.vehicle_clear is not None:
                spec = ev.fault.for_vehicle(ev.fired.drone)
                if spec is not None:
                    a.vehicle_clear(ev.fired.drone, spec)
        except Exception as exc:
            ev.fired.error = f"heal: {type(exc).__name__}: {exc}"
        ev.fired.healed_at_s = self.elapsed_s()

    # -- the thread ------------------------------------------------------------------
    def start(self) -> FaultSchedule:
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name="fault-schedule", daemon=True)
            self._thread.start()
        return self

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.run_due()
            with self._lock:
                nxt = self._events[0].at_s if self._events else None
            if nxt is None:
                return
            self.clock.sleep(min(max(nxt - self.elapsed_s(), 0.0), 0.5))

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)

    # -- the report ------------------------------------------------------------------
    def record_detection(
        self,
        drone: str,
        *,
        detected_at_mono_s: float,
        reassigned: int = 0,
        rebalance_ms: float | None = None,
        lost: int = 0,
    ) -> FiredFault | None:
        """Attach a detection to the latest undetected fault of ``drone``; None if none fired."""
        with self._lock:
            for f in reversed(self.fired):
                if (
                    f.drone == drone
                    and f.detected_after_s is None
                    and f.fault.kind is not FaultKind.DATANODE
                ):
                    f.detected_after_s = max(0.0, detected_at_mono_s - f.t_mono_s)
                    f.reassigned = reassigned
                    f.rebalance_ms = rebalance_ms
                    f.lost = lost
                    return f
        return None

    def entries(self) -> list[FailureEntry]:
        """``report.json``'s ``failures``: one entry per fault fired."""
        with self._lock:
            return [
                FailureEntry(
                    kind=f.fault.kind.value,
                    drone=f.drone,
                    at_s=round(f.at_s, 3),
                    detected_after_s=None
                    if f.detected_after_s is None
                    else round(f.detected_after_s, 3),
                    reassigned=f.reassigned,
                    rebalance_ms=None if f.rebalance_ms is None else round(f.rebalance_ms, 3),
                    lost=f.lost,
                    recovered_by=f.recovered_by,
                )
                for f in self.fired
            ]


def schedule_faults(
    specs: Iterable[str | FaultSpec],
    *,
    clock: Clock,
    actions: FaultActions,
    t0_s: float | None = None,
    start: bool = True,
) -> FaultSchedule:
    """Schedule ``specs`` (strings or parsed) on ``clock``; starts the firing thread unless told not to.

    The emulation calls this once the fleet is up, then reports detections with
    :meth:`FaultSchedule.record_detection` and writes :meth:`FaultSchedule.entries`
    into ``report.json`` as ``failures``.
    """
    faults = [s if isinstance(s, FaultSpec) else FaultSpec.parse(s) for s in specs]
    sched = FaultSchedule(
        sorted(faults, key=lambda f: f.at_s), clock=clock, actions=actions, t0_s=t0_s
    )
    return sched.start() if start else sched
