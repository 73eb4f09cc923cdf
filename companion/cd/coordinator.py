"""The coordinator drone's pipeline (§6.1 of the paper).

``incoming handler (route, one grouped write, answer) → tracker (guided walk)``, and for
requests taken over from a lost CD ``Pending queue → route worker(s) → Active queue → store
writer``; every write goes through one session's group commit.

Each request moves PENDING → ACTIVE → PROCESSED. This module takes a request in
(validation, deduplication), routes it, stores it once with its route and
owns it (take-over after a CD loss); the other stages have their own modules:
:mod:`~companion.cd.intake_queue` (the Pending queue), :mod:`~companion.cd.writer` (group
commit), :mod:`~companion.cd.tracker` (tracking to safety), :mod:`~companion.cd.latency`
(stage stamps) and :mod:`~companion.cd.events` (the event log). Every stage stamps host
monotonic and wall times into ``Request.stamps``; the request's own times (t_d, t_e, t_f)
are on the fleet's :class:`~missions.clock.Clock`.

Nothing here knows about gRPC: :mod:`companion.cd.service` wraps it.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from companion.cd.dedup import Deduplicator
from companion.cd.events import EventLog
from companion.cd.intake_queue import STOP, IntakeQueue
from companion.cd.latency import latencies_ms, stamp
from companion.cd.tracker import Tracker
from companion.cd.walk import WALK_INTERVAL_S, EvacueePositionSource, GuidedWalk
from companion.cd.writer import GroupWriter
from companion.escape.modal import route_for
from companion.escape.modes import DEFAULT_CAR_TRIP_MPS, check_mode
from companion.escape.route import EscapePlanner, NoEscapeRoute, OutsideGroundMap, SafeZone
from companion.store.base import (
    Request,
    RequestStatus,
    RequestStore,
    StaleOwner,
    StoreError,
    StoreUnavailable,
)
from missions.clock import Clock
from missions.errors import AeroResQError

log = logging.getLogger(__name__)


def _valid_uuid(text: str) -> str | None:
    if not text:
        return None
    try:
        return str(uuid.UUID(text))
    except ValueError:
        return None


class CoordinatorError(AeroResQError):
    """The coordinator cannot take a request (stopped, or the input is unusable)."""


class BaseStationNotifier(Protocol):
    """Where requests without a route go (the base station's NoEscapeRoute)."""

    def no_escape_route(
        self, request: Request, *, tried_zones: Sequence[str], reason: str
    ) -> None: ...


@dataclass(frozen=True)
class SubmitResult:
    r_id: str
    duplicate: bool


@dataclass
class CoordinatorStats:
    received: int = 0
    duplicates: int = 0
    routed: int = 0
    no_route: int = 0
    stored: int = 0
    processed: int = 0
    walk_updates: int = 0
    store_retries: int = 0
    moved_away: int = 0  # writes refused because the request was moved (this CD was declared lost)


class Coordinator:
    """One coordinator drone's request pipeline.

    Parameters
    ----------
    c_id : this coordinator's id (cID_e of what it receives, cID_p of what it processes).
    planner : the escape planner (``fast`` or ``paper``).
    store : the store writer's session.
    clock : the fleet clock (request times, tracker interval).
    safe_zones : λ_s, recorded on every request.
    tracker_store : the tracker's own session (defaults to ``store``).
    check_store : the session resend checks read (defaults to ``store``); its own session
        keeps a slow read from holding up the writer's batches.
    position_source : where evacuees are (default: the paper's guided walk).
    base_station : told about requests without a route.
    route_workers : route threads (the planner must then be thread-safe).
    dedup : duplicate detector; ``None`` disables deduplication.
    walk_interval_s : tracker update interval ε (clock seconds).
    events : event log for reports.
    mode_of : a request's travel mode from its rID (default: everyone on foot).
    """

    def __init__(
        self,
        *,
        c_id: str,
        planner: EscapePlanner,
        store: RequestStore,
        clock: Clock,
        safe_zones: Sequence[SafeZone] = (),
        tracker_store: RequestStore | None = None,
        check_store: RequestStore | None = None,
        position_source: EvacueePositionSource | None = None,
        base_station: BaseStationNotifier | None = None,
        route_workers: int = 1,
        dedup: Deduplicator | None = None,
        walk_interval_s: float = WALK_INTERVAL_S,
        events: EventLog | None = None,
        mode_of: Callable[[str], str] | None = None,
    ) -> None:
        if route_workers < 1:
            raise ValueError(f"route_workers must be >= 1, got {route_workers}")
        self.c_id = c_id
        self.planner = planner
        self.store = store
        self.tracker_store = tracker_store if tracker_store is not None else store
        self.check_store = check_store if check_store is not None else store
        self.clock = clock
        self.safe_zones = list(safe_zones)
        self.position_source: EvacueePositionSource = position_source or GuidedWalk(
            interval_s=walk_interval_s
        )
        # each request's travel mode (foot | car), drawn from its id; a guided trip moves at it
        self.mode_of: Callable[[str], str] = mode_of or (lambda _r_id: "foot")
        self._trip_mps: dict[str, float] = {}
        if isinstance(self.position_source, GuidedWalk) and self.position_source.speed_of is None:
            self.position_source.speed_of = self.trip_speed_mps
        self.base_station = base_station
        self.route_workers = route_workers
        self.dedup = dedup if dedup is not None else Deduplicator()
        self.walk_interval_s = walk_interval_s
        self.stats = CoordinatorStats()
        self.tracker = Tracker(
            c_id=c_id,
            store=self.tracker_store,
            clock=clock,
            position_source=self.position_source,
            events=events or EventLog(None),
            stats=self.stats,
            interval_s=walk_interval_s,
        )
        self.walk_lock = self.tracker.walk_lock  # tracker rounds vs reroutes
        self._route_slots = threading.BoundedSemaphore(route_workers)
        self.pending = IntakeQueue()
        self.active: queue.Queue[Any] = queue.Queue()
        self._inflight: dict[str, Request] = {}  # not yet stored
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._tracker_stop = threading.Event()
        self._started = False
        self.on_stored: Callable[[Request], None] | None = None
        self.writer = GroupWriter(
            store,
            on_retry=self._count_retry,
            stopping=lambda: self._stop.is_set() and self._tracker_stop.is_set(),
            clock=self.clock,
        )
        # Set by the fleet: a reason not to take new requests (declared lost), or None.
        self.refuse_reason: Callable[[], str | None] | None = None

    # ---- incoming handler -----------------------------------------------------------------
    def submit(
        self,
        *,
        s_id: str,
        t_d_s: float,
        lat_deg: float,
        lon_deg: float,
        detection_id: str = "",
        stamps: dict[str, float] | None = None,
        proposed_r_id: str = "",
        attempt: int = 0,
        travel_mode: str = "",
    ) -> SubmitResult:
        """Route and store a detection's request, then answer (or return the one it duplicates).

        ``proposed_r_id`` (the SD outbox's UUID) becomes the rID; on a resend (``attempt > 1``)
        the store is asked first, since another receiver may have stored it without answering.
        ``travel_mode`` ("foot" | "car", the SD's) is stored with it; empty: drawn from the rID.
        """
        st = dict(stamps or {})
        stamp(st, "received")
        if self._stop.is_set():
            raise CoordinatorError(
                f"coordinator {self.c_id} is stopping; request from {s_id} not taken"
            )
        reason = self.refuse_reason() if self.refuse_reason is not None else None
        if reason:
            # The SD then tries the next CD: a request taken here would only be moved again.
            raise CoordinatorError(f"coordinator {self.c_id} is not taking requests: {reason}")
        r_id = _valid_uuid(proposed_r_id) or Request.new_id()
        # A resend this CD took before is answered from the dedup below; only one it never saw
        # may have been stored by another receiver, so only that one reads the store.
        if proposed_r_id and attempt > 1 and self.dedup.request_of(detection_id) is None:
            try:
                stored = self._stored([r_id]).get(r_id)
            except StoreError as exc:
                raise CoordinatorError(
                    f"coordinator {self.c_id} cannot check resend {r_id} in the store: {exc}"
                ) from exc
            if stored is not None:
                with self._lock:
                    self.stats.received += 1
                    self.stats.duplicates += 1
                self.events.write("resend_stored", r_id=r_id, s_id=s_id, c_id_p=stored.c_id_p)
                return SubmitResult(r_id=r_id, duplicate=True)
        earlier = self.dedup.check_and_add(
            r_id=r_id, t_d_s=t_d_s, lat_deg=lat_deg, lon_deg=lon_deg, detection_id=detection_id
        )
        with self._lock:
            self.stats.received += 1
            if earlier is not None:
                self.stats.duplicates += 1
        if earlier is not None:
            self.events.write(
                "duplicate", r_id=earlier, s_id=s_id, lat=lat_deg, lon=lon_deg, t_d_s=t_d_s
            )
            return SubmitResult(r_id=earlier, duplicate=True)
        req = Request(
            r_id=r_id,
            t_d_s=t_d_s,
            lambda_d=(lat_deg, lon_deg),
            s_id=s_id,
            c_id_e=self.c_id,
            c_id_p=self.c_id,
            status=RequestStatus.PENDING,
            lambda_s=[(z.lat_deg, z.lon_deg) for z in self.safe_zones],
            stamps=st,
            travel_mode=check_mode(travel_mode) if travel_mode else self.mode_of(r_id),
        )
        with self._lock:
            self._inflight[r_id] = req
        # One write a request: routed here, stored with its route (or PENDING with none), then
        # answered. Until the answer the SD's durable outbox holds the detection, so a CD that
        # dies first loses nothing: the SD's call fails and it resends to the next CD.
        answered: list[Request] = []
        try:
            answered = self.store_many([self.route_one(req)])
        finally:
            if not answered:
                # Not taken: the SD still holds it, and its resend here must be taken, not
                # answered as a duplicate of itself.
                with self._lock:
                    self._inflight.pop(r_id, None)
                self.dedup.forget(r_id)
        if not answered:
            raise CoordinatorError(
                f"coordinator {self.c_id} could not store {r_id}; request from {s_id} not taken"
            )
        return SubmitResult(r_id=r_id, duplicate=False)

    def _stored(self, r_ids: Sequence[str]) -> dict[str, Request]:
        """``r_ids`` as stored, read on the check session so the writer's batches never wait
        behind the reads; the writer's session (its local view in an outage) where that one
        is down."""
        if self.check_store is not self.store:
            try:
                return self.check_store.get_many(r_ids)
            except StoreUnavailable:
                pass
        return self.store.get_many(r_ids)

    # ---- route worker ---------------------------------------------------------------------
    def route_one(self, req: Request) -> Request:
        """Plan ``req``'s escape route: ACTIVE on success, else PENDING (the base station told)."""
        try:
            mode = self.mode_for(req)
            # New requests route on their gRPC threads, taken-over ones on the route workers:
            # at most route_workers plans at once (the planner is thread-safe only then).
            with self._route_slots:
                stamp(req.stamps, "route_start")
                route = route_for(self.planner, req.lambda_d[0], req.lambda_d[1], mode=mode)
        except (NoEscapeRoute, OutsideGroundMap) as exc:
            tried = list(getattr(exc, "tried_zones", []))
            reason = str(exc)
            with self._lock:
                self.stats.no_route += 1
            self.events.write(
                "no_route",
                r_id=req.r_id,
                s_id=req.s_id,
                lat=req.lambda_d[0],
                lon=req.lambda_d[1],
                reason=reason,
            )
            if self.base_station is not None:
                try:
                    self.base_station.no_escape_route(req, tried_zones=tried, reason=reason)
                except Exception as bs_exc:  # the request is logged either way
                    log.warning(
                        "%s: cannot tell the base station about %s: %s", self.c_id, req.r_id, bs_exc
                    )
            # It stays PENDING in the store: nothing accepted is lost, the base station handles it.
            stamp(req.stamps, "routed")
            req.stamps["no_route"] = req.stamps["routed"]
            return req
        now = self.clock.wall()
        self.note_route_speed(req.r_id, route)
        req.lambda_esc = list(route.waypoints)
        req.len_m = float(route.length_m)
        req.safe_zone_id = route.safe_zone.id
        req.status = RequestStatus.ACTIVE
        req.lambda_f = req.lambda_d
        req.t_f_s = now
        req.ind = 0
        stamp(req.stamps, "routed")
        with self._lock:
            self.stats.routed += 1
        return req

    def note_route_speed(self, r_id: str, route: Any) -> None:
        """Remember the average speed of ``route`` (its length over its planned travel time)."""
        if route.eta_s > 0:
            with self._lock:
                self._trip_mps[r_id] = float(route.length_m) / float(route.eta_s)

    def trip_speed_mps(self, req: Request) -> float | None:
        """How fast this request's evacuee moves: their route's average at their mode's speeds.

        A request this CD did not route (taken over in a failover) moves at its mode's
        default: walking speed, or :data:`DEFAULT_CAR_TRIP_MPS` by car.
        """
        with self._lock:
            v = self._trip_mps.get(req.r_id)
        if v is not None:
            return v
        return DEFAULT_CAR_TRIP_MPS if self.mode_for(req) == "car" else None

    def mode_for(self, req: Request) -> str:
        """The request's travel mode: as stored, else (a row from before modes were stored)
        drawn from its rID."""
        return req.travel_mode or self.mode_of(req.r_id)

    def _route_loop(self) -> None:
        while True:
            item = self.pending.get()
            if item is STOP:
                return
            try:
                out = self.route_one(item)
            except Exception:
                log.exception("%s: route worker failed on %s; kept PENDING", self.c_id, item.r_id)
                out = item
            self.active.put(out)

    # ---- store writer (one session, group commit) --------------------------------------------
    def _count_retry(self, exc: StoreError, delay_s: float) -> None:
        # Kept and retried: an accepted request is never dropped while the store is down.
        with self._lock:
            self.stats.store_retries += 1
        log.warning("%s: store put failed (%s); retrying in %.2fs", self.c_id, exc, delay_s)

    def store_one(self, req: Request) -> None:
        self.store_many([req])

    def store_many(self, reqs: Sequence[Request]) -> list[Request]:
        """Store routed requests in one batch, account for each; return those stored."""
        for req in reqs:
            stamp(req.stamps, "store_start")
            req.t_e_s = self.clock.wall()
        errors = self.writer.put_all(reqs)
        done: list[Request] = []
        for req, err in zip(reqs, errors, strict=True):
            if isinstance(err, StaleOwner):
                # This CD was declared lost and the request moved: its new owner routes it.
                with self._lock:
                    self._inflight.pop(req.r_id, None)
                    self.stats.moved_away += 1
                log.info(
                    "%s: %s was moved to another coordinator; dropping our copy (%s)",
                    self.c_id,
                    req.r_id,
                    err,
                )
                self.events.write("moved_away", r_id=req.r_id, c_id=self.c_id)
                self.tracker.ownership_changed()  # others may have moved with it
                continue
            if err is not None:
                log.error("%s: store writer gave up on %s: %s", self.c_id, req.r_id, err)
                with self._lock:
                    self._inflight.pop(req.r_id, None)
                continue
            stamp(req.stamps, "stored")
            done.append(req)
            self.note_stored(req)
            if req.status is RequestStatus.ACTIVE:
                # counted in the load before it leaves _inflight: an idle CD's load is complete
                self.tracker.note_active(req.r_id, req.len_m)
            with self._lock:
                self._inflight.pop(req.r_id, None)
                self.stats.stored += 1
            self.events.write(
                "stored",
                r_id=req.r_id,
                s_id=req.s_id,
                c_id=self.c_id,
                status=req.status.value,
                len_m=req.len_m,
                lat=req.lambda_d[0],
                lon=req.lambda_d[1],
                safe_zone_id=req.safe_zone_id,
                t_d_s=req.t_d_s,
                t_e_s=req.t_e_s,
                latency_ms=latencies_ms(req.stamps),
                n_waypoints=len(req.lambda_esc),
                travel_mode=req.travel_mode,
            )
            if self.on_stored is not None:
                self.on_stored(req)
        return done

    def _store_loop(self) -> None:
        stop = False
        while not stop:
            items = [self.active.get()]
            # Everything the route workers finished meanwhile goes in the same batch.
            while len(items) < self.writer.max_batch:
                try:
                    items.append(self.active.get_nowait())
                except queue.Empty:
                    break
            stop = any(it is STOP for it in items)
            batch = [it for it in items if it is not STOP]
            if not batch:
                continue
            try:
                self.store_many(batch)
            except Exception:
                log.exception("%s: store writer failed on a batch of %d", self.c_id, len(batch))

    # ---- tracker ---------------------------------------------------------------------------
    @property
    def events(self) -> EventLog:
        return self.tracker.events

    @events.setter
    def events(self, log_: EventLog) -> None:
        self.tracker.events = log_  # one log for the whole pipeline, tracker included

    def track_once(self) -> int:
        """One tracker round over this CD's ACTIVE requests in the store; returns rows updated."""
        return self.tracker.track_once()

    def note_stored(self, req: Request) -> None:
        """A state of ``req`` this CD wrote (route stored, rerouted, held): what the tracker walks."""
        self.tracker.note_stored(req)

    # ---- ownership and load -----------------------------------------------------------------
    def load(self) -> tuple[float, int]:
        """(sum of ACTIVE route lengths in m, number of ACTIVE requests) owned by this CD."""
        return self.tracker.load()

    def take_over(self, r_ids: Sequence[str], *, epoch: int) -> tuple[list[str], list[str]]:
        """Become cID_p of ``r_ids`` (recovery after a lost CD); returns (accepted, unknown)."""
        accepted, unknown = [], []
        # One bounded read for them all, off the writer's session: read one by one there, a
        # few hundred took over a minute on a loaded cluster and held up every new answer.
        found = self._stored(r_ids)
        for r_id in r_ids:
            req = found.get(r_id)
            if req is None:
                unknown.append(r_id)
                continue
            if req.c_id_p != self.c_id or req.epoch < epoch:
                self.store.reassign([r_id], new_c_id_p=self.c_id, epoch=epoch)
            accepted.append(r_id)
            if req.status is RequestStatus.ACTIVE:
                self.tracker.note_active(r_id, req.len_m)
            elif req.status is RequestStatus.PENDING:
                # Never routed (the lost CD died first) or had no route then: route it here.
                mine = req.copy(c_id_p=self.c_id, epoch=max(req.epoch, epoch))
                with self._lock:
                    self._inflight[r_id] = mine
                self.pending.put(mine, low=True)
        if accepted:
            self.tracker.ownership_changed()  # walk them from the next round
        self.events.write("take_over", c_id=self.c_id, accepted=len(accepted), unknown=len(unknown))
        return accepted, unknown

    def get(self, r_id: str) -> Request | None:
        with self._lock:
            req = self._inflight.get(r_id)
        if req is not None:
            return req.copy()
        return self.store.get(r_id)

    def idle(self) -> bool:
        """No request waiting in a queue or in flight."""
        with self._lock:
            return not self._inflight and self.pending.empty() and self.active.empty()

    # ---- lifecycle --------------------------------------------------------------------------
    def start(self, *, tracker: bool = True) -> None:
        if self._started:
            return
        self._started = True
        for i in range(self.route_workers):
            self._threads.append(
                threading.Thread(target=self._route_loop, name=f"{self.c_id}-route{i}", daemon=True)
            )
        self._threads.append(
            threading.Thread(target=self._store_loop, name=f"{self.c_id}-store", daemon=True)
        )
        if tracker:
            self._threads.append(
                threading.Thread(
                    target=self.tracker.run,
                    args=(self._tracker_stop,),
                    name=f"{self.c_id}-track",
                    daemon=True,
                )
            )
        for t in self._threads:
            t.start()

    def stop(self, *, timeout_s: float = 10.0) -> None:
        """Drain the queues (nothing accepted is dropped), then stop every thread."""
        self._stop.set()
        for _ in range(self.route_workers):
            self.pending.put(STOP)
        deadline = time.monotonic() + timeout_s
        for t in self._threads:
            if t.name.startswith(f"{self.c_id}-route"):
                t.join(max(0.0, deadline - time.monotonic()))
        self.active.put(STOP)
        self._tracker_stop.set()
        for t in self._threads:
            t.join(max(0.0, deadline - time.monotonic()))
        self.events.write("stats", c_id=self.c_id, **self.stats.__dict__)
