"""CD loss recovery: read the lost CD's requests from the store's replicas and move them.

The heartbeat client, on a :class:`~companion.fleet.membership.CdLoss`, calls
:func:`recover_lost_cd`:

1. ``store.list(c_id_p=lost, statuses=[ACTIVE, PENDING])`` — with IoTDB, served by
   the surviving replicas;
2. :func:`companion.fleet.binpack.pack` onto the survivors by the load list;
3. ``store.reassign_many({survivor: r_ids, ...}, epoch=loss.epoch)``, one batch for
   all survivors (all moved or none) — the fencing epoch makes the lost CD's late
   writes fail with ``StaleOwner``;
4. read back (optional): nothing left on the lost CD, every moved request on
   exactly one survivor;
5. ``notify(cd_id, r_ids, epoch, lost_cd)`` each new owner (the Reassign RPC), which calls
   :func:`resume_points` and resumes the guided walk from each request's last
   known position ``lambda_f`` and waypoint index ``ind``.

PENDING requests have no route yet (``len_m`` = 0); they are packed with the
median ACTIVE route length of the batch as an estimate, so they spread out
instead of piling onto one survivor.

:class:`RecoveryService` wires this to a :class:`CoordinatorNode`: it runs the
recovery on each loss, sweeps evicted CDs for requests written after their
eviction (a partitioned CD's last requests), and keeps a record per loss.
"""

from __future__ import annotations

import logging
import statistics
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field

from companion.fleet.binpack import Method, Packing, pack
from companion.fleet.election import Role
from companion.fleet.heartbeat import FleetError, LatLon
from companion.fleet.membership import CdLoss, CoordinatorNode
from companion.store.base import (
    Ownership,
    Request,
    RequestStatus,
    RequestStore,
    StaleOwner,
    StoreError,
)
from missions.clock import Clock

log = logging.getLogger(__name__)

OPEN_STATUSES = (RequestStatus.ACTIVE, RequestStatus.PENDING)
Notify = Callable[[str, list[str], int, str], None]  # (new owner, r_ids, epoch, lost CD)


class Superseded(FleetError):
    """The store refused our reassignment: a newer client already moved these requests."""

    def __init__(self, lost_cd: str, epoch: int, cause: Exception) -> None:
        self.lost_cd = lost_cd
        self.epoch = epoch
        super().__init__(
            f"reassignment of {lost_cd}'s requests at epoch {epoch} was superseded: {cause}"
        )


@dataclass(frozen=True)
class ResumePoint:
    """Where a new owner picks up a request's guided walk."""

    r_id: str
    c_id_p: str
    status: RequestStatus
    lambda_f: LatLon | None
    ind: int
    epoch: int
    route: tuple[LatLon, ...]


@dataclass
class Reassignment:
    """The outcome of one recovery, with its timings."""

    lost_cd: str
    epoch: int
    moved: dict[str, list[str]]
    n_active: int
    n_pending: int
    packing: Packing | None
    query_ms: float
    pack_ms: float
    write_ms: float
    verify_ms: float
    rebalance_ms: float  # detection -> all moves committed in the store (injected clock)
    lost: int  # moved requests not found open on any survivor afterwards
    duplicated: int  # requests found on more than one survivor
    loads_before_m: dict[str, float] = field(default_factory=dict)

    @property
    def reassigned(self) -> int:
        return sum(len(v) for v in self.moved.values())

    @property
    def work_ms(self) -> float:
        """Processor time of the move itself (query + pack + write), whatever the clock."""
        return self.query_ms + self.pack_ms + self.write_ms

    def summary(self) -> dict[str, object]:
        return {
            "lost_cd": self.lost_cd,
            "epoch": self.epoch,
            "reassigned": self.reassigned,
            "active": self.n_active,
            "pending": self.n_pending,
            "query_ms": round(self.query_ms, 3),
            "pack_ms": round(self.pack_ms, 3),
            "write_ms": round(self.write_ms, 3),
            "verify_ms": round(self.verify_ms, 3),
            "rebalance_ms": round(self.rebalance_ms, 3),
            "lost": self.lost,
            "duplicated": self.duplicated,
            "makespan_m": None if self.packing is None else round(self.packing.makespan_m, 1),
            "lower_bound_m": None if self.packing is None else round(self.packing.lower_bound_m, 1),
        }


def item_sizes(requests: Sequence[Request | Ownership]) -> dict[str, float]:
    """Route length per request; PENDING ones get the batch's median ACTIVE length."""
    active = [r.len_m for r in requests if r.status is RequestStatus.ACTIVE and r.len_m > 0]
    estimate = statistics.median(active) if active else 1.0
    return {
        r.r_id: (r.len_m if r.status is RequestStatus.ACTIVE and r.len_m > 0 else estimate)
        for r in requests
    }


def recover_lost_cd(
    *,
    store: RequestStore,
    lost_cd: str,
    survivors_loads_m: Mapping[str, float],
    epoch: int,
    clock: Clock,
    detected_at_s: float | None = None,
    method: Method = "lpt+ls",
    notify: Notify | None = None,
    verify: bool = True,
) -> Reassignment:
    """Move every ACTIVE and PENDING request of ``lost_cd`` onto the survivors.

    Parameters
    ----------
    store : the replicated request store.
    lost_cd : the CD declared lost.
    survivors_loads_m : the load list of the survivors (CD -> m); its keys are the targets.
    epoch : the fencing epoch of this reassignment (``CoordinatorNode.next_epoch``).
    clock : for ``rebalance_ms``, measured from ``detected_at_s`` (default: now).
    method : bin-packing method, see :mod:`companion.fleet.binpack`.
    notify : called as ``notify(cd_id, r_ids, epoch, lost_cd)`` for each new owner.
    verify : read the store back and count what is left or duplicated.

    Raises
    ------
    Superseded
        If the store refuses the epoch (a newer client moved them first).
    NoSurvivors
        If there are requests and no survivor.
    """
    t_detect = clock.monotonic() if detected_at_s is None else detected_at_s
    survivors = {k: float(v) for k, v in survivors_loads_m.items() if k != lost_cd}
    p0 = time.perf_counter()
    # The light listing: ownership, status and route length, no routes (one device on IoTDB).
    requests = store.owned(c_id_p=lost_cd, statuses=list(OPEN_STATUSES))
    p1 = time.perf_counter()
    sizes = item_sizes(requests)
    packing = pack(items=sizes, loads_m=survivors, method=method) if requests else None
    p2 = time.perf_counter()
    moved = packing.by_bin() if packing is not None else {}
    moved = {cd: sorted(ids) for cd, ids in moved.items() if ids}
    try:
        if moved:
            store.reassign_many(moved, epoch=epoch, from_c_id_p=lost_cd)  # one batch: all or none
    except StaleOwner as exc:
        raise Superseded(lost_cd, epoch, exc) from exc
    p3 = time.perf_counter()
    rebalance_ms = (clock.monotonic() - t_detect) * 1000.0  # all moves committed in the store
    lost = duplicated = 0
    if verify and requests:
        moved_ids = {r.r_id for r in requests}
        seen: dict[str, int] = {}
        for cd in moved:
            for r in store.owned(c_id_p=cd, statuses=list(OPEN_STATUSES)):
                if r.r_id in moved_ids:
                    seen[r.r_id] = seen.get(r.r_id, 0) + 1
        duplicated = sum(1 for n in seen.values() if n > 1)
        # A request not found open on any survivor is lost (still on lost_cd, or vanished).
        lost = len(moved_ids - set(seen))
    p4 = time.perf_counter()
    if notify is not None:
        for cd, ids in sorted(moved.items()):
            notify(cd, ids, epoch, lost_cd)
    return Reassignment(
        lost_cd=lost_cd,
        epoch=epoch,
        moved=moved,
        n_active=sum(1 for r in requests if r.status is RequestStatus.ACTIVE),
        n_pending=sum(1 for r in requests if r.status is RequestStatus.PENDING),
        packing=packing,
        query_ms=(p1 - p0) * 1e3,
        pack_ms=(p2 - p1) * 1e3,
        write_ms=(p3 - p2) * 1e3,
        verify_ms=(p4 - p3) * 1e3,
        rebalance_ms=rebalance_ms,
        lost=lost,
        duplicated=duplicated,
        loads_before_m=survivors,
    )


def resume_points(
    *, store: RequestStore, cd_id: str, r_ids: Iterable[str] | None = None
) -> list[ResumePoint]:
    """The open requests ``cd_id`` now owns (or just ``r_ids``), ready for the tracker."""
    wanted = None if r_ids is None else set(r_ids)
    out = []
    for r in store.list(c_id_p=cd_id, statuses=list(OPEN_STATUSES)):
        if wanted is not None and r.r_id not in wanted:
            continue
        out.append(
            ResumePoint(
                r_id=r.r_id,
                c_id_p=r.c_id_p,
                status=r.status,
                lambda_f=r.lambda_f if r.lambda_f is not None else r.lambda_d,
                ind=r.ind,
                epoch=r.epoch,
                route=tuple(r.lambda_esc),
            )
        )
    return sorted(out, key=lambda p: p.r_id)


@dataclass
class LossRecord:
    """One loss as the emulation's report wants it."""

    loss: CdLoss
    reassignment: Reassignment | None
    error: str | None = None


class RecoveryService:
    """Runs recovery for a :class:`CoordinatorNode` while it is the heartbeat client.

    Pass :meth:`handle` as the node's ``on_lost``; call :meth:`sweep` every few
    intervals (the runner does it after each tick) to move requests an evicted CD
    wrote after it was declared lost.
    """

    def __init__(
        self,
        *,
        node: CoordinatorNode,
        store: RequestStore,
        clock: Clock,
        method: Method = "lpt+ls",
        notify: Notify | None = None,
        warm_every_s: float = 5.0,
    ) -> None:
        self.node = node
        self.store = store
        self.clock = clock
        self.method = method
        self.notify = notify
        self.records: list[LossRecord] = []
        self.sweeps: list[Reassignment] = []
        self.warm_every_s = warm_every_s
        self._warmed_at_s = float("-inf")
        self._lock = threading.Lock()

    def handle(self, loss: CdLoss) -> None:
        with self._lock:
            try:
                r = recover_lost_cd(
                    store=self.store,
                    lost_cd=loss.cd_id,
                    survivors_loads_m=loss.loads_m,
                    epoch=loss.epoch,
                    clock=self.clock,
                    detected_at_s=loss.detected_at_s,
                    method=self.method,
                    notify=self.notify,
                )
                self.records.append(LossRecord(loss=loss, reassignment=r))
            except FleetError as exc:
                self.records.append(LossRecord(loss=loss, reassignment=None, error=str(exc)))

    def warms_here(self) -> bool:
        """Whether this CD keeps the peers' ownership warm: the client, and the CD first in
        line to stand for election when the client is lost (``CoordinatorNode``'s order).

        Every CD warming every peer each interval was ``n(n-1)`` owner-log reads per interval
        on the replicated store for views only the next client would use; a CD further down
        the line that does become client reads the whole log once, a slower but correct move.
        """
        node = self.node
        if node.role is Role.CLIENT:
            return True
        client = node.client_id
        order = [m for m in node.members if m != client and m not in node.evicted]
        return bool(order) and order[0] == node.cd_id

    def warm(self) -> None:
        """Read every peer's ownership, at most every ``warm_every_s`` (see :meth:`warms_here`).

        On IoTDB the failover read after a loss is then only the newest rows.
        """
        now = self.clock.monotonic()
        if now - self._warmed_at_s < self.warm_every_s or not self.warms_here():
            return
        self._warmed_at_s = now
        for cd in sorted(self.node.members):
            if cd == self.node.cd_id:
                continue
            try:
                self.store.owned(c_id_p=cd)
            except StoreError as exc:
                log.debug("warm read of %s failed: %s", cd, exc)
                return

    def sweep(self) -> list[Reassignment]:
        """Warm the peers' view; move open requests still owned by evicted CDs (with the lease).

        The witness (the base station) also hands what it owns to the CDs while they have a
        client it hears (requests it took while no CD answered the SDs).
        """
        out: list[Reassignment] = []
        self.warm()
        if self.node.is_witness:
            handed = self._hand_back()
            if handed is not None:
                out.append(handed)
                self.sweeps.append(handed)
        if not self.node.has_lease():
            return out
        with self._lock:
            for cd in sorted(self.node.evicted):
                if not self.store.owned(c_id_p=cd, statuses=list(OPEN_STATUSES)):
                    continue
                loads = {m: self.node.loads_m.get(m, 0.0) for m in self.node.members}
                if not loads and self.node.is_witness:
                    loads = {self.node.cd_id: 0.0}  # holding the fleet alone
                try:
                    r = recover_lost_cd(
                        store=self.store,
                        lost_cd=cd,
                        survivors_loads_m=loads,
                        epoch=self.node.next_epoch(),
                        clock=self.clock,
                        method=self.method,
                        notify=self.notify,
                    )
                except Superseded:
                    continue
                out.append(r)
            self.sweeps.extend(r for r in out if r not in self.sweeps)
        return out

    def _hand_back(self) -> Reassignment | None:
        """The witness, a server under a CD client it hears: move its own requests to the CDs."""
        node = self.node
        if node.role is not Role.SERVER or not node.members or not node.in_contact():
            return None
        mine = self.store.owned(c_id_p=node.cd_id, statuses=list(OPEN_STATUSES))
        if not mine:
            return None
        # Just above its own requests' epochs, not the term's: the client's moves of the term
        # must stay above every epoch a request handed to a CD carries.
        epoch = max(o.epoch for o in mine) + 1
        with self._lock:
            try:
                return recover_lost_cd(
                    store=self.store,
                    lost_cd=node.cd_id,
                    survivors_loads_m={m: node.loads_m.get(m, 0.0) for m in node.members},
                    epoch=epoch,
                    clock=self.clock,
                    method=self.method,
                    notify=self.notify,
                )
            except Superseded:
                return None
