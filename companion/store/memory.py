"""An in-process dict store: a test/dev backend and the local view of ``BufferedStore``.

Not durable and not shared between processes; the emulation's default is SQLite.
"""

from __future__ import annotations

import builtins
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from companion.store.base import (
    LatLon,
    Ownership,
    ProgressUpdate,
    Request,
    RequestStatus,
    StoreError,
    UnknownRequest,
    ZoneChange,
)
from companion.store.codec import (
    check_progress,
    check_put,
    check_status,
    flatten_moves,
    reassign_action,
    validate,
)


@dataclass(frozen=True)
class ProgressRow:
    """One appended location update (the history every backend keeps)."""

    r_id: str
    epoch: int
    t_f_s: float
    lambda_f: LatLon
    ind: int
    status: RequestStatus


class MemoryRequestStore:
    """Thread-safe dict of the current requests plus the list of progress rows."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._requests: dict[str, Request] = {}
        self._history: dict[tuple[str, int, float], ProgressRow] = {}
        self._zones: dict[str, ZoneChange] = {}

    def put_zone_change(self, change: ZoneChange) -> None:
        with self._lock:
            self._zones.pop(change.key, None)  # the newest last
            self._zones[change.key] = change

    def zone_changes(self) -> builtins.list[ZoneChange]:
        with self._lock:
            return sorted(self._zones.values(), key=lambda c: c.t_wall_s)

    def put(self, request: Request) -> None:
        validate(request)
        with self._lock:
            old = self._requests.get(request.r_id)
            check_put(old.epoch if old else None, request)
            self._requests[request.r_id] = request.copy()

    def put_many(self, requests: Sequence[Request]) -> None:
        for r in requests:
            validate(r)
        with self._lock:
            for r in requests:
                old = self._requests.get(r.r_id)
                check_put(old.epoch if old else None, r)
            for r in requests:
                self._requests[r.r_id] = r.copy()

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
        status = check_status(status)
        with self._lock:
            req = self._requests.get(r_id)
            if req is None:
                raise UnknownRequest(r_id)
            check_progress(r_id, req.epoch, epoch)
            point = (float(lambda_f[0]), float(lambda_f[1]))
            if req.t_f_s is None or float(t_f_s) >= req.t_f_s:  # an older update is history only
                self._requests[r_id] = req.copy(
                    lambda_f=point, t_f_s=float(t_f_s), ind=int(ind), status=status
                )
            row = ProgressRow(r_id, epoch, float(t_f_s), point, int(ind), status)
            # Keyed like the durable backends: a replayed update replaces itself.
            self._history[(r_id, epoch, row.t_f_s)] = row

    def update_many(self, updates: Sequence[ProgressUpdate]) -> dict[str, StoreError]:
        refused: dict[str, StoreError] = {}
        for u in updates:
            try:
                self.update_progress(
                    u.r_id,
                    lambda_f=u.lambda_f,
                    t_f_s=u.t_f_s,
                    ind=u.ind,
                    status=u.status,
                    epoch=u.epoch,
                )
            except StoreError as e:
                refused[u.r_id] = e
        return refused

    def reassign(self, r_ids: Sequence[str], *, new_c_id_p: str, epoch: int) -> None:
        self.reassign_many({new_c_id_p: r_ids}, epoch=epoch)

    def reassign_many(
        self, moves: Mapping[str, Sequence[str]], *, epoch: int, from_c_id_p: str | None = None
    ) -> None:
        targets = flatten_moves(moves)
        with self._lock:
            todo = []
            for r_id, cd in targets.items():
                req = self._requests.get(r_id)
                if req is None:
                    raise UnknownRequest(r_id)
                if reassign_action(r_id, req.epoch, req.c_id_p, new_c_id_p=cd, epoch=epoch):
                    todo.append((req, cd))
            for req, cd in todo:
                self._requests[req.r_id] = req.copy(c_id_p=cd, epoch=epoch)

    def get(self, r_id: str) -> Request | None:
        return self.get_many([r_id]).get(r_id)

    def get_many(self, r_ids: Sequence[str]) -> dict[str, Request]:
        with self._lock:
            return {r: self._requests[r].copy() for r in r_ids if r in self._requests}

    def list(
        self, *, c_id_p: str | None = None, statuses: Sequence[RequestStatus] | None = None
    ) -> list[Request]:
        wanted = set(statuses) if statuses is not None else None
        with self._lock:
            return sorted(
                (
                    r.copy()
                    for r in self._requests.values()
                    if (c_id_p is None or r.c_id_p == c_id_p)
                    and (wanted is None or r.status in wanted)
                ),
                key=lambda r: (r.t_d_s, r.r_id),
            )

    def owned(
        self, *, c_id_p: str, statuses: Sequence[RequestStatus] | None = None
    ) -> builtins.list[Ownership]:
        return sorted(
            (
                Ownership(r.r_id, r.c_id_p, r.epoch, r.status, r.len_m)
                for r in self.list(c_id_p=c_id_p, statuses=statuses)
            ),
            key=lambda o: o.r_id,
        )

    def load(self, requests: Sequence[Request]) -> None:
        """Overwrite with states read from an authoritative store (no fencing checks)."""
        with self._lock:
            for r in requests:
                self._requests[r.r_id] = r.copy()

    def history(self, r_id: str) -> builtins.list[ProgressRow]:
        """Every location update of ``r_id``, oldest first."""
        with self._lock:
            return sorted(
                (h for h in self._history.values() if h.r_id == r_id),
                key=lambda h: (h.epoch, h.t_f_s),
            )

    def close(self) -> None:
        pass
