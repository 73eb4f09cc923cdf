"""The IoTDB store's schema and its pure reductions: owner log, documents, location updates.

Three tables, each tagged by ``(cd, writer)`` only, so a new request creates no device and no
timeseries: the devices are the coordinators times the client sessions, a fixed handful::

    owner_log    TAG cd, TAG writer | r_id, epoch, c_id_p, kind, status, len_m, at_ms, batch
    doc_log      TAG cd, TAG writer | r_id, epoch, the whole tuple      (one row per put)
    progress_log TAG cd, TAG writer | r_id, epoch, lambda_f, t_f_s, ind, status (one per update)

Row times are the writing session's wall clock in ms, strictly increasing per session, so two
writers never overwrite each other and every read can be bounded by time. ``cd`` is the owner
the row is about (a data row: the owner that wrote it). The reductions here turn rows read back
into ownership and state; docs/datastore.md has the race analysis.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from companion.store.base import Request, RequestStatus
from companion.store.codec import (
    check_status,
    request_fields,
    request_from_fields,
)

# TSDataType codes of the client (iotdb.utils.IoTDBConstants.TSDataType).
INT32, INT64, DOUBLE, TEXT, STRING = 1, 2, 4, 5, 11
SQL_TYPE = {INT32: "INT32", INT64: "INT64", DOUBLE: "DOUBLE", TEXT: "TEXT", STRING: "STRING"}
TAGS = ("cd", "writer")

KEY_FIELDS: list[tuple[str, int]] = [("r_id", STRING), ("epoch", INT64)]
DOC_FIELDS: list[tuple[str, int]] = [
    *KEY_FIELDS,
    ("t_d_s", DOUBLE),
    ("t_e_s", DOUBLE),
    ("lambda_d_lat", DOUBLE),
    ("lambda_d_lon", DOUBLE),
    ("lambda_s", TEXT),
    ("s_id", STRING),
    ("c_id_e", STRING),
    ("c_id_p", STRING),
    ("lambda_esc", TEXT),
    ("len_m", DOUBLE),
    ("safe_zone_id", STRING),
    ("reroutes", INT32),
    ("stamps", TEXT),
    ("status", STRING),
    ("ind", INT32),
    ("t_f_s", DOUBLE),
    ("lambda_f_lat", DOUBLE),
    ("lambda_f_lon", DOUBLE),
    ("travel_mode", STRING),  # added later: null in older rows (and ALTERed into older tables)
]
# Fields added to a table after its first schema: a session adds them to a table that lacks them.
ADDED_FIELDS: dict[str, list[tuple[str, int]]] = {"doc_log": [("travel_mode", STRING)]}
PROGRESS_FIELDS: list[tuple[str, int]] = [
    *KEY_FIELDS,
    ("lambda_f_lat", DOUBLE),
    ("lambda_f_lon", DOUBLE),
    ("t_f_s", DOUBLE),
    ("ind", INT32),
    ("status", STRING),
]
OWNER_FIELDS: list[tuple[str, int]] = [
    *KEY_FIELDS,
    ("c_id_p", STRING),
    ("kind", STRING),
    ("status", STRING),
    ("len_m", DOUBLE),
    ("at_ms", INT64),
    ("batch", TEXT),
]
TABLES: dict[str, list[tuple[str, int]]] = {
    "owner_log": OWNER_FIELDS,
    "doc_log": DOC_FIELDS,
    "progress_log": PROGRESS_FIELDS,
}
# A move's rows are bulk rows: r_id '*' and the requests as JSON in ``batch``
# (carry: [[r_id, status, len_m, t0_ms, [cds...]], ...]; moved: [[r_id, new c_id_p], ...]).
BULK = "*"
# The owner log's row kinds.
OWN, CARRY, MOVED = "own", "carry", "moved"


def create_table_sql(name: str, fields: Sequence[tuple[str, int]]) -> str:
    cols = ", ".join(
        [*(f"{t} STRING TAG" for t in TAGS), *(f"{n} {SQL_TYPE[t]} FIELD" for n, t in fields)]
    )
    return f"CREATE TABLE IF NOT EXISTS {name} ({cols})"


def add_column_sql(table: str, name: str, type_code: int) -> str:
    return f"ALTER TABLE {table} ADD COLUMN IF NOT EXISTS {name} {SQL_TYPE[type_code]} FIELD"


@dataclass
class Owner:
    """A request's ownership as the owner log says: the reduction of its rows.

    ``moves_ms`` maps each epoch entered by a move to the time of that move (the earliest
    carry/marker row), the cut-off for rows of older epochs. ``t0_ms`` is the earliest row
    time known for the request and ``cds`` the coordinators whose devices hold its data: a
    read of its state touches only those devices, from that time on.
    """

    r_id: str
    c_id_p: str
    epoch: int
    status: RequestStatus | None
    len_m: float
    moves_ms: dict[int, int] = field(default_factory=dict)
    t0_ms: int | None = None
    cds: frozenset[str] = frozenset()

    def cutoff_ms(self, epoch: int) -> int | None:
        """Rows of ``epoch`` written after this time came after the move out of it."""
        later = [t for e, t in self.moves_ms.items() if e > epoch]
        return min(later) if later else None


class OwnerRow(NamedTuple):
    """One owner-log row as read back; ``at_ms`` is the wall time of a move (its rows share it)."""

    cd: str
    r_id: str
    epoch: int
    c_id_p: str
    kind: str
    status: str | None
    len_m: float | None
    time_ms: int
    at_ms: int | None = None
    t0_ms: int | None = None
    cds: tuple[str, ...] = ()


def expand_owner_row(
    cd: str,
    r_id: str,
    epoch: int,
    c_id_p: str,
    kind: str,
    status: str | None,
    len_m: float | None,
    time_ms: int,
    at_ms: int | None,
    batch: str | None,
    wanted: set[str] | None = None,
) -> list[OwnerRow]:
    """One stored row as OwnerRows: a bulk row comes back as one row per request it names."""
    if r_id != BULK:
        return [
            OwnerRow(cd, r_id, epoch, c_id_p, kind, status, len_m, time_ms, at_ms, time_ms, (cd,))
        ]
    out = []
    for item in json.loads(batch or "[]"):
        rid = str(item[0])
        if wanted is not None and rid not in wanted:
            continue
        if kind == CARRY:
            t0 = int(item[3]) if len(item) > 3 and item[3] is not None else None
            cds = (*(str(c) for c in item[4]), cd) if len(item) > 4 else (cd,)
            ln = None if item[2] is None else float(item[2])
            out.append(
                OwnerRow(cd, rid, epoch, c_id_p, CARRY, item[1], ln, time_ms, at_ms, t0, cds)
            )
        else:
            out.append(
                OwnerRow(
                    cd, rid, epoch, str(item[1]), MOVED, None, None, time_ms, at_ms, None, (cd,)
                )
            )
    return out


def reduce_owner_rows(rows: Iterable[OwnerRow]) -> dict[str, Owner]:
    """Ownership per rID from owner-log rows (any subset of devices that holds its newest epoch).

    The owner is named by the highest-epoch rows; status and length come from the owner's
    newest ``own`` row of that epoch, else from the move's ``carry`` row. A request whose
    newest rows are only a ``moved`` marker has the marker's new owner and no status here.

    >>> rows = [OwnerRow("cd1", "r", 0, "cd1", "own", "ACTIVE", 90.0, 10, None, 10, ("cd1",)),
    ...         OwnerRow("cd1", "r", 3, "cd2", "moved", None, None, 18, 25),
    ...         OwnerRow("cd2", "r", 3, "cd2", "carry", "ACTIVE", 90.0, 17, 25, 10, ("cd1", "cd2"))]
    >>> o = reduce_owner_rows(rows)["r"]
    >>> (o.c_id_p, o.epoch, o.status.value, o.moves_ms, o.t0_ms, sorted(o.cds))
    ('cd2', 3, 'ACTIVE', {3: 25}, 10, ['cd1', 'cd2'])
    """
    by_id: dict[str, list[OwnerRow]] = {}
    for row in rows:
        by_id.setdefault(row.r_id, []).append(row)
    out: dict[str, Owner] = {}
    rank = {OWN: 2, CARRY: 1, MOVED: 0}
    for r_id, rs in by_id.items():
        top = max(r.epoch for r in rs)
        at = [r for r in rs if r.epoch == top]
        # Two movers at one epoch (a split brain): the later move names the owner.
        owner = max(at, key=lambda r: (r.kind != OWN, r.time_ms)).c_id_p
        info = [r for r in at if r.kind != MOVED and r.cd == owner and r.status is not None]
        best = max(info, key=lambda r: (rank[r.kind], r.time_ms)) if info else None
        moves: dict[int, int] = {}
        for r in rs:
            if r.kind != OWN:
                t = r.at_ms if r.at_ms is not None else r.time_ms
                moves[r.epoch] = min(moves.get(r.epoch, t), t)
        t0s = [r.t0_ms if r.t0_ms is not None else r.time_ms for r in rs]
        out[r_id] = Owner(
            r_id=r_id,
            c_id_p=owner,
            epoch=top,
            status=None if best is None else check_status(best.status),
            len_m=0.0 if best is None or best.len_m is None else float(best.len_m),
            moves_ms=moves,
            t0_ms=min(t0s),
            cds=frozenset(c for r in rs for c in r.cds),
        )
    return out


class DataRow(NamedTuple):
    """A doc or progress row read back: its key, its time and its fields by name."""

    r_id: str
    epoch: int
    time_ms: int
    values: dict[str, Any]


def _visible(owner: Owner, row: DataRow) -> bool:
    """Rows of a newer epoch than the owner's, or written after the move out of theirs, are not."""
    if row.epoch > owner.epoch:
        return False
    cut = owner.cutoff_ms(row.epoch)
    return cut is None or row.time_ms <= cut


def pick_doc(owner: Owner, docs: Iterable[DataRow]) -> DataRow | None:
    """The current document: the newest visible put of the newest epoch that has one."""
    best: DataRow | None = None
    for d in docs:
        if _visible(owner, d) and (
            best is None or (d.epoch, d.time_ms) > (best.epoch, best.time_ms)
        ):
            best = d
    return best


def pick_progress(owner: Owner, doc: DataRow, updates: Iterable[DataRow]) -> DataRow | None:
    """The update that overrides ``doc``'s location, or None.

    A put replaces the whole request, so only updates after it count: of a newer epoch, or of
    its epoch written after it and not older on the walk (``t_f_s``) than the put's.
    The newest epoch wins, then the latest ``t_f_s``, then the latest write (a replay).
    """
    t_f = doc.values.get("t_f_s")
    best: DataRow | None = None
    for u in updates:
        if not _visible(owner, u) or u.epoch < doc.epoch:
            continue
        if u.epoch == doc.epoch and (
            u.time_ms <= doc.time_ms or (t_f is not None and u.values["t_f_s"] < t_f)
        ):
            continue
        key = (u.epoch, u.values["t_f_s"], u.time_ms)
        if best is None or key > (best.epoch, best.values["t_f_s"], best.time_ms):
            best = u
    return best


def history_rows(updates: Iterable[DataRow]) -> list[DataRow]:
    """Every location update once: a replay (same epoch and ``t_f_s``) keeps its latest write."""
    last: dict[tuple[int, float], DataRow] = {}
    for u in updates:
        k = (u.epoch, float(u.values["t_f_s"]))
        if k not in last or u.time_ms > last[k].time_ms:
            last[k] = u
    return [last[k] for k in sorted(last)]


def request_from_doc(r_id: str, epoch: int, c_id_p: str, d: dict[str, Any]) -> Request:
    """The tuple from a doc row's fields (``d``, an update's merged in) and its ownership."""
    return request_from_fields(d, r_id=r_id, epoch=epoch, c_id_p=c_id_p)


def doc_values(r: Request) -> list[Any]:
    """A put's ``doc_log`` field values, in ``DOC_FIELDS`` order."""
    f = request_fields(r)
    return [f[name] for name, _ in DOC_FIELDS]
