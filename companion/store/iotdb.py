"""Apache IoTDB backend (table model, server >= 2.0) through the ``apache-iotdb`` client.

The schema is in :mod:`companion.store.iotdb_rows`: three logs tagged by ``(cd, writer)``, so
writing a new request creates no device and no timeseries, and the schema is created once per
database. Every batch is a few tablets (``put_many``: doc + owner; ``update_many``: progress,
plus owner when a status changed; ``reassign_many``: one owner tablet of bulk rows).

Reads are bounded. Ownership comes from the owner log: a CD's devices, re-read incrementally
from ``clock_skew_s`` behind the newest row seen, or a lookup from the rID's creation time (a
UUIDv7 carries it). A request's state reads only the devices of the CDs that held it, from the
first time it was written. A partitioned old owner's late write never becomes the state: rows of
an epoch written after the move out of it are skipped (docs/datastore.md has the race analysis).
Reading the owner log into ownership is :mod:`companion.store.iotdb_owners`; the connection is
:mod:`companion.store.iotdb_session`.
"""

from __future__ import annotations

import builtins
import json
import logging
import re
import threading
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

from companion.store.base import (
    LatLon,
    Ownership,
    ProgressUpdate,
    Request,
    RequestStatus,
    StoreError,
    StoreUnavailable,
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
from companion.store.iotdb_owners import FenceRefresher, OwnerLog, _check_ids, _in, _ms
from companion.store.iotdb_rows import (
    BULK,
    CARRY,
    MOVED,
    OWN,
    PROGRESS_FIELDS,
    TABLES,
    DataRow,
    Owner,
    OwnerRow,
    doc_values,
    history_rows,
    pick_doc,
    pick_progress,
    reduce_owner_rows,
    request_from_doc,
)
from companion.store.iotdb_session import (
    IoTDBSessions,
    Row,
    insert,
    time_ms,
)
from companion.store.iotdb_zones import ensure_zone_table, insert_zone_change, read_zone_changes
from companion.store.memory import ProgressRow
from companion.store.retry import RetryPolicy
from missions.clock import Clock, SystemClock

__all__ = ["PROGRESS_FIELDS", "IoTDBRequestStore", "Owner", "OwnerRow", "reduce_owner_rows"]

log = logging.getLogger(__name__)
T = TypeVar("T")

# With the background fence a write reads its owners' devices inline only past this many
# fence_max_age_s (the refresher fell behind).
FENCE_HARD_FACTOR = 5.0
DATA_ROWS_PER_QUERY = 200  # rIDs per doc/progress query (see _data_rows)
# reassign_many reuses a read of the hinted device this recent instead of reading it again.
_FENCE_REUSE_S = 0.25
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class IoTDBRequestStore(OwnerLog):
    """``RequestStore`` on an IoTDB cluster; fails over between ``node_urls``.

    Parameters
    ----------
    node_urls : ``["127.0.0.1:6667", ...]``, any DataNodes of one cluster.
    user, password : IoTDB credentials.
    database : created if missing (its replication is the cluster's default).
    retry_s : how long one operation keeps retrying transport failures (a DataNode gone, a
        region leader being elected) before it raises ``StoreUnavailable``; the budget of
        ``retry`` when that is not given.
    retry : the backoff (``companion.store.retry.RetryPolicy``), on ``clock``.
    clock : paces the retries (``missions.clock``; default the real clock).
    connect_timeout_s : the client's socket timeout, for connecting and for every call
        (apache-iotdb uses one value for both): keep it above the slowest statement
        (creating the database on a fresh node takes about a second).
    lazy : do not connect in the constructor (the first operation does).
    clock_skew_s : how far writers' clocks (and an insert in flight) may lag this one: a
        device of the owner log is re-read from this far behind the newest row seen, and a
        request is looked up from this far before its rID's creation time.
    fresh_id_s : the first put of an rID younger than this skips the ownership lookup
        (see ``_newborn``); 0 looks every rID up.
    fence_max_age_s : a fenced write reuses this client's read of the owner's devices when it
        is at most this old (monotonic s). 0 (the contract): every batch re-reads. A coordinator
        takes ~1 s: a move then raises ``StaleOwner`` up to that much later, and what the old
        owner writes meanwhile is a late write, invisible to every reader.
    background_fence : with ``fence_max_age_s`` > 0, a thread re-reads the devices the writes
        check every ``fence_max_age_s`` on its own session (``iotdb_owners.FenceRefresher``),
        so a write reads inline only when that read is ``FENCE_HARD_FACTOR`` times older.

    Notes
    -----
    Each instance writes under its own ``writer`` tag, so row times (this instance's clock,
    strictly increasing) never collide with another writer's. It caches the owner-log rows it
    read and the ownership it read or wrote. Before a fenced write it re-reads the newest
    rows of the cached owners' devices (one small query per batch), so a move by anyone is
    seen. Only transport errors are retried; a bug raises at once.
    """

    def __init__(
        self,
        node_urls: Sequence[str],
        *,
        user: str = "root",
        password: str = "root",
        database: str = "aeroresq",
        retry_s: float = 20.0,
        retry: RetryPolicy | None = None,
        clock: Clock | None = None,
        connect_timeout_s: float = 3.0,
        lazy: bool = False,
        clock_skew_s: float = 5.0,
        fresh_id_s: float = 1.0,
        fence_max_age_s: float = 0.0,
        background_fence: bool = True,
    ) -> None:
        if not node_urls:
            raise StoreError("IoTDB store needs at least one node URL")
        for url in node_urls:
            host, _, port = url.rpartition(":")
            if not host or not port.isdigit():
                raise StoreError(f"bad IoTDB node URL {url!r}: expected host:port")
        if not _IDENT.match(database):
            raise StoreError(f"bad IoTDB database name {database!r}")
        self.node_urls = list(node_urls)
        self.database = database
        self.retry = retry if retry is not None else RetryPolicy(budget_s=retry_s)
        self.retry_s = self.retry.budget_s
        self.clock: Clock = clock if clock is not None else SystemClock()
        self._lock = threading.RLock()

        def sessions() -> IoTDBSessions:  # the writer's, and the background fence's own
            return IoTDBSessions(
                self.node_urls,
                user=user,
                password=password,
                database=database,
                retry=self.retry,
                clock=self.clock,
                connect_timeout_ms=int(connect_timeout_s * 1000),
            )

        self._db = sessions()
        self._last_ms = 0
        self._batch_ms = 0
        self.writer = uuid.uuid4().hex[:12]
        self._init_owner_log(
            clock_skew_s=clock_skew_s, fresh_id_s=fresh_id_s, fence_max_age_s=fence_max_age_s
        )
        if fence_max_age_s > 0 and background_fence:
            side = sessions()
            self._fence_db = side
            self._refresher = FenceRefresher(
                log=self,
                run=side.run,
                period_s=fence_max_age_s,
                hard_age_s=FENCE_HARD_FACTOR * fence_max_age_s,
            )
        self._closed = False
        if not lazy:
            self._run(lambda s: None)

    # -- the connection (companion.store.iotdb_session) --------------------------------------

    def _run(self, op: Callable[[Any], T]) -> T:
        with self._lock:
            if self._closed:
                raise StoreError("IoTDB store is closed")
            return self._db.run(op)

    @staticmethod
    def _insert(s: Any, table: str, rows: list[Row]) -> None:
        insert(s, table, rows)

    def _next_ms(self) -> int:
        self._last_ms = max(_ms(time.time()), self._last_ms + 1)
        return self._last_ms

    def _batch_times(self, n: int) -> list[int]:
        """``n`` distinct times for a move's rows, under their own writer tag.

        They may run ahead of the clock (a move's rows rank below the owner's own rows, so
        their times order nothing), which keeps them inside every reader's re-read window.
        """
        start = max(_ms(time.time()), self._batch_ms + 1)
        self._batch_ms = start + n - 1
        return list(range(start, start + n))

    def _own_row(self, r_id: str, cd: str, epoch: int, status: RequestStatus, len_m: float) -> Row:
        return (
            cd,
            self.writer,
            self._next_ms(),
            [r_id, int(epoch), cd, OWN, status.value, float(len_m), None, None],
        )

    # -- request state ------------------------------------------------------------------------

    def _data_rows(
        self, s: Any, table: str, owners: Sequence[Owner], since_ms: int | None
    ) -> dict[str, list[DataRow]]:
        """Rows of ``owners``' requests in ``table``: their CDs' devices only, from ``since_ms``."""
        fields = TABLES[table]
        cds = {c for o in owners for c in o.cds}
        conds = []
        if cds and all(o.cds for o in owners):
            conds.append(_in("cd", cds))
        if since_ms is not None:
            conds.append(f"time >= {since_ms}")
        names = [n for n, _ in fields]
        out: dict[str, list[DataRow]] = {}
        # A few hundred rIDs a query: the server sends a result in frames the client caps at
        # 16 MB whatever the fetch size, and 1,000 docs with long routes passed that.
        r_ids = [o.r_id for o in owners]
        for k in range(0, len(r_ids), DATA_ROWS_PER_QUERY):
            where = " AND ".join([*conds, _in("r_id", r_ids[k : k + DATA_ROWS_PER_QUERY])])
            for row in self._query(
                s, f"SELECT time, {', '.join(names)} FROM {table} WHERE {where}"
            ):
                vals = dict(zip(names, row[1:], strict=True))
                r_id = str(vals["r_id"])
                out.setdefault(r_id, []).append(
                    DataRow(r_id, int(vals["epoch"]), time_ms(row[0]), vals)
                )
        return out

    def _states(self, s: Any, owners: Mapping[str, Owner]) -> dict[str, Request]:
        """Current state of the requests ``owners`` names."""
        if not owners:
            return {}
        os_ = list(owners.values())
        t0s = [o.t0_ms for o in os_]
        since = None if None in t0s else min(t for t in t0s if t is not None) - self._skew_ms
        docs = self._data_rows(s, "doc_log", os_, since)
        picked = {o.r_id: d for o in os_ if (d := pick_doc(o, docs.get(o.r_id, []))) is not None}
        if not picked:
            return {}
        with_doc = [owners[r] for r in picked]
        since_p = min(d.time_ms for d in picked.values()) - self._skew_ms
        updates = self._data_rows(s, "progress_log", with_doc, since_p)
        out = {}
        for r_id, d in picked.items():
            o = owners[r_id]
            vals = dict(d.values)
            p = pick_progress(o, d, updates.get(r_id, []))
            if p is not None:
                vals |= {k: v for k, v in p.values.items() if k not in ("r_id", "epoch")}
            out[r_id] = request_from_doc(r_id, o.epoch, o.c_id_p, vals)
        return out

    # -- RequestStore -----------------------------------------------------------------------

    def put(self, request: Request) -> None:
        self.put_many([request])

    def put_many(self, requests: Sequence[Request]) -> None:
        """One fence read for the batch, then a doc tablet and an owner tablet."""
        for r in requests:
            validate(r)
        reqs = [r.copy() for r in requests]
        if not reqs:
            return
        if len({r.r_id for r in reqs}) != len(reqs):
            raise StoreError("put_many: an rID appears twice in the batch")
        _check_ids(r.r_id for r in reqs)
        self._check_born(reqs)

        def op(s: Any) -> None:
            owners = self._fence(s, [r.r_id for r in reqs], first_put=True)
            for r in reqs:
                cur = owners.get(r.r_id)
                check_put(cur.epoch if cur is not None else None, r)
            docs: list[Row] = []
            own: list[Row] = []
            fresh: dict[str, Owner] = {}
            for req in reqs:
                cur = owners.get(req.r_id)
                now = self._next_ms()
                docs.append((req.c_id_p, self.writer, now, doc_values(req)))
                own.append(self._own_row(req.r_id, req.c_id_p, req.epoch, req.status, req.len_m))
                moves = dict(cur.moves_ms) if cur is not None else {}
                if cur is not None and (cur.c_id_p != req.c_id_p or cur.epoch != req.epoch):
                    # A put that changes the owner is a move: mark it in the old owner's device.
                    marker = [req.r_id, int(req.epoch), req.c_id_p, MOVED, None, None, now, None]
                    own.append((cur.c_id_p, self.writer, self._next_ms(), marker))
                    if req.epoch > cur.epoch:
                        moves[req.epoch] = now
                fresh[req.r_id] = Owner(
                    req.r_id,
                    req.c_id_p,
                    req.epoch,
                    req.status,
                    req.len_m,
                    moves,
                    now if cur is None or cur.t0_ms is None else min(cur.t0_ms, now),
                    frozenset({req.c_id_p}) | (cur.cds if cur is not None else frozenset()),
                )
            # Doc and owner at once: a request is visible once both have landed.
            self._db.insert_both(s, ("doc_log", docs), ("owner_log", own))
            self._owners.update(fresh)

        self._run(op)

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
        refused = self.update_many([ProgressUpdate(r_id, lambda_f, t_f_s, ind, status, epoch)])
        if r_id in refused:
            raise refused[r_id]

    def update_many(self, updates: Sequence[ProgressUpdate]) -> dict[str, StoreError]:
        """One fence read for the batch, one progress tablet, one owner tablet if a status changed."""
        batch = [(u, check_status(u.status)) for u in updates]
        if not batch:
            return {}
        _check_ids(u.r_id for u, _ in batch)

        def op(s: Any) -> dict[str, StoreError]:
            owners = self._fence(s, sorted({u.r_id for u, _ in batch}))
            refused: dict[str, StoreError] = {}
            rows: list[Row] = []
            own_rows: list[Row] = []
            changed: list[tuple[Owner, RequestStatus]] = []
            for u, status in batch:
                o = owners.get(u.r_id)
                try:
                    if o is None:
                        raise UnknownRequest(u.r_id)
                    check_progress(u.r_id, o.epoch, u.epoch)
                except StoreError as e:
                    refused[u.r_id] = e
                    continue
                vals = [
                    u.r_id,
                    int(u.epoch),
                    float(u.lambda_f[0]),
                    float(u.lambda_f[1]),
                    float(u.t_f_s),
                    int(u.ind),
                    status.value,
                ]
                rows.append((o.c_id_p, self.writer, self._next_ms(), vals))
                if status is not o.status:
                    own_rows.append(self._own_row(u.r_id, o.c_id_p, o.epoch, status, o.len_m))
                    changed.append((o, status))
            self._insert(s, "progress_log", rows)
            self._insert(s, "owner_log", own_rows)
            for o, status in changed:
                o.status = status
            for o in owners.values():
                o.cds = o.cds | {o.c_id_p}
            return refused

        return self._run(op)

    def reassign(self, r_ids: Sequence[str], *, new_c_id_p: str, epoch: int) -> None:
        self.reassign_many({new_c_id_p: r_ids}, epoch=epoch)

    def reassign_many(
        self, moves: Mapping[str, Sequence[str]], *, epoch: int, from_c_id_p: str | None = None
    ) -> None:
        """One fence read (the lost CD's devices with ``from_c_id_p``), then one owner tablet.

        Nothing is copied: the new owner's rows go to its own devices from its first write
        on, and readers carry the state over from the CDs the carry row names.
        """
        targets = flatten_moves(moves)
        if not targets:
            return
        _check_ids(targets)

        def op(s: Any) -> None:
            cur: dict[str, Owner] = {}
            if from_c_id_p is not None:
                # A read of the lost CD's devices from the last instant (the failover's own
                # listing) is fresh enough: a competing move can only carry a higher epoch,
                # and readers take the highest, so skipping the re-read cannot undo it.
                cur = {
                    r: o
                    for r, o in self._device_owners(s, from_c_id_p, _FENCE_REUSE_S).items()
                    if r in targets and o.c_id_p == from_c_id_p
                }
            rest = [r for r in targets if r not in cur]
            if rest:
                cur |= self._owners_of(s, rest)
            moved = []
            for r_id, cd in targets.items():
                o = cur.get(r_id)
                if o is None:
                    raise UnknownRequest(r_id)
                if reassign_action(r_id, o.epoch, o.c_id_p, new_c_id_p=cd, epoch=epoch):
                    moved.append((o, cd))
            # One bulk row per new owner (carry) and per old owner (moved markers).
            carry: dict[str, list[list[Any]]] = {}
            marks: dict[str, list[list[Any]]] = {}
            for o, cd in moved:
                carry.setdefault(cd, []).append(
                    [
                        o.r_id,
                        None if o.status is None else o.status.value,
                        float(o.len_m),
                        o.t0_ms,
                        sorted(o.cds | {o.c_id_p}),
                    ]
                )
                if o.c_id_p != cd:
                    marks.setdefault(o.c_id_p, []).append([o.r_id, cd])
            at_ms = _ms(time.time())
            times = iter(self._batch_times(len(carry) + len(marks)))
            w = self.writer + "-m"
            rows: list[Row] = [
                (
                    cd,
                    w,
                    next(times),
                    [BULK, int(epoch), cd, CARRY, None, None, at_ms, json.dumps(items)],
                )
                for cd, items in sorted(carry.items())
            ]
            rows += [
                (
                    cd,
                    w,
                    next(times),
                    [BULK, int(epoch), BULK, MOVED, None, None, at_ms, json.dumps(items)],
                )
                for cd, items in sorted(marks.items())
            ]
            self._insert(s, "owner_log", rows)
            for o, cd in moved:
                self._owners[o.r_id] = Owner(
                    o.r_id,
                    cd,
                    epoch,
                    o.status,
                    o.len_m,
                    {**o.moves_ms, epoch: at_ms},
                    o.t0_ms,
                    o.cds | {o.c_id_p, cd},
                )

        self._run(op)

    def owned(
        self, *, c_id_p: str, statuses: Sequence[RequestStatus] | None = None
    ) -> builtins.list[Ownership]:
        wanted = {check_status(x) for x in statuses} if statuses is not None else None
        owners = self._run(lambda s: self._device_owners(s, c_id_p))
        return sorted(
            (
                Ownership(o.r_id, o.c_id_p, o.epoch, o.status, o.len_m)
                for o in owners.values()
                if o.c_id_p == c_id_p
                and o.status is not None
                and (wanted is None or o.status in wanted)
            ),
            key=lambda o: o.r_id,
        )

    def get(self, r_id: str) -> Request | None:
        return self.get_many([r_id]).get(r_id)

    def get_many(self, r_ids: Sequence[str]) -> dict[str, Request]:
        wanted = sorted(set(r_ids))
        out: dict[str, Request] = {}
        for i in range(0, len(wanted), DATA_ROWS_PER_QUERY):
            chunk = wanted[i : i + DATA_ROWS_PER_QUERY]  # bounded IN lists and result frames

            def op(s: Any, c: list[str] = chunk) -> dict[str, Request]:
                return self._states(s, self._owners_of(s, c))

            states = self._run(op)
            out.update((r, states[r]) for r in chunk if r in states)
        return out

    def list(
        self, *, c_id_p: str | None = None, statuses: Sequence[RequestStatus] | None = None
    ) -> list[Request]:
        wanted = {check_status(x) for x in statuses} if statuses is not None else None

        def op(s: Any) -> dict[str, Request]:
            if c_id_p is None:
                owners = self._owners_of(s, None)
            else:
                owners = {
                    r: o for r, o in self._device_owners(s, c_id_p).items() if o.c_id_p == c_id_p
                }
            if wanted is not None:
                # The owner log knows each status: read the states of the wanted ones only.
                owners = {r: o for r, o in owners.items() if o.status is None or o.status in wanted}
            return self._states(s, owners)

        states = self._run(op)
        return sorted(
            (
                r
                for r in states.values()
                if (c_id_p is None or r.c_id_p == c_id_p) and (wanted is None or r.status in wanted)
            ),
            key=lambda r: (r.t_d_s, r.r_id),
        )

    def history(self, r_id: str) -> builtins.list[ProgressRow]:
        """Every location update of ``r_id`` (all epochs), oldest first, each once."""

        def op(s: Any) -> list[DataRow]:
            o = self._owners_of(s, [r_id]).get(r_id)
            if o is None:
                return []
            since = None if o.t0_ms is None else o.t0_ms - self._skew_ms
            return self._data_rows(s, "progress_log", [o], since).get(r_id, [])

        return [
            ProgressRow(
                r_id,
                u.epoch,
                float(u.values["t_f_s"]),
                (float(u.values["lambda_f_lat"]), float(u.values["lambda_f_lon"])),
                int(u.values["ind"]),
                check_status(u.values["status"]),
            )
            for u in history_rows(self._run(op))
        ]

    def put_zone_change(self, change: ZoneChange) -> None:
        """Record an operator's safe-zone change (``ZoneChangeLog``, :mod:`.iotdb_zones`)."""

        def op(s: Any) -> None:
            ensure_zone_table(s)
            insert_zone_change(s, change, writer=self.writer, t_ms=self._next_ms())

        self._run(op)

    def zone_changes(self) -> builtins.list[ZoneChange]:
        def op(s: Any) -> builtins.list[ZoneChange]:
            ensure_zone_table(s)
            return read_zone_changes(s)

        return self._run(op)

    def count_rows(self) -> dict[str, int]:
        """Rows in each table (for the emulation's rows-over-time figure)."""

        def op(s: Any) -> dict[str, int]:
            return {t: int(self._query(s, f"SELECT count(*) FROM {t}")[0][0]) for t in TABLES}

        return self._run(op)

    def count_devices(self) -> dict[str, int]:
        """Devices (tag combinations) in each table: a fixed handful, whatever the requests."""

        def op(s: Any) -> dict[str, int]:
            return {t: len(self._query(s, f"SHOW DEVICES FROM {t}")) for t in TABLES}

        return self._run(op)

    def drop_database(self) -> None:
        """Delete this store's database (tests use a fresh one each)."""

        def op(s: Any) -> None:
            try:
                s.execute_non_query_statement(f"DROP DATABASE IF EXISTS {self.database}")
            except Exception as e:
                # A retried drop whose first try went through (a DataNode died meanwhile):
                # IoTDB answers 500 "Unknown database" even with IF EXISTS. It is gone.
                if "Unknown database" not in str(e):
                    raise

        try:
            self._run(op)
        except StoreUnavailable as e:
            # The same, met by the reconnecting session's USE before the drop ran.
            if "Unknown database" not in str(e):
                raise
        self._db.schema_dropped()
        self._owners.clear()
        self._dev_rows.clear()
        self._dev_owners.clear()
        self._dev_seen_ms.clear()
        self._dev_read_s.clear()
        with self._lock:
            self._db.drop()

    def close(self) -> None:
        if self._refresher is not None:
            self._refresher.stop()
            self._fence_db.drop()
        with self._lock:
            self._closed = True
            self._db.drop()
