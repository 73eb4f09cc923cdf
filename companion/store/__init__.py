"""companion.store: the request datastore (``RequestStore``) and its backends.

>>> store = open_store("memory:")
>>> store.list()
[]

Backends: :class:`~companion.store.sqlite.SQLiteRequestStore` (embedded default),
:class:`~companion.store.iotdb.IoTDBRequestStore` (replicated), ``MemoryRequestStore``
(tests/dev only); :class:`~companion.store.buffered.BufferedStore` wraps any of them for outages.
See docs/datastore.md.
"""

from __future__ import annotations

from companion.store.base import (
    LatLon,
    Request,
    RequestStatus,
    RequestStore,
    StaleOwner,
    StoreError,
    StoreUnavailable,
    UnknownRequest,
)
from companion.store.iotdb import IoTDBRequestStore
from companion.store.memory import MemoryRequestStore
from companion.store.sqlite import SQLiteRequestStore

__all__ = [
    "LatLon",
    "Request",
    "RequestStatus",
    "RequestStore",
    "StaleOwner",
    "StoreError",
    "StoreUnavailable",
    "UnknownRequest",
    "open_store",
]


# An IoTDB call's socket timeout from open_store. A replicated write on a loaded 2-core host
# took over 3 s (the client's default); the timed-out call was retried on a new session while
# the first one still landed, and each retry added load: CDs buffered for minutes.
IOTDB_CALL_TIMEOUT_S = 15.0


def open_store(
    spec: str,
    *,
    iotdb_retry_s: float = 20.0,
    iotdb_fence_max_age_s: float = 0.0,
    iotdb_call_timeout_s: float = IOTDB_CALL_TIMEOUT_S,
) -> RequestStore:
    """Open a backend from a spec string.

    Parameters
    ----------
    spec : ``"sqlite:PATH"`` (``"sqlite::memory:"`` for a private in-memory file),
        ``"iotdb:HOST:PORT[,HOST:PORT...][/DATABASE]"`` (default database ``aeroresq``),
        or ``"memory:"`` (in-process, tests/dev only).
    iotdb_retry_s : how long an IoTDB call retries transient failures before raising
        ``StoreUnavailable``; keep it short under a ``BufferedStore``.
    iotdb_fence_max_age_s : see ``IoTDBRequestStore(fence_max_age_s=)``.
    iotdb_call_timeout_s : ``IoTDBRequestStore(connect_timeout_s=)``: how long one call may
        take before it counts as a transport failure (and is retried).

    Raises
    ------
    StoreError : the spec is malformed (the message names the part), or the store cannot open.
    """
    kind, sep, rest = spec.partition(":")
    if not sep:
        raise StoreError(
            f"store spec {spec!r} has no ':'; use sqlite:PATH, iotdb:HOST:PORT,... or memory:"
        )
    if kind == "memory":
        if rest:
            raise StoreError(f"store spec {spec!r}: memory: takes no argument")

        return MemoryRequestStore()
    if kind == "sqlite":
        if not rest:
            raise StoreError(f"store spec {spec!r}: sqlite: needs a path")

        return SQLiteRequestStore(rest)
    if kind == "iotdb":
        urls, _, database = rest.partition("/")
        nodes = [u.strip() for u in urls.split(",") if u.strip()]
        if not nodes:
            raise StoreError(f"store spec {spec!r}: iotdb: needs HOST:PORT[,HOST:PORT...]")

        return IoTDBRequestStore(
            nodes,
            database=database or "aeroresq",
            retry_s=iotdb_retry_s,
            fence_max_age_s=iotdb_fence_max_age_s,
            connect_timeout_s=iotdb_call_timeout_s,
        )
    raise StoreError(f"store spec {spec!r}: unknown backend {kind!r} (sqlite, iotdb, memory)")
