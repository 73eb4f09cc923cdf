"""Group commit for a coordinator's store session: concurrent puts share one ``put_many``.

On a replicated store every statement costs a round of consensus, so one request per
statement caps a CD at a few dozen writes a second. :class:`GroupWriter` lets whichever
caller finds the store idle write everything queued meanwhile in one batch (leader and
followers, no extra thread): the puts of concurrent ``SubmitRequest`` calls,
and the route workers' output, each land in a handful of statements.

Rules kept from the one-at-a-time writer:

* a put is retried while the store is unreachable (``StoreUnavailable``), under one
  ``RetryPolicy`` on the injected clock, so an accepted request is never dropped;
  ``BufferedStore`` below usually absorbs outages first. Any other ``StoreError`` (a bad
  request, a closed store) is final and goes back to the caller at once;
* ``StaleOwner`` is final for the request it names (it was moved): the batch is split so
  the other requests still land, and the caller is told which one was refused.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from companion.store.base import Request, RequestStore, StaleOwner, StoreError, StoreUnavailable
from companion.store.retry import RetryPolicy, retrying
from missions.clock import Clock, SystemClock

# Until the store answers again or the CD stops: an accepted request is never dropped.
WRITER_RETRY = RetryPolicy(budget_s=math.inf, first_delay_s=0.05, max_delay_s=2.0)

log = logging.getLogger(__name__)


@dataclass(eq=False)
class _Slot:
    req: Request
    done: threading.Event = field(default_factory=threading.Event)
    error: StoreError | None = None


class GroupWriter:
    """Puts through one store session, batched.

    Parameters
    ----------
    store : the session (the coordinator's writer ``store``).
    max_batch : requests per ``put_many`` at most.
    on_retry : called with (error, delay_s) before each retry of a failed write.
    stopping : when it returns True a failed write is given up (its error raised) instead of
        retried, so a stopping CD does not hang on a dead store.
    clock, retry : the pacing of retries (default: the real clock, ``WRITER_RETRY``).
    """

    def __init__(
        self,
        store: RequestStore,
        *,
        max_batch: int = 100,
        on_retry: Callable[[StoreError, float], None] | None = None,
        stopping: Callable[[], bool] = lambda: False,
        clock: Clock | None = None,
        retry: RetryPolicy = WRITER_RETRY,
    ) -> None:
        if max_batch < 1:
            raise ValueError(f"max_batch must be >= 1, got {max_batch}")
        self.store = store
        self.max_batch = max_batch
        self.on_retry = on_retry
        self.stopping = stopping
        self.clock: Clock = clock if clock is not None else SystemClock()
        self.retry = retry
        self.batches = 0
        self._cv = threading.Condition()
        self._queue: list[_Slot] = []
        self._flushing = False

    def put(self, req: Request) -> None:
        """Store ``req`` (with whatever else is queued); raises StaleOwner if it was moved."""
        err = self.put_all([req])[0]
        if err is not None:
            raise err

    def put_all(self, reqs: Sequence[Request]) -> list[StoreError | None]:
        """Store every request; per request None, or the error that refused it for good."""
        slots = [_Slot(r) for r in reqs]
        with self._cv:
            self._queue.extend(slots)
        while True:
            with self._cv:
                while self._flushing and not all(s.done.is_set() for s in slots):
                    self._cv.wait()
                if all(s.done.is_set() for s in slots):
                    return [s.error for s in slots]
                self._flushing = True
                batch: list[_Slot] = []
                seen: set[str] = set()
                rest: list[_Slot] = []
                for s in self._queue:
                    # One rID twice would be refused by put_many: the second waits its turn.
                    if len(batch) < self.max_batch and s.req.r_id not in seen:
                        batch.append(s)
                        seen.add(s.req.r_id)
                    else:
                        rest.append(s)
                self._queue = rest
            try:
                self._flush(batch)
            finally:
                with self._cv:
                    self._flushing = False
                    self._cv.notify_all()

    def _flush(self, batch: list[_Slot]) -> None:
        try:
            self._retrying(lambda: self.store.put_many([s.req for s in batch]))
        except StaleOwner:
            # put_many is all or none: find the moved ones one by one, store the rest.
            for s in batch:
                try:
                    self._retrying(lambda s=s: self.store.put(s.req))  # type: ignore[misc]
                except StoreError as exc:
                    s.error = exc
        except StoreError as exc:  # given up while stopping
            for s in batch:
                s.error = exc
        self.batches += 1
        for s in batch:
            s.done.set()

    def _retrying(self, write: Callable[[], None]) -> None:
        def on_retry(exc: BaseException, delay_s: float) -> None:
            if self.on_retry is not None and isinstance(exc, StoreError):
                self.on_retry(exc, delay_s)

        retrying(
            write,
            policy=self.retry,
            clock=self.clock,
            retry_on=(StoreUnavailable,),
            on_retry=on_retry,
            should_stop=self.stopping,
        )
