"""The IoTDB store's reading of the owner log: who owns each request, cached per CD device.

:class:`OwnerLog` is the part of :class:`companion.store.iotdb.IoTDBRequestStore` that turns
owner-log rows (:mod:`companion.store.iotdb_rows`) into ownership: a lookup bounded by the
rIDs' creation times, incremental re-reads of CD devices from ``clock_skew_s`` behind their
newest row, and the fence a write checks before it lands (docs/datastore.md, "Fencing").
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

from companion.store.base import Request, StoreError
from companion.store.codec import id_wall_ms
from companion.store.iotdb_rows import (
    BULK,
    Owner,
    OwnerRow,
    expand_owner_row,
    reduce_owner_rows,
)
from companion.store.iotdb_session import query, time_ms


def _quote(s: str) -> str:
    return "'" + s.replace("'", "''") + "'"


def _in(col: str, values: Iterable[str]) -> str:
    return f"{col} IN ({', '.join(_quote(v) for v in sorted(set(values)))})"


def _ms(t_s: float) -> int:
    return round(t_s * 1000.0)


def _check_ids(r_ids: Iterable[str]) -> None:
    for r_id in r_ids:
        if "'" in r_id:
            raise StoreError(f"invalid rID {r_id!r}")


class OwnerLog:
    """Ownership read from the owner log, cached; a store mixes it in and calls
    :meth:`_init_owner_log` from its constructor."""

    _lock: threading.RLock

    def _init_owner_log(
        self, *, clock_skew_s: float, fresh_id_s: float, fence_max_age_s: float
    ) -> None:
        self._refresher: FenceRefresher | None = None
        self._owners: dict[str, Owner] = {}
        self.clock_skew_s = clock_skew_s
        self._skew_ms = round(clock_skew_s * 1000)
        self._fresh_ms = round(fresh_id_s * 1000)
        self.fence_max_age_s = fence_max_age_s
        # cd -> r_id -> {(writer, time_ms): row}, and each device's rows reduced.
        self._dev_rows: dict[str, dict[str, dict[tuple[str, int], OwnerRow]]] = {}
        self._dev_owners: dict[str, dict[str, Owner]] = {}
        self._dev_seen_ms: dict[str, int] = {}  # the newest row time seen in each CD's devices
        self._dev_read_s: dict[str, float] = {}  # monotonic time of the last read of each CD

    @staticmethod
    def _query(s: Any, sql: str) -> list[list[Any]]:
        return query(s, sql)

    # -- the owner log ------------------------------------------------------------------------

    _OWNER_COLS = "cd, r_id, epoch, c_id_p, kind, status, len_m, time, at_ms, writer, batch"

    def _owner_rows(
        self, s: Any, where: str, wanted: set[str] | None = None
    ) -> list[tuple[str, OwnerRow]]:
        """(writer, row) pairs; bulk rows come back expanded, one row per request."""
        out: list[tuple[str, OwnerRow]] = []
        for cd, r, e, c, k, st, ln, t, at, w, batch in self._query(
            s, f"SELECT {self._OWNER_COLS} FROM owner_log {where}"
        ):
            rows = expand_owner_row(
                str(cd),
                str(r),
                int(e),
                str(c),
                str(k),
                None if st is None else str(st),
                None if ln is None else float(ln),
                time_ms(t),
                None if at is None else int(at),
                batch,
                wanted,
            )
            out.extend((str(w), row) for row in rows)
        return out

    def _remember(self, owners: Mapping[str, Owner]) -> None:
        """Merge read ownership into the cache (a newer epoch wins; a marker keeps what is known)."""
        for r_id, o in owners.items():
            old = self._owners.get(r_id)
            if old is not None:
                o.cds = o.cds | old.cds
                if old.t0_ms is not None and (o.t0_ms is None or old.t0_ms < o.t0_ms):
                    o.t0_ms = old.t0_ms
            if (
                old is None
                or o.epoch > old.epoch
                or (o.epoch == old.epoch and o.status is not None)
            ):
                if o.status is None and old is not None:
                    o.status, o.len_m = old.status, old.len_m
                self._owners[r_id] = o
            else:
                old.cds, old.t0_ms = o.cds, o.t0_ms

    def _owners_of(self, s: Any, r_ids: Iterable[str] | None) -> dict[str, Owner]:
        """Authoritative ownership of ``r_ids`` (None: every request); refreshes the cache.

        The lookup reads the owner log from the oldest rID's creation time (less the skew);
        only rIDs that carry no time (not UUIDv7) make it read the whole log.
        """
        if r_ids is None:
            rows = self._owner_rows(s, "")
        else:
            wanted = set(r_ids)
            if not wanted:
                return {}
            _check_ids(wanted)
            born = [id_wall_ms(r) for r in wanted]
            since = (
                ""
                if None in born
                else f"time >= {min(b for b in born if b is not None) - self._skew_ms} AND "
            )
            where = f"WHERE {since}({_in('r_id', wanted)} OR r_id = '{BULK}')"
            rows = self._owner_rows(s, where, wanted)
        owners = reduce_owner_rows(row for _, row in rows)
        self._remember(owners)
        return owners

    def _scan_devices(
        self, s: Any, cds: Iterable[str], max_age_s: float = 0.0
    ) -> dict[str, dict[str, Owner]]:
        """The owner log of some CDs' devices, reduced per CD: what each owns or lost, and when.

        Rows are cached per CD, so a device read before is re-read only from ``clock_skew_s``
        behind its newest row (one query for all of ``cds``).
        """
        cds = sorted(set(cds))
        if not cds:
            return {}
        _check_ids(cds)
        now_s = time.monotonic()
        stale = [cd for cd in cds if now_s - self._dev_read_s.get(cd, float("-inf")) > max_age_s]
        where = self._scan_where(stale)
        rows = self._owner_rows(s, where) if where else []
        return self._scan_merge(cds, stale, rows, now_s)

    def _scan_where(self, stale: Sequence[str]) -> str:
        """The owner-log filter that re-reads ``stale`` CDs' devices ('' for none)."""
        known = [cd for cd in stale if cd in self._dev_rows]
        fresh = [cd for cd in stale if cd not in self._dev_rows]
        clauses = []
        if fresh:
            clauses.append(_in("cd", fresh))
        if known:
            since = min(self._dev_seen_ms[cd] for cd in known) - self._skew_ms
            clauses.append(f"({_in('cd', known)} AND time >= {since})")
        return "WHERE " + " OR ".join(clauses) if clauses else ""

    def _scan_merge(
        self,
        cds: Sequence[str],
        stale: Sequence[str],
        rows: Sequence[tuple[str, OwnerRow]],
        read_at_s: float,
    ) -> dict[str, dict[str, Owner]]:
        """Merge re-read rows into the device cache (idempotent); ``stale`` were read at
        ``read_at_s`` (monotonic, when the query started)."""
        touched: dict[str, set[str]] = {}
        for writer, row in rows:
            dev = self._dev_rows.setdefault(row.cd, {}).setdefault(row.r_id, {})
            key = (writer, row.time_ms)
            if dev.get(key) != row:
                dev[key] = row
                touched.setdefault(row.cd, set()).add(row.r_id)
            # Rows written ahead of the clock (a move's) must not push the re-read window past
            # rows still in flight: the window follows this client's clock too.
            self._dev_seen_ms[row.cd] = max(
                self._dev_seen_ms.get(row.cd, 0), min(row.time_ms, _ms(time.time()))
            )
        for cd in stale:
            self._dev_read_s[cd] = max(self._dev_read_s.get(cd, float("-inf")), read_at_s)
        out = {}
        for cd in cds:
            self._dev_rows.setdefault(cd, {})
            self._dev_seen_ms.setdefault(cd, 0)
            owners = self._dev_owners.setdefault(cd, {})
            # Re-reduce only the requests with new rows: the rest of the device is unchanged.
            ids = touched.get(cd, set())
            changed = reduce_owner_rows(
                r for r_id in ids for r in self._dev_rows[cd][r_id].values()
            )
            owners.update(changed)
            self._remember(changed)
            out[cd] = owners
        return out

    def _device_owners(self, s: Any, cd: str, max_age_s: float = 0.0) -> dict[str, Owner]:
        return self._scan_devices(s, [cd], max_age_s)[cd]

    def _fence(self, s: Any, r_ids: Sequence[str], *, first_put: bool = False) -> dict[str, Owner]:
        """Current ownership of ``r_ids`` for a fenced write: the cache, checked for moves.

        Only a put (``first_put``) may skip the lookup of a newborn rID: an update of one this
        client never saw must read it, or it would miss another client's put and move.
        """
        cached = [r for r in r_ids if r in self._owners]
        cds = {self._owners[r].c_id_p for r in cached}
        max_age_s = self.fence_max_age_s
        if self._refresher is not None:
            # The refresher re-reads these devices in the background; read them here only if
            # it fell behind (a loaded cluster): the write does not wait on the query.
            self._refresher.want(cds)
            max_age_s = self._refresher.hard_age_s
        self._scan_devices(s, cds, max_age_s)
        misses = [
            r for r in r_ids if r not in self._owners and not (first_put and self._newborn(r))
        ]
        if misses:
            self._owners_of(s, misses)
        return {r: self._owners[r] for r in r_ids if r in self._owners}

    def _newborn(self, r_id: str) -> bool:
        """An rID created less than ``fresh_id_s`` ago that this client never saw.

        Its first put needs no lookup: nobody can have moved it yet (a move follows a loss
        verdict, seconds after the owner's first put). Were it moved all the same, the put's
        rows would be of an older epoch written after the move: invisible, as any late write.
        """
        born = id_wall_ms(r_id)
        return born is not None and 0 <= _ms(time.time()) - born < self._fresh_ms

    def _check_born(self, reqs: Sequence[Request]) -> None:
        """Refuse an rID whose creation time is ahead of this clock (minted on a fast clock).

        Lookups read a request's rows from ``clock_skew_s`` before that time; rows stamped
        earlier (now, on this clock) would never be found. Half the skew is allowed here, the
        other half is left for the writers after this one.
        """
        now = _ms(time.time())
        for r in reqs:
            born = id_wall_ms(r.r_id)
            if born is not None and born - now > self._skew_ms // 2:
                raise StoreError(
                    f"rID {r.r_id} carries a creation time {(born - now) / 1000:.1f} s ahead "
                    f"of this store's clock (more than clock_skew_s/2 = {self.clock_skew_s / 2} "
                    "s): a lookup bounded by it would miss the request's rows; mint rIDs with "
                    "Request.new_id on the real clock"
                )


class FenceRefresher:
    """Keeps the owner devices a store's fenced writes check fresh, from a thread of its own.

    A fenced write (``put_many``, ``update_many``) re-reads its owners' devices when its read
    is older than ``fence_max_age_s``. On a loaded replicated cluster that query took about
    70 % of a write pair (0.8 of 1.2 s; the intake wrote twice then). Here a thread re-reads every
    device a write wanted in the last ``keep_s``, every ``period_s``, on its own session
    (``run``), and merges under the store's lock; a write reads inline only when the last
    read is older than ``hard_age_s``. Safe by the reader rule (docs/datastore.md): a write
    that misses a move is a late write, invisible; it learns ``StaleOwner`` a little later.
    """

    def __init__(
        self,
        *,
        log: OwnerLog,
        run: Callable[[Callable[[Any], list[tuple[str, OwnerRow]]]], list[tuple[str, OwnerRow]]],
        period_s: float,
        hard_age_s: float,
        keep_s: float = 30.0,
    ) -> None:
        if not 0 < period_s < hard_age_s:
            raise StoreError(f"need 0 < period_s < hard_age_s, got {period_s}, {hard_age_s}")
        self.log = log
        self.run = run
        self.period_s = period_s
        self.hard_age_s = hard_age_s
        self.keep_s = keep_s
        self.reads = 0
        self.errors = 0
        self._wanted: dict[str, float] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def want(self, cds: Iterable[str]) -> None:
        now = time.monotonic()
        with self._lock:
            for cd in cds:
                self._wanted[cd] = now
            if self._thread is None and self._wanted:
                self._thread = threading.Thread(
                    target=self._loop, name="iotdb-fence-refresh", daemon=True
                )
                self._thread.start()

    def refresh_once(self) -> None:
        """One re-read of the wanted devices (what the thread does every ``period_s``)."""
        now = time.monotonic()
        with self._lock:
            for cd in [c for c, t in self._wanted.items() if now - t > self.keep_s]:
                del self._wanted[cd]
            cds = sorted(self._wanted)
        if not cds:
            return
        with self.log._lock:
            where = self.log._scan_where(cds)
        rows = self.run(lambda s: self.log._owner_rows(s, where)) if where else []
        with self.log._lock:
            self.log._scan_merge(cds, cds, rows, now)
        self.reads += 1

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self.refresh_once()
            except StoreError:
                self.errors += 1  # the writes read inline after hard_age_s meanwhile

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
