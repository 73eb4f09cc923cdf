"""The operator's safe-zone changes in IoTDB (``ZoneChangeLog`` of ``IoTDBRequestStore``).

One table, ``zone_log``, beside the request logs but outside their schema (``TABLES``): it
is created on first use. Every change is a row under the fleet-wide device ``cd = 'ops'``
and the writing session's tag, so every CD of the database reads every change: a CD that
restarts, or joins later, gets them all. The newest row of each key wins.
"""

from __future__ import annotations

import json
from typing import Any

from companion.store.base import ZoneChange
from companion.store.iotdb_rows import DOUBLE, STRING, TEXT, create_table_sql
from companion.store.iotdb_session import insert, query, time_ms

ZONE_TABLE = "zone_log"
ZONE_FIELDS: list[tuple[str, int]] = [
    ("key", STRING),
    ("kind", STRING),
    ("payload", TEXT),
    ("t_wall_s", DOUBLE),
]
OPS_DEVICE = "ops"  # the ``cd`` tag of every zone row: one fleet-wide device per writer


def ensure_zone_table(s: Any) -> None:
    s.execute_non_query_statement(create_table_sql(ZONE_TABLE, ZONE_FIELDS))


def insert_zone_change(s: Any, change: ZoneChange, *, writer: str, t_ms: int) -> None:
    row = [change.key, change.kind, json.dumps(change.payload), float(change.t_wall_s)]
    insert(s, ZONE_TABLE, [(OPS_DEVICE, writer, t_ms, row)], fields=ZONE_FIELDS)


def read_zone_changes(s: Any) -> list[ZoneChange]:
    """The newest change of each key, oldest first."""
    rows = query(s, f"SELECT time, key, kind, payload, t_wall_s FROM {ZONE_TABLE} ORDER BY time")
    newest: dict[str, tuple[int, ZoneChange]] = {}
    for t, key, kind, payload, t_wall_s in rows:
        change = ZoneChange(
            key=str(key), kind=str(kind), payload=json.loads(payload), t_wall_s=float(t_wall_s)
        )
        newest.pop(str(key), None)
        newest[str(key)] = (time_ms(t), change)
    return [c for _, c in sorted(newest.values(), key=lambda tc: tc[0])]
