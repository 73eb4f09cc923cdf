"""Tracking to safety: the coordinator's tracker walks its ACTIVE requests every ε seconds.

Each round moves every evacuee along their route (:class:`~companion.cd.walk.GuidedWalk` or
any :class:`~companion.cd.walk.EvacueePositionSource`), writes the progress in one batch,
and closes a request PROCESSED when its evacuee reaches the safe zone. It also keeps the
coordinator's load (the ACTIVE route lengths it owns), which the fleet balances on.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Protocol

from companion.cd.events import EventLog
from companion.cd.walk import EvacueePositionSource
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

log = logging.getLogger(__name__)

FETCH_ALL_OVER = 8  # more unknown ACTIVE requests than this: one listing instead of one get each
# Ownership is re-read from the store every N rounds (30 s at ε = 5 s), and on the round after
# a notice (:meth:`Tracker.ownership_changed`: a take-over, a refused write). A request moved
# away without a notice is walked (its writes refused by the store's fence) for at most N rounds.
OWNED_REREAD_ROUNDS = 6


class TrackerCounts(Protocol):
    """What the tracker adds to the coordinator's stats (``walk_updates``, ``processed``)."""

    walk_updates: int
    processed: int


class Tracker:
    """One coordinator's tracker: its ACTIVE requests, their progress, its load.

    Parameters
    ----------
    c_id : the coordinator's id (cID_p of what it tracks).
    store : the tracker's store session.
    clock : the fleet clock (progress times, the round interval).
    position_source : where evacuees are.
    events : the coordinator's event log.
    stats : the coordinator's stats (``walk_updates`` and ``processed`` are the tracker's).
    interval_s : ε, clock seconds between rounds.
    owned_reread_rounds : N, rounds between two reads of this CD's ownership from the store
        (:data:`OWNED_REREAD_ROUNDS`; 1 reads it every round).
    """

    def __init__(
        self,
        *,
        c_id: str,
        store: RequestStore,
        clock: Clock,
        position_source: EvacueePositionSource,
        events: EventLog,
        stats: TrackerCounts,
        interval_s: float,
        owned_reread_rounds: int = OWNED_REREAD_ROUNDS,
    ) -> None:
        if owned_reread_rounds < 1:
            raise ValueError(f"owned_reread_rounds must be >= 1, got {owned_reread_rounds}")
        self.c_id = c_id
        self.store = store
        self.clock = clock
        self.position_source = position_source
        self.events = events
        self.stats = stats
        self.interval_s = interval_s
        self._lock = threading.Lock()
        self.walk_lock = threading.RLock()  # tracker rounds vs reroutes
        self._tracked: dict[str, tuple[Request, float]] = {}  # ACTIVE states this CD wrote, when
        self._active_len_m: dict[str, float] = {}  # owned ACTIVE requests -> route length
        self._stored_since_list: set[str] = set()
        self.owned_reread_rounds = owned_reread_rounds
        self.owned_reads = 0  # ownership queries made (one store query each)
        self._rounds_since_read = 0
        self._reread = True  # the first round reads

    def load(self) -> tuple[float, int]:
        """(sum of ACTIVE route lengths in m, number of ACTIVE requests) owned by this CD."""
        with self._lock:
            return float(sum(self._active_len_m.values())), len(self._active_len_m)

    def note_active(self, r_id: str, len_m: float) -> None:
        """``r_id`` is ACTIVE and owned here now (stored or taken over): count it in the load."""
        with self._lock:
            self._active_len_m[r_id] = len_m
            self._stored_since_list.add(r_id)

    def note_stored(self, req: Request) -> None:
        """A state of ``req`` this CD wrote (route stored, rerouted, held): what the tracker walks."""
        with self._lock:
            if req.status is RequestStatus.ACTIVE and req.c_id_p == self.c_id:
                self._tracked[req.r_id] = (req.copy(), time.monotonic())
            else:
                self._tracked.pop(req.r_id, None)

    def ownership_changed(self) -> None:
        """Requests moved to or from this CD: re-read ownership on the next round."""
        with self._lock:
            self._reread = True

    def track_once(self) -> int:
        """One round over this CD's ACTIVE requests in the store; returns rows updated."""
        # A reroute (companion.cd.reroute) takes the same lock: a round must not write an
        # index into the old route after the new one is stored.
        with self.walk_lock:
            return self._track_round()

    def run(self, stop: threading.Event) -> None:
        """Rounds every ``interval_s`` on the clock until ``stop`` is set."""
        next_t = self.clock.monotonic() + self.interval_s
        while not stop.is_set():
            delay = next_t - self.clock.monotonic()
            if delay > 0:
                self.clock.sleep(min(delay, 0.5 * self.interval_s))
                continue
            next_t += self.interval_s
            try:
                self.track_once()
            except Exception:
                log.exception("%s: tracker round failed", self.c_id)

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
        tracker from reading every route every round. The listing is read every
        ``owned_reread_rounds`` rounds or after :meth:`ownership_changed`; in between, what
        this CD owns is what it wrote (new routes are noted as they are stored).
        """
        with self._lock:
            self._rounds_since_read += 1
            if not self._reread and self._rounds_since_read < self.owned_reread_rounds:
                return sorted(
                    (r.copy() for r, _ in self._tracked.values()), key=lambda r: (r.t_d_s, r.r_id)
                )
            self._reread = False  # a notice from now on asks for the round after this one
            self._rounds_since_read = 0
            self.owned_reads += 1
        t_read = time.monotonic()
        own = self.store.owned(c_id_p=self.c_id, statuses=[RequestStatus.ACTIVE])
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
            if len(missing) > FETCH_ALL_OVER:
                got = [
                    r
                    for r in self.store.list(c_id_p=self.c_id, statuses=[RequestStatus.ACTIVE])
                    if r.r_id in set(missing)
                ]
            else:
                got = [
                    r
                    for r in (self.store.get(i) for i in missing)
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
            refused = self.store.update_many([u for _, u in todo]) if todo else {}
        except StoreError as exc:
            log.warning("%s: walk updates of %d requests failed: %s", self.c_id, len(todo), exc)
            refused = {u.r_id: exc for _, u in todo}
        for req, u in todo:
            err = refused.get(u.r_id)
            if isinstance(err, StaleOwner):
                # moved to another coordinator meanwhile: stop walking it, re-read the rest
                with self._lock:
                    self._tracked.pop(req.r_id, None)
                self.ownership_changed()
                continue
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
