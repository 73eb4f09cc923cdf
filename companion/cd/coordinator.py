"""The coordinator drone's pipeline (§6.1 of the paper).

``incoming handler → Pending queue → route worker(s) → Active queue →
store writer (one session) → tracker (guided walk)``

Each request moves PENDING → ACTIVE → PROCESSED. Every stage stamps host
monotonic and wall times into ``Request.stamps`` (``<stage>`` and
``<stage>@wall``); latencies are real milliseconds, independent of the
emulation's speedup. The request's own times (t_d, t_e, t_f) are on the
fleet's :class:`~missions.clock.Clock`.

Nothing here knows about gRPC: :mod:`companion.cd.service` wraps it.
"""

from __future__ import annotations

import collections
import json
import logging
import queue
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Protocol

from companion.cd.dedup import Deduplicator
from companion.cd.walk import WALK_INTERVAL_S, EvacueePositionSource, GuidedWalk
from companion.cd.writer import GroupWriter
from companion.escape.modal import route_for
from companion.escape.modes import DEFAULT_CAR_TRIP_MPS, check_mode
from companion.escape.route import EscapePlanner, NoEscapeRoute, OutsideGroundMap, SafeZone
from companion.store.base import (
    ProgressUpdate,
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

# Latency name -> (from stage, to stage).
LATENCIES = {
    "end_to_end": ("detected", "stored"),
    "intake_write": ("received", "intake_stored"),  # the write-ahead PENDING row
    "pending_wait": ("intake_stored", "route_start"),
    "route": ("route_start", "routed"),
    "active_wait": ("routed", "store_start"),
    "store_write": ("store_start", "stored"),
    "network": ("sent", "received"),
}
# When the SD stamps the frame's capture (a real detector on every frame), end-to-end
# starts there and includes inference (capture -> detected).
CAPTURE_LATENCIES = {
    "inference": ("captured", "detected"),
    "end_to_end": ("captured", "stored"),
}


def stamp(stamps: dict[str, float], stage: str) -> None:
    """Record host-monotonic and wall time of ``stage``."""
    stamps[stage] = time.monotonic()
    stamps[f"{stage}@wall"] = time.time()


def latencies_ms(stamps: dict[str, float]) -> dict[str, float]:
    """Per-stage latencies (ms) that the stamps allow."""
    out = {}
    spans = {**LATENCIES, **CAPTURE_LATENCIES} if "captured" in stamps else LATENCIES
    for name, (a, b) in spans.items():
        if a in stamps and b in stamps:
            out[name] = (stamps[b] - stamps[a]) * 1000.0
    return out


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


class EventLog:
    """Append-only JSON-lines record of what a coordinator did, for reports and figures."""

    def __init__(self, path: str | Path | None) -> None:
        self._lock = threading.Lock()
        self._fh: IO[str] | None = None
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(path, "a", buffering=1)  # noqa: SIM115 - closed in close()

    def write(self, kind: str, **fields: Any) -> None:
        if self._fh is None:
            return
        line = json.dumps({"kind": kind, "t_wall_s": time.time(), **fields}, separators=(",", ":"))
        with self._lock:
            self._fh.write(line + "\n")

    def close(self) -> None:
        with self._lock:
            if self._fh is not None:
                self._fh.close()
                self._fh = None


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


_STOP = object()


class IntakeQueue:
    """The route workers' queue: new detections first, taken-over requests mostly behind them.

    After a CD loss an heir gets hundreds of the lost CD's PENDING requests to route at
    once; queued ahead of new detections they held those up for tens of seconds. A stop
    token comes out only once both queues are empty, so stopping drops nothing.
    """

    LOW_SHARE = 4

    def __init__(self) -> None:
        self._cv = threading.Condition()
        self._new: collections.deque[Any] = collections.deque()
        self._low: collections.deque[Any] = collections.deque()
        self._stops = 0
        self._served = 0

    def put(self, item: Any, *, low: bool = False) -> None:
        with self._cv:
            if item is _STOP:
                self._stops += 1
            else:
                (self._low if low else self._new).append(item)
            self._cv.notify()

    def _take(self) -> Any:
        self._served += 1
        # Every LOW_SHARE-th item comes from the taken-over queue when both wait, so a steady
        # stream of new detections cannot starve it.
        if self._low and (not self._new or self._served % self.LOW_SHARE == 0):
            return self._low.popleft()
        if self._new:
            return self._new.popleft()
        self._stops -= 1
        return _STOP

    def get(self) -> Any:
        with self._cv:
            while not (self._new or self._low or self._stops):
                self._cv.wait()
            return self._take()

    def get_nowait(self) -> Any:
        with self._cv:
            if not (self._new or self._low or self._stops):
                raise queue.Empty
            return self._take()

    def qsize(self) -> int:
        with self._cv:
            return len(self._new) + len(self._low)

    def empty(self) -> bool:
        return self.qsize() == 0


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
        self.events = events or EventLog(None)
        self.stats = CoordinatorStats()
        self.pending = IntakeQueue()
        self.active: queue.Queue[Any] = queue.Queue()
        self._inflight: dict[str, Request] = {}  # not yet stored
        self._active_len_m: dict[str, float] = {}  # owned ACTIVE requests -> route length
        self._stored_since_list: set[str] = set()
        self._tracked: dict[str, tuple[Request, float]] = {}  # ACTIVE states this CD wrote, when
        self._lock = threading.Lock()
        self.walk_lock = threading.RLock()  # tracker rounds vs reroutes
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
        """Create a PENDING request for a detection (or return the one it duplicates).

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
        if proposed_r_id and attempt > 1:
            try:
                stored = self.store.get(r_id)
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
        # Write-ahead: the PENDING row is in the store before the SD hears "taken", so a CD that
        # dies with the request still queued leaves it for recovery (cID_p = this CD, PENDING).
        self._put_with_retry(req)
        stamp(req.stamps, "intake_stored")
        self.pending.put(req)
        return SubmitResult(r_id=r_id, duplicate=False)

    # ---- route worker ---------------------------------------------------------------------
    def route_one(self, req: Request) -> Request | None:
        """Plan ``req``'s escape route: ACTIVE on success, None (and the base station told) if none."""
        stamp(req.stamps, "route_start")
        try:
            mode = self.mode_for(req)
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
            if item is _STOP:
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

    def _put_with_retry(self, req: Request) -> None:
        """Store ``req`` now (batched with concurrent puts); raises StaleOwner if it was moved."""
        self.writer.put(req)

    def store_one(self, req: Request) -> None:
        self.store_many([req])

    def store_many(self, reqs: Sequence[Request]) -> None:
        """Store routed requests in one batch, then account for each."""
        for req in reqs:
            stamp(req.stamps, "store_start")
            req.t_e_s = self.clock.wall()
        errors = self.writer.put_all(reqs)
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
                continue
            if err is not None:
                log.error("%s: store writer gave up on %s: %s", self.c_id, req.r_id, err)
                continue
            stamp(req.stamps, "stored")
            self.note_stored(req)
            with self._lock:
                self._inflight.pop(req.r_id, None)
                self.stats.stored += 1
                if req.status is RequestStatus.ACTIVE:
                    self._active_len_m[req.r_id] = req.len_m
                    self._stored_since_list.add(req.r_id)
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
            stop = any(it is _STOP for it in items)
            batch = [it for it in items if it is not _STOP]
            if not batch:
                continue
            try:
                self.store_many(batch)
            except Exception:
                log.exception("%s: store writer failed on a batch of %d", self.c_id, len(batch))

    # ---- tracker ----------------------------------------------------------------------------
    def track_once(self) -> int:
        """One tracker round over this CD's ACTIVE requests in the store; returns rows updated."""
        # A reroute (companion.cd.reroute) takes the same lock: a round must not write an
        # index into the old route after the new one is stored.
        with self.walk_lock:
            return self._track_round()

    def note_stored(self, req: Request) -> None:
        """A state of ``req`` this CD wrote (route stored, rerouted, held): what the tracker walks."""
        with self._lock:
            if req.status is RequestStatus.ACTIVE and req.c_id_p == self.c_id:
                self._tracked[req.r_id] = (req.copy(), time.monotonic())
            else:
                self._tracked.pop(req.r_id, None)

    def _note_progress(self, req: Request, u: ProgressUpdate) -> None:
        with self._lock:
            if u.status is RequestStatus.ACTIVE:
                self._tracked[req.r_id] = (
                    req.copy(lambda_f=u.lambda_f, t_f_s=u.t_f_s, ind=u.ind),
                    time.monotonic(),
                )
            else:
                self._tracked.pop(req.r_id, None)

    def _active_mine(self) -> list[Request]:
        """This CD's ACTIVE requests: ownership from the store, states from what it wrote.

        The store's light listing says what this CD owns now (moves included); the states
        are the ones this CD wrote itself (a request's state changes only through its
        owner). Requests it never wrote (taken over) are read once. On IoTDB this keeps the
        tracker from reading every route every round.
        """
        t_read = time.monotonic()
        own = self.tracker_store.owned(c_id_p=self.c_id, statuses=[RequestStatus.ACTIVE])
        with self._lock:
            owned_ids = {o.r_id for o in own}
            for r_id, (_, t_noted) in list(self._tracked.items()):
                if r_id not in owned_ids and t_noted < t_read:
                    del self._tracked[r_id]  # moved away or closed
            known = {
                o.r_id: self._tracked[o.r_id][0].copy()
                for o in own
                if o.r_id in self._tracked and self._tracked[o.r_id][0].epoch == o.epoch
            }
        missing = [o.r_id for o in own if o.r_id not in known]
        if missing:
            if len(missing) > 8:
                got = [
                    r
                    for r in self.tracker_store.list(
                        c_id_p=self.c_id, statuses=[RequestStatus.ACTIVE]
                    )
                    if r.r_id in set(missing)
                ]
            else:
                got = [
                    r
                    for r in (self.tracker_store.get(i) for i in missing)
                    if r is not None and r.c_id_p == self.c_id and r.status is RequestStatus.ACTIVE
                ]
            for r in got:
                self.note_stored(r)
                known[r.r_id] = r
        return sorted(known.values(), key=lambda r: (r.t_d_s, r.r_id))

    def _track_round(self) -> int:
        now = self.clock.wall()
        with self._lock:
            self._stored_since_list = set()
        try:
            mine = self._active_mine()
        except StoreError as exc:
            log.warning("%s: tracker cannot read the store: %s", self.c_id, exc)
            return 0
        updated = processed = 0
        lengths: dict[str, float] = {}
        todo: list[tuple[Request, ProgressUpdate]] = []
        for req in mine:
            upd = self.position_source.update(req, now_wall_s=now)
            if upd is None:
                lengths[req.r_id] = req.len_m
                continue
            status = RequestStatus.PROCESSED if upd.reached else RequestStatus.ACTIVE
            todo.append(
                (req, ProgressUpdate(req.r_id, upd.lambda_f, upd.t_f_s, upd.ind, status, req.epoch))
            )
        # One batch per round: one fence read and one write on IoTDB, one transaction on SQLite.
        try:
            refused = self.tracker_store.update_many([u for _, u in todo]) if todo else {}
        except StoreError as exc:
            log.warning("%s: walk updates of %d requests failed: %s", self.c_id, len(todo), exc)
            refused = {u.r_id: exc for _, u in todo}
        for req, u in todo:
            err = refused.get(u.r_id)
            if isinstance(err, StaleOwner):
                continue  # moved to another coordinator meanwhile
            if err is not None:
                if not isinstance(err, StoreUnavailable):
                    log.warning("%s: walk update of %s failed: %s", self.c_id, req.r_id, err)
                lengths[req.r_id] = req.len_m
                continue
            updated += 1
            self._note_progress(req, u)
            if u.status is RequestStatus.PROCESSED:
                processed += 1
                self.events.write(
                    "processed",
                    r_id=req.r_id,
                    c_id=self.c_id,
                    t_f_s=u.t_f_s,
                    walk_s=u.t_f_s - (req.t_e_s or req.t_d_s),
                    len_m=req.len_m,
                )
            else:
                lengths[req.r_id] = req.len_m
        with self._lock:
            # The store is the truth about what this CD owns (reassignments included), plus
            # what the writer stored while this round ran.
            fresh = {
                r: self._active_len_m[r] for r in self._stored_since_list if r in self._active_len_m
            }
            self._active_len_m = {**lengths, **fresh}
            self.stats.walk_updates += updated
            self.stats.processed += processed
        self.events.write(
            "walk_round",
            c_id=self.c_id,
            t_fleet_s=now,
            active=len(mine),
            updated=updated,
            processed=processed,
        )
        return updated

    def _track_loop(self) -> None:
        next_t = self.clock.monotonic() + self.walk_interval_s
        while not self._tracker_stop.is_set():
            delay = next_t - self.clock.monotonic()
            if delay > 0:
                self.clock.sleep(min(delay, 0.5 * self.walk_interval_s))
                continue
            next_t += self.walk_interval_s
            try:
                self.track_once()
            except Exception:
                log.exception("%s: tracker round failed", self.c_id)

    # ---- ownership and load -----------------------------------------------------------------
    def load(self) -> tuple[float, int]:
        """(sum of ACTIVE route lengths in m, number of ACTIVE requests) owned by this CD."""
        with self._lock:
            return float(sum(self._active_len_m.values())), len(self._active_len_m)

    def take_over(self, r_ids: Sequence[str], *, epoch: int) -> tuple[list[str], list[str]]:
        """Become cID_p of ``r_ids`` (recovery after a lost CD); returns (accepted, unknown)."""
        accepted, unknown = [], []
        for r_id in r_ids:
            req = self.store.get(r_id)
            if req is None:
                unknown.append(r_id)
                continue
            if req.c_id_p != self.c_id or req.epoch < epoch:
                self.store.reassign([r_id], new_c_id_p=self.c_id, epoch=epoch)
            accepted.append(r_id)
            if req.status is RequestStatus.ACTIVE:
                with self._lock:
                    self._active_len_m[r_id] = req.len_m
                    self._stored_since_list.add(r_id)
            elif req.status is RequestStatus.PENDING:
                # Never routed (the lost CD died first) or had no route then: route it here.
                mine = req.copy(c_id_p=self.c_id, epoch=max(req.epoch, epoch))
                with self._lock:
                    self._inflight[r_id] = mine
                self.pending.put(mine, low=True)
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
                threading.Thread(target=self._track_loop, name=f"{self.c_id}-track", daemon=True)
            )
        for t in self._threads:
            t.start()

    def stop(self, *, timeout_s: float = 10.0) -> None:
        """Drain the queues (nothing accepted is dropped), then stop every thread."""
        self._stop.set()
        for _ in range(self.route_workers):
            self.pending.put(_STOP)
        deadline = time.monotonic() + timeout_s
        for t in self._threads:
            if t.name.startswith(f"{self.c_id}-route"):
                t.join(max(0.0, deadline - time.monotonic()))
        self.active.put(_STOP)
        self._tracker_stop.set()
        for t in self._threads:
            t.join(max(0.0, deadline - time.monotonic()))
        self.events.write("stats", c_id=self.c_id, **self.stats.__dict__)
