"""Keep writing while the store is down: queue in order, retry, lose nothing.

``BufferedStore`` wraps any ``RequestStore``. A write goes straight through while the inner store
answers. When it raises ``StoreUnavailable`` the write is queued (in call order) and applied to
a local view, and later writes queue behind it so the order is kept. Every later call, and
``flush()``, retries the queue head once ``retry_s`` of the injected clock has passed. Reads go
to the inner store when the queue is empty and fall back to the local view (the last states read
plus every buffered write) otherwise.

Retries never duplicate: every backend's writes are idempotent under replay (a put replaces the
row, an update is keyed by (rID, epoch, t_f), a repeated reassign is a no-op). A queued write the
store later refuses (``StaleOwner``: the request was moved meanwhile) is not lost silently: it is
recorded in ``rejected`` and passed to ``on_rejected``.
"""

from __future__ import annotations

import builtins
import logging
import threading
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from companion.store.base import (
    LatLon,
    Ownership,
    ProgressUpdate,
    Request,
    RequestStatus,
    RequestStore,
    StoreError,
    StoreUnavailable,
    UnknownRequest,
    ZoneChange,
    ZoneChangeLog,
)
from companion.store.memory import MemoryRequestStore
from missions.clock import Clock

log = logging.getLogger(__name__)


class BufferFull(StoreUnavailable):
    """The store is down and ``max_buffer`` writes are already queued; this one was refused."""


@dataclass
class QueuedWrite:
    """One write waiting for the store: the method name and its arguments."""

    method: str
    args: tuple[Any, ...]
    kwargs: dict[str, Any] = field(default_factory=dict)
    queued_at_s: float = 0.0
    attempts: int = 0

    def apply(self, store: RequestStore) -> Any:
        return getattr(store, self.method)(*self.args, **self.kwargs)


class BufferedStore:
    """A ``RequestStore`` that survives outages of ``inner``.

    Parameters
    ----------
    inner : the real store (SQLite, IoTDB). Give IoTDB a short ``retry_s`` of its own so a call
        does not block long before it is buffered.
    clock : monotonic time for retry pacing (``missions.clock``).
    retry_s : wait at least this long between attempts while the store is down.
    max_buffer : queued writes at most; beyond it writes raise ``BufferFull``.
    on_rejected : called with (write, error) when the store refuses a replayed write.
    """

    def __init__(
        self,
        inner: RequestStore,
        *,
        clock: Clock,
        retry_s: float = 1.0,
        max_buffer: int = 100_000,
        on_rejected: Callable[[QueuedWrite, StoreError], None] | None = None,
    ) -> None:
        if retry_s < 0 or max_buffer < 1:
            raise ValueError("retry_s must be >= 0 and max_buffer >= 1")
        self.inner = inner
        self.clock = clock
        self.retry_s = retry_s
        self.max_buffer = max_buffer
        self.on_rejected = on_rejected
        self.rejected: list[tuple[QueuedWrite, StoreError]] = []
        self.outages = 0
        self._local = MemoryRequestStore()
        self._queue: deque[QueuedWrite] = deque()
        self._next_try_s = float("-inf")
        self._lock = threading.RLock()

    @property
    def pending(self) -> int:
        """Writes waiting for the store."""
        return len(self._queue)

    @property
    def local_view(self) -> MemoryRequestStore:
        return self._local

    # -- safe-zone changes (ZoneChangeLog): written through, not queued -------------------------

    def _zone_log(self) -> ZoneChangeLog:
        if not isinstance(self.inner, ZoneChangeLog):
            raise StoreError(f"{type(self.inner).__name__} keeps no safe-zone changes")
        return self.inner

    def put_zone_change(self, change: ZoneChange) -> None:
        """Write ``change`` to the store now (raises what it raises); kept locally as well."""
        self._local.put_zone_change(change)
        self._zone_log().put_zone_change(change)

    def zone_changes(self) -> builtins.list[ZoneChange]:
        """The store's changes; this session's own while the store is down."""
        try:
            return self._zone_log().zone_changes()
        except StoreUnavailable:
            return self._local.zone_changes()

    # -- the queue ------------------------------------------------------------------------

    def flush(self, *, force: bool = False) -> int:
        """Replay queued writes in order until one fails or the queue is empty.

        Returns how many writes are still pending. Unless ``force``, does nothing before
        ``retry_s`` has passed since the last failed attempt.
        """
        with self._lock:
            if not self._queue or (not force and self.clock.monotonic() < self._next_try_s):
                return len(self._queue)
            while self._queue:
                w = self._queue[0]
                w.attempts += 1
                try:
                    result = w.apply(self.inner)
                except StoreUnavailable:
                    self._next_try_s = self.clock.monotonic() + self.retry_s
                    return len(self._queue)
                except StoreError as e:
                    log.warning("store refused buffered %s%s: %s", w.method, w.args, e)
                    self.rejected.append((w, e))
                    if self.on_rejected is not None:
                        self.on_rejected(w, e)
                else:
                    # A batch of updates refuses item by item: report each refusal.
                    for r_id, err in result.items() if isinstance(result, dict) else ():
                        log.warning("store refused buffered update of %s: %s", r_id, err)
                        one = QueuedWrite("update_progress", (r_id,), {}, w.queued_at_s, w.attempts)
                        self.rejected.append((one, err))
                        if self.on_rejected is not None:
                            self.on_rejected(one, err)
                self._queue.popleft()
            return 0

    def drain(self, *, timeout_s: float) -> bool:
        """Flush until empty or ``timeout_s`` of the clock passed; True if nothing is pending."""
        deadline = self.clock.monotonic() + timeout_s
        while self.flush(force=True):
            if self.clock.monotonic() >= deadline:
                return False
            self.clock.sleep(min(self.retry_s or 0.05, max(0.0, deadline - self.clock.monotonic())))
        return True

    def _write(self, w: QueuedWrite, local: Callable[[], Any]) -> Any:
        """Write through (the inner store's answer) or queue (the local view's answer)."""
        with self._lock:
            if self.flush() == 0:
                try:
                    result = w.apply(self.inner)
                except StoreUnavailable as e:
                    log.warning("store unavailable, buffering %s: %s", w.method, e)
                    self.outages += 1
                    self._next_try_s = self.clock.monotonic() + self.retry_s
                else:
                    self._apply_local(local)
                    return result
            if len(self._queue) >= self.max_buffer:
                raise BufferFull(
                    f"store unavailable and {len(self._queue)} writes buffered "
                    f"(max_buffer={self.max_buffer}); {w.method} refused"
                )
            # The local view fences too: a write it knows to be stale is refused now.
            result = self._apply_local(local, strict=True)
            w.queued_at_s = self.clock.monotonic()
            self._queue.append(w)
            return result

    def _apply_local(self, local: Callable[[], Any], *, strict: bool = False) -> Any:
        try:
            return local()
        except UnknownRequest:
            return None  # never read through us: the store will judge it on replay
        except StoreError:
            if strict:
                raise
            return None

    # -- RequestStore -------------------------------------------------------------------

    def put(self, request: Request) -> None:
        req = request.copy()
        self._write(QueuedWrite("put", (req,)), lambda: self._local.put(req))

    def put_many(self, requests: Sequence[Request]) -> None:
        batch = [r.copy() for r in requests]
        self._write(QueuedWrite("put_many", (batch,)), lambda: self._local.put_many(batch))

    def update_progress(
        self,
        r_id: str,
        *,
        lambda_f: LatLon,
        t_f_s: float,
        ind: int,
        status: RequestStatus,
        epoch: int,
    ) -> None:
        kw: dict[str, Any] = {
            "lambda_f": lambda_f,
            "t_f_s": t_f_s,
            "ind": ind,
            "status": status,
            "epoch": epoch,
        }
        self._write(
            QueuedWrite("update_progress", (r_id,), kw),
            lambda: self._local.update_progress(r_id, **kw),
        )

    def update_many(self, updates: Sequence[ProgressUpdate]) -> dict[str, StoreError]:
        batch = list(updates)

        def local() -> dict[str, StoreError]:
            # The local view only knows what was read through us: unknown rIDs are the store's call.
            refused = self._local.update_many(batch)
            return {k: e for k, e in refused.items() if not isinstance(e, UnknownRequest)}

        result = self._write(QueuedWrite("update_many", (batch,)), local)
        return result if isinstance(result, dict) else {}

    def reassign(self, r_ids: Sequence[str], *, new_c_id_p: str, epoch: int) -> None:
        ids = list(r_ids)
        self._write(
            QueuedWrite("reassign", (ids,), {"new_c_id_p": new_c_id_p, "epoch": epoch}),
            lambda: self._local.reassign(ids, new_c_id_p=new_c_id_p, epoch=epoch),
        )

    def reassign_many(
        self, moves: Mapping[str, Sequence[str]], *, epoch: int, from_c_id_p: str | None = None
    ) -> None:
        # Queued as one write: replayed as one batch, so it stays all-or-none.
        batch = {cd: list(ids) for cd, ids in moves.items()}
        self._write(
            QueuedWrite("reassign_many", (batch,), {"epoch": epoch, "from_c_id_p": from_c_id_p}),
            lambda: self._local.reassign_many(batch, epoch=epoch),
        )

    def get(self, r_id: str) -> Request | None:
        return self.get_many([r_id]).get(r_id)

    def get_many(self, r_ids: Sequence[str]) -> dict[str, Request]:
        """Read through (and remember what was read), or the local view in an outage."""
        with self._lock:
            if self.flush() == 0:
                try:
                    found = self.inner.get_many(r_ids)
                except StoreUnavailable:
                    pass
                else:
                    self._local.load(list(found.values()))
                    return found
            return self._local.get_many(r_ids)

    def list(
        self, *, c_id_p: str | None = None, statuses: Sequence[RequestStatus] | None = None
    ) -> list[Request]:
        with self._lock:
            if self.flush() == 0:
                try:
                    reqs = self.inner.list(c_id_p=c_id_p, statuses=statuses)
                except StoreUnavailable:
                    pass
                else:
                    self._local.load(reqs)
                    return reqs
            return self._local.list(c_id_p=c_id_p, statuses=statuses)

    def owned(
        self, *, c_id_p: str, statuses: Sequence[RequestStatus] | None = None
    ) -> builtins.list[Ownership]:
        with self._lock:
            if self.flush() == 0:
                try:
                    return self.inner.owned(c_id_p=c_id_p, statuses=statuses)
                except StoreUnavailable:
                    pass
            return self._local.owned(c_id_p=c_id_p, statuses=statuses)

    def close(self, *, drain_s: float = 0.0) -> None:
        """Close the inner store after trying to flush for up to ``drain_s``."""
        if drain_s > 0:
            self.drain(timeout_s=drain_s)
        if self._queue:
            log.error("closing with %d buffered writes not stored", len(self._queue))
        self.inner.close()
