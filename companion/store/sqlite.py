"""The embedded default backend: one SQLite file in WAL mode.

Two tables (docs/datastore.md): ``requests`` holds the current tuple, one row per rID, indexed
on ``(c_id_p, status)`` for the failover query; ``progress`` appends one row per location update.
Fencing checks and the write run in one ``BEGIN IMMEDIATE`` transaction, so they are atomic
across threads and processes sharing the file.
"""

from __future__ import annotations

import builtins
import json
import sqlite3
import threading
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path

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
    request_fields,
    request_from_fields,
    validate,
)
from companion.store.memory import ProgressRow

SCHEMA = """
CREATE TABLE IF NOT EXISTS requests (
    r_id TEXT PRIMARY KEY,
    t_d_s REAL NOT NULL,
    t_e_s REAL,
    lambda_d_lat REAL NOT NULL,
    lambda_d_lon REAL NOT NULL,
    lambda_s TEXT NOT NULL,
    s_id TEXT NOT NULL,
    c_id_e TEXT NOT NULL,
    c_id_p TEXT NOT NULL,
    lambda_esc TEXT NOT NULL,
    lambda_f_lat REAL,
    lambda_f_lon REAL,
    t_f_s REAL,
    ind INTEGER NOT NULL,
    len_m REAL NOT NULL,
    status TEXT NOT NULL,
    safe_zone_id TEXT,
    epoch INTEGER NOT NULL,
    reroutes INTEGER NOT NULL,
    stamps TEXT NOT NULL,
    travel_mode TEXT,
    updated_wall_s REAL NOT NULL DEFAULT ((julianday('now') - 2440587.5) * 86400.0)
);
CREATE INDEX IF NOT EXISTS requests_owner ON requests (c_id_p, status);
CREATE TABLE IF NOT EXISTS progress (
    r_id TEXT NOT NULL,
    epoch INTEGER NOT NULL,
    t_f_s REAL NOT NULL,
    lambda_f_lat REAL NOT NULL,
    lambda_f_lon REAL NOT NULL,
    ind INTEGER NOT NULL,
    status TEXT NOT NULL,
    PRIMARY KEY (r_id, epoch, t_f_s)
);
CREATE TABLE IF NOT EXISTS zone_changes (
    key TEXT PRIMARY KEY,
    kind TEXT NOT NULL,
    payload TEXT NOT NULL,
    t_wall_s REAL NOT NULL
);
"""

COLUMNS = (
    "r_id",
    "t_d_s",
    "t_e_s",
    "lambda_d_lat",
    "lambda_d_lon",
    "lambda_s",
    "s_id",
    "c_id_e",
    "c_id_p",
    "lambda_esc",
    "lambda_f_lat",
    "lambda_f_lon",
    "t_f_s",
    "ind",
    "len_m",
    "status",
    "safe_zone_id",
    "epoch",
    "reroutes",
    "stamps",
    "travel_mode",
)


def _row(r: Request) -> tuple[object, ...]:
    f = request_fields(r)
    return tuple(f[c] for c in COLUMNS)


def _request(row: sqlite3.Row) -> Request:
    return request_from_fields(row)


# Columns added after the first schema: a file written before them gets them on open (NULL in
# its old rows, which read back as "not recorded").
_ADDED_COLUMNS = (("travel_mode", "TEXT"),)
GET_MANY_CHUNK = 500  # rIDs per query (under SQLite's 999 bound variables)


def _add_missing_columns(db: sqlite3.Connection) -> None:
    have = {str(r[1]) for r in db.execute("PRAGMA table_info(requests)")}
    for name, sql_type in _ADDED_COLUMNS:
        if name not in have:
            db.execute(f"ALTER TABLE requests ADD COLUMN {name} {sql_type}")


class SQLiteRequestStore:
    """``RequestStore`` on one SQLite file (``":memory:"`` works too, for one process).

    Parameters
    ----------
    path : the database file; its directory is created.
    busy_timeout_s : how long a writer waits for another process's transaction.
    """

    def __init__(self, path: str | Path, *, busy_timeout_s: float = 5.0) -> None:
        self.path = str(path)
        if self.path != ":memory:":
            Path(self.path).parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        try:
            self._db = sqlite3.connect(
                self.path, timeout=busy_timeout_s, check_same_thread=False, isolation_level=None
            )
            self._db.row_factory = sqlite3.Row
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.executescript(SCHEMA)
            _add_missing_columns(self._db)
        except sqlite3.Error as e:
            raise StoreUnavailable(f"cannot open SQLite store {self.path}: {e}") from e
        self._closed = False

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        with self._lock:
            if self._closed:
                raise StoreError(f"SQLite store {self.path} is closed")
            try:
                self._db.execute("BEGIN IMMEDIATE")
            except sqlite3.Error as e:
                raise StoreUnavailable(f"SQLite store {self.path}: {e}") from e
            try:
                yield self._db
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            try:
                self._db.execute("COMMIT")
            except sqlite3.Error as e:
                self._db.execute("ROLLBACK")
                raise StoreUnavailable(f"SQLite store {self.path}: commit failed: {e}") from e

    def _query(self, sql: str, params: Sequence[object] = ()) -> list[sqlite3.Row]:
        with self._lock:
            if self._closed:
                raise StoreError(f"SQLite store {self.path} is closed")
            try:
                return list(self._db.execute(sql, params))
            except sqlite3.OperationalError as e:
                raise StoreUnavailable(f"SQLite store {self.path}: {e}") from e

    def put(self, request: Request) -> None:
        self.put_many([request])

    def put_many(self, requests: Sequence[Request]) -> None:
        for r in requests:
            validate(r)
        try:
            with self._tx() as db:
                for r in requests:
                    old = db.execute(
                        "SELECT epoch FROM requests WHERE r_id = ?", (r.r_id,)
                    ).fetchone()
                    check_put(old["epoch"] if old else None, r)
                db.executemany(
                    f"INSERT OR REPLACE INTO requests ({', '.join(COLUMNS)}) "
                    f"VALUES ({', '.join('?' * len(COLUMNS))})",
                    [_row(r) for r in requests],
                )
        except sqlite3.OperationalError as e:
            raise StoreUnavailable(f"SQLite store {self.path}: {e}") from e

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
        """All in one transaction; each update checked on its own."""
        refused: dict[str, StoreError] = {}
        checked = [(u, check_status(u.status)) for u in updates]
        try:
            with self._tx() as db:
                for u, status in checked:
                    old = db.execute(
                        "SELECT epoch FROM requests WHERE r_id = ?", (u.r_id,)
                    ).fetchone()
                    try:
                        if old is None:
                            raise UnknownRequest(u.r_id)
                        check_progress(u.r_id, old["epoch"], u.epoch)
                    except StoreError as e:
                        refused[u.r_id] = e
                        continue
                    lat, lon = float(u.lambda_f[0]), float(u.lambda_f[1])
                    db.execute(
                        "UPDATE requests SET lambda_f_lat = ?, lambda_f_lon = ?, t_f_s = ?, "
                        "ind = ?, status = ?, updated_wall_s = (julianday('now') - 2440587.5) * 86400.0 "
                        "WHERE r_id = ? AND (t_f_s IS NULL OR t_f_s <= ?)",
                        (
                            lat,
                            lon,
                            float(u.t_f_s),
                            int(u.ind),
                            status.value,
                            u.r_id,
                            float(u.t_f_s),
                        ),
                    )
                    # Keyed on (r_id, epoch, t_f_s): a retried update replaces itself, never doubles.
                    db.execute(
                        "INSERT OR REPLACE INTO progress VALUES (?, ?, ?, ?, ?, ?, ?)",
                        (u.r_id, u.epoch, float(u.t_f_s), lat, lon, int(u.ind), status.value),
                    )
        except sqlite3.OperationalError as e:
            raise StoreUnavailable(f"SQLite store {self.path}: {e}") from e
        return refused

    def reassign(self, r_ids: Sequence[str], *, new_c_id_p: str, epoch: int) -> None:
        self.reassign_many({new_c_id_p: r_ids}, epoch=epoch)

    def reassign_many(
        self, moves: Mapping[str, Sequence[str]], *, epoch: int, from_c_id_p: str | None = None
    ) -> None:
        targets = flatten_moves(moves)
        try:
            with self._tx() as db:
                todo = []
                for r_id, cd in targets.items():
                    old = db.execute(
                        "SELECT epoch, c_id_p FROM requests WHERE r_id = ?", (r_id,)
                    ).fetchone()
                    if old is None:
                        raise UnknownRequest(r_id)
                    if reassign_action(
                        r_id, old["epoch"], old["c_id_p"], new_c_id_p=cd, epoch=epoch
                    ):
                        todo.append((cd, epoch, r_id))
                db.executemany(
                    "UPDATE requests SET c_id_p = ?, epoch = ?, "
                    "updated_wall_s = (julianday('now') - 2440587.5) * 86400.0 WHERE r_id = ?",
                    todo,
                )
        except sqlite3.OperationalError as e:
            raise StoreUnavailable(f"SQLite store {self.path}: {e}") from e

    def get(self, r_id: str) -> Request | None:
        return self.get_many([r_id]).get(r_id)

    def get_many(self, r_ids: Sequence[str]) -> dict[str, Request]:
        wanted = sorted(set(r_ids))
        out: dict[str, Request] = {}
        for i in range(0, len(wanted), GET_MANY_CHUNK):
            chunk = wanted[i : i + GET_MANY_CHUNK]
            rows = self._query(
                f"SELECT {', '.join(COLUMNS)} FROM requests "
                f"WHERE r_id IN ({', '.join('?' * len(chunk))})",
                tuple(chunk),
            )
            out.update((req.r_id, req) for req in map(_request, rows))
        return out

    def list(
        self, *, c_id_p: str | None = None, statuses: Sequence[RequestStatus] | None = None
    ) -> list[Request]:
        where, params = [], []
        if c_id_p is not None:
            where.append("c_id_p = ?")
            params.append(c_id_p)
        if statuses is not None:
            if not statuses:
                return []
            where.append(f"status IN ({', '.join('?' * len(statuses))})")
            params += [check_status(s).value for s in statuses]
        sql = f"SELECT {', '.join(COLUMNS)} FROM requests"
        if where:
            sql += " WHERE " + " AND ".join(where)
        return [_request(r) for r in self._query(sql + " ORDER BY t_d_s, r_id", params)]

    def owned(
        self, *, c_id_p: str, statuses: Sequence[RequestStatus] | None = None
    ) -> builtins.list[Ownership]:
        sql, params = (
            "SELECT r_id, c_id_p, epoch, status, len_m FROM requests WHERE c_id_p = ?",
            [c_id_p],
        )
        if statuses is not None:
            if not statuses:
                return []
            sql += f" AND status IN ({', '.join('?' * len(statuses))})"
            params += [check_status(x).value for x in statuses]
        return [
            Ownership(r["r_id"], r["c_id_p"], r["epoch"], check_status(r["status"]), r["len_m"])
            for r in self._query(sql + " ORDER BY r_id", params)
        ]

    def history(self, r_id: str) -> builtins.list[ProgressRow]:
        """Every location update of ``r_id``, oldest first."""
        rows = self._query("SELECT * FROM progress WHERE r_id = ? ORDER BY epoch, t_f_s", (r_id,))
        return [
            ProgressRow(
                r["r_id"],
                r["epoch"],
                r["t_f_s"],
                (r["lambda_f_lat"], r["lambda_f_lon"]),
                r["ind"],
                check_status(r["status"]),
            )
            for r in rows
        ]

    def put_zone_change(self, change: ZoneChange) -> None:
        """Record an operator's safe-zone change (``ZoneChangeLog``): the newest per key."""
        with self._tx() as db:
            db.execute(
                "INSERT OR REPLACE INTO zone_changes (key, kind, payload, t_wall_s) "
                "VALUES (?, ?, ?, ?)",
                (change.key, change.kind, json.dumps(change.payload), float(change.t_wall_s)),
            )

    def zone_changes(self) -> builtins.list[ZoneChange]:
        rows = self._query(
            "SELECT key, kind, payload, t_wall_s FROM zone_changes ORDER BY t_wall_s"
        )
        return [
            ZoneChange(
                key=r["key"],
                kind=r["kind"],
                payload=json.loads(r["payload"]),
                t_wall_s=r["t_wall_s"],
            )
            for r in rows
        ]

    def count_rows(self) -> dict[str, int]:
        """Rows in each table (for the emulation's rows-over-time figure)."""
        return {
            t: int(self._query(f"SELECT count(*) FROM {t}")[0][0]) for t in ("requests", "progress")
        }

    def close(self) -> None:
        with self._lock:
            if not self._closed:
                self._closed = True
                self._db.close()
