"""The IoTDB client's sessions: connecting, the schema once per database, retries, tablets.

:class:`IoTDBSessions` holds one session (and a side session for the second tablet of a put)
and runs every operation under the store's one :class:`~companion.store.retry.RetryPolicy`:
transport errors drop the sessions, reconnect to any node and retry; 7xx/8xx statuses raise
``StoreError`` at once, and anything else (a bug) raises as itself.
"""

from __future__ import annotations

import contextlib
import re
import threading
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from companion.store.base import StoreError, StoreUnavailable
from companion.store.iotdb_rows import (
    ADDED_FIELDS,
    STRING,
    TABLES,
    TAGS,
    add_column_sql,
    create_table_sql,
)
from companion.store.retry import RetryPolicy, retrying
from missions.clock import Clock

T = TypeVar("T")
Row = tuple[str, str, int, list[Any]]  # (cd, writer, time_ms, field values)
# Status codes that will not heal by retrying: SQL/semantic (7xx) and auth (8xx).
_FATAL_CODE = re.compile(r"^(7\d\d|8\d\d):")


def transport_error(exc: BaseException) -> bool:
    """A failure a retry on another connection may heal: the network, a node, a leader change."""
    # deferred: loads iotdb (the IoTDB client and its thrift transport) only when needed
    from iotdb.utils.exception import IoTDBConnectionException, StatementExecutionException
    from thrift.Thrift import TException

    if isinstance(exc, StatementExecutionException):
        return not _FATAL_CODE.match(str(exc))
    return isinstance(exc, IoTDBConnectionException | TException | OSError | EOFError)


def _py(value: Any) -> Any:
    """numpy scalars from the client -> plain Python."""
    return value.item() if hasattr(value, "item") else value


def time_ms(value: Any) -> int:
    """A row's ``time`` as read back (a timestamp or an int) in ms."""
    return round(value.timestamp() * 1000) if hasattr(value, "timestamp") else int(value)


def _plain_column(values: list[Any]) -> list[Any]:
    """One result column as plain Python; the client's NULLs (NaN, pd.NA, None) -> None.

    The client hands NULL doubles over as NaN, so a stored NaN reads back as None, as it
    does from SQLite (which stores NaN as NULL).
    """
    out: list[Any] = []
    for v in values:
        if v is None or (isinstance(v, float) and v != v) or type(v).__name__ == "NAType":
            out.append(None)
        else:
            out.append(_py(v))
    return out


class IoTDBSessions:
    """The store's connection to one cluster (see the module docstring); not thread-safe alone:
    the store calls :meth:`run` under its lock."""

    def __init__(
        self,
        node_urls: Sequence[str],
        *,
        user: str,
        password: str,
        database: str,
        retry: RetryPolicy,
        clock: Clock,
        connect_timeout_ms: int,
    ) -> None:
        self.node_urls = list(node_urls)
        self.database = database
        self._user, self._password = user, password
        self.retry = retry
        self.clock = clock
        self._connect_timeout_ms = connect_timeout_ms
        self._session: Any = None
        self._side: Any = None  # a second session for the put's owner tablet (insert_both)
        self._schema_ready = False

    def schema_dropped(self) -> None:
        """The database was dropped: the next session creates it and its tables again."""
        self._schema_ready = False

    def open(self) -> Any:
        # deferred: loads iotdb, pandas only when needed
        from iotdb.Session import Session

        # Redirection off: the client would otherwise pin devices to one DataNode's connection,
        # and keep using it after that node died.
        s = Session.init_from_node_urls(
            self.node_urls,
            self._user,
            self._password,
            enable_redirection=False,
            connection_timeout_in_ms=self._connect_timeout_ms,
        )
        s.sql_dialect = "table"
        s.open(False)
        try:
            if not self._schema_ready:
                s.execute_non_query_statement(f"CREATE DATABASE IF NOT EXISTS {self.database}")
            s.execute_non_query_statement(f"USE {self.database}")
            if not self._schema_ready:
                # Once per database: a session that finds the tables sends no DDL.
                have = {str(r[0]) for r in query(s, "SHOW TABLES")}
                for name, fields in TABLES.items():
                    if name not in have:
                        s.execute_non_query_statement(create_table_sql(name, fields))
                    elif name in ADDED_FIELDS:  # a table from before those fields: add them
                        cols = {str(r[0]) for r in query(s, f"DESC {name}")}
                        for col, type_code in ADDED_FIELDS[name]:
                            if col not in cols:
                                s.execute_non_query_statement(add_column_sql(name, col, type_code))
                self._schema_ready = True
        except BaseException:
            s.close()
            raise
        return s

    def drop(self) -> None:
        for sess in (self._session, self._side):
            if sess is not None:
                # The node may be gone; there is nothing to close cleanly then.
                with contextlib.suppress(Exception):
                    sess.close()
        self._session = self._side = None

    def insert_both(
        self, s: Any, first: tuple[str, list[Row]], then: tuple[str, list[Row]]
    ) -> None:
        """Two tablets at once: ``then`` on a second session while ``first`` goes on ``s``.

        A put's doc and owner rows each wait for a replicated commit; in parallel a put costs
        one commit, not two. A reader that sees the owner row before its doc skips the request
        (as a put that stopped halfway) until the doc lands; a failure of either raises, and
        the whole put is retried (its rows are idempotent: readers take the newest).
        """
        if not first[1] or not then[1]:
            insert(s, *first)
            insert(s, *then)
            return
        if self._side is None:
            self._side = self.open()
        side = self._side
        err: list[BaseException] = []

        def other() -> None:
            try:
                insert(side, *then)
            except BaseException as e:  # re-raised on the caller's thread
                err.append(e)

        t = threading.Thread(target=other, name="iotdb-side-insert", daemon=True)
        t.start()
        try:
            insert(s, *first)
        finally:
            t.join()
        if err:
            raise err[0]

    def run(self, op: Callable[[Any], T]) -> T:
        """``op(session)`` under the retry policy: transport errors reconnect and retry."""
        # deferred: loads iotdb only when needed
        from iotdb.utils.exception import StatementExecutionException

        def attempt() -> T:
            try:
                if self._session is None:
                    self._session = self.open()
                return op(self._session)
            except StatementExecutionException as e:
                if _FATAL_CODE.match(str(e)):
                    raise StoreError(f"IoTDB refused the statement: {e}") from e
                raise  # a leader change or an overloaded node: retry on this session
            except BaseException as e:
                if transport_error(e):
                    self.drop()
                raise

        try:
            return retrying(attempt, policy=self.retry, clock=self.clock, retry_on=transport_error)
        except StoreError:
            raise
        except Exception as e:
            if not transport_error(e):
                raise
            self.drop()
            raise StoreUnavailable(
                f"IoTDB at {self.node_urls} unavailable for "
                f"{self.retry.budget_s:.0f} s: {type(e).__name__}: {e}"
            ) from e


def query(s: Any, sql: str) -> list[list[Any]]:
    """``sql``'s rows, each a list of plain Python values (NULL: None)."""
    # Whole columns at once: the client's row iterator costs a pandas row lookup and a
    # Field per value, about two thirds of a 1,700-row read.
    with s.execute_query_statement(sql) as ds:
        df = ds.todf()
    cols = [_plain_column(df.iloc[:, i].tolist()) for i in range(df.shape[1])]
    return [list(r) for r in zip(*cols, strict=True)]


def insert(
    s: Any, table: str, rows: list[Row], *, fields: list[tuple[str, int]] | None = None
) -> None:
    """One tablet of ``rows`` into ``table`` (its devices exist after their first row);
    ``fields``: the table's fields where it is not one of ``TABLES``."""
    # deferred: loads iotdb only when needed
    from iotdb.utils.IoTDBConstants import TSDataType
    from iotdb.utils.Tablet import ColumnType, Tablet

    if not rows:
        return
    fields = TABLES[table] if fields is None else fields
    names = [*TAGS, *(n for n, _ in fields)]
    types = [TSDataType(STRING), TSDataType(STRING), *(TSDataType(t) for _, t in fields)]
    kinds = [ColumnType.TAG, ColumnType.TAG, *([ColumnType.FIELD] * len(fields))]
    rows = sorted(rows, key=lambda r: r[2])
    tablet = Tablet(
        table, names, types, [[r[0], r[1], *r[3]] for r in rows], [r[2] for r in rows], kinds
    )
    s.insert_relational_tablet(tablet)
