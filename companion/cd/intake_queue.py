"""The route workers' queue in front of the coordinator's planner (the paper's Pending queue)."""

from __future__ import annotations

import collections
import queue
import threading
from typing import Any

STOP = object()  # the pipeline queues' stop token: one per worker, out only once the queue is empty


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
            if item is STOP:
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
        return STOP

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
