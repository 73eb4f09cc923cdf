"""The failover's store work on a thread of its own, so heartbeats never wait for the store.

A loss verdict is made on the heartbeat thread; what follows it (reading the lost CD's
requests, bin packing, the reassignment, telling the base station) and the periodic sweep
(warming the peers' ownership, moving what an evicted CD still owns) are store and network
calls that take seconds on a loaded replicated store. Run inline, they delayed the next beats
past the peers' timeouts: a slow store looked like a lost client. :class:`RecoveryWorker` runs
them in order on its own thread; the heartbeat thread only queues.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable

from companion.fleet.membership import CdLoss
from companion.fleet.recovery import RecoveryService
from missions.clock import Clock

log = logging.getLogger(__name__)
_POLL_WALL_S = 0.05  # the idle worker's shortest wait (and its wait on a virtual clock)
_MAX_WAIT_WALL_S = 1.0  # and its longest: a loss queued wakes it at once anyway


class RecoveryWorker:
    """Handles losses and sweeps every ``interval_s`` (clock seconds), in one thread.

    Parameters
    ----------
    recovery : the CD's ``RecoveryService`` (its ``handle`` and ``sweep``).
    clock : the fleet clock the sweep interval runs on.
    interval_s : the heartbeat interval; the sweep runs once per interval.
    after_loss : also run for each loss once it was handled (reporting it, callbacks).

    Before :meth:`start` (tests stepping the fleet by hand), :meth:`submit` handles at once.
    """

    def __init__(
        self,
        *,
        recovery: RecoveryService,
        clock: Clock,
        interval_s: float,
        after_loss: Callable[[CdLoss], None] | None = None,
    ) -> None:
        self.recovery = recovery
        self.clock = clock
        self.interval_s = interval_s
        self.after_loss = after_loss
        self.errors: list[str] = []
        self._queue: queue.Queue[CdLoss | None] = queue.Queue()  # None: stop
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def submit(self, loss: CdLoss) -> None:
        """Called on the heartbeat thread with each verdict: queue it (or handle it, unstarted)."""
        if self._thread is None:
            self._handle(loss)
        else:
            self._queue.put(loss)

    def _handle(self, loss: CdLoss) -> None:
        try:
            self.recovery.handle(loss)
            if self.after_loss is not None:
                self.after_loss(loss)
        except Exception as exc:  # keep the worker alive; the status shows what failed
            log.exception("recovery of %s failed", loss.cd_id)
            self.errors.append(f"{loss.cd_id}: {type(exc).__name__}: {exc}")

    def _loop(self) -> None:
        next_sweep = self.clock.monotonic()
        while not self._stop.is_set():
            try:
                loss = self._queue.get(timeout=self._wait_wall_s(next_sweep))
            except queue.Empty:
                pass
            else:
                if loss is not None:
                    self._handle(loss)
                continue  # losses first: a sweep may wait for the queue to drain
            if self.clock.monotonic() >= next_sweep:
                try:
                    self.recovery.sweep()
                except Exception as exc:
                    self.errors.append(f"sweep: {type(exc).__name__}: {exc}")
                next_sweep = self.clock.monotonic() + self.interval_s

    def _wait_wall_s(self, next_sweep: float) -> float:
        """Wall seconds to wait for a loss: until the next sweep is due, within the bounds.

        A fixed 50 ms poll woke every CD 20 times a second for nothing.
        """
        speedup = float(getattr(self.clock, "speedup", 0.0) or 0.0)
        if speedup <= 0:  # a virtual clock moves only when a test advances it
            return _POLL_WALL_S
        due_s = (next_sweep - self.clock.monotonic()) / speedup
        return min(_MAX_WAIT_WALL_S, max(_POLL_WALL_S, due_s))

    def start(self) -> RecoveryWorker:
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name="recovery", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._queue.put(None)  # wake the waiting worker
        if self._thread is not None:
            self._thread.join(timeout=5)
