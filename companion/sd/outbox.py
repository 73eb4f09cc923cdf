"""The service drone's durable outbox: a detection is on disk before it is sent.

A detection of a person in distress goes into a SQLite file on the companion
(WAL journal: committed before :meth:`Outbox.add` returns, so it survives a
``kill -9`` of the SD process; ``fsync=True`` also survives an OS crash, at ~20 ms per
detection on a loaded SD card instead of ~1 ms), then
to the nearest coordinator, the next one, and finally the base station. It leaves
the outbox only when one of them acknowledges it (``SubmitRequestReply``); until
then it is retried with exponential backoff. A restarted SD (after ``kill -9``)
opens the same file and resends everything unacknowledged at once.

Exactly once: each entry carries a UUID chosen here, sent as ``proposed_r_id``,
with an ``attempt`` count. Every receiver uses that UUID as the request's rID, and a
receiver of a resend (``attempt > 1``) first looks the rID up in the replicated store,
so a detection whose first send was stored but not acknowledged (the CD died after its
write) is answered as a duplicate instead of becoming a second request.

Acknowledged entries move to an ``acked`` table (what was taken, by whom, as what
rID), so counts survive restarts: ``made = acked + pending``, ``lost = 0``.
"""

from __future__ import annotations

import sqlite3
import threading
import uuid
from dataclasses import dataclass
from pathlib import Path

from missions.clock import Clock
from missions.errors import AeroResQError

BACKOFF_FIRST_S = 1.0
BACKOFF_MAX_S = 30.0

_SCHEMA = """
CREATE TABLE IF NOT EXISTS outbox (
    detection_id TEXT PRIMARY KEY,
    r_id TEXT NOT NULL,
    sd_id TEXT NOT NULL,
    t_d_s REAL NOT NULL,
    lat_deg REAL NOT NULL,
    lon_deg REAL NOT NULL,
    conf REAL NOT NULL,
    detector TEXT NOT NULL,
    attempts INTEGER NOT NULL DEFAULT 0,
    rounds INTEGER NOT NULL DEFAULT 0,
    next_try_s REAL NOT NULL DEFAULT 0,
    last_error TEXT NOT NULL DEFAULT ''
);
CREATE TABLE IF NOT EXISTS acked (
    detection_id TEXT PRIMARY KEY,
    r_id TEXT NOT NULL,
    taken_by TEXT NOT NULL,
    duplicate INTEGER NOT NULL,
    attempts INTEGER NOT NULL,
    t_d_s REAL NOT NULL
);
"""


class OutboxError(AeroResQError):
    """The outbox file cannot be opened or written."""


@dataclass(frozen=True)
class OutboxEntry:
    """One detection waiting for an acknowledgement."""

    detection_id: str
    r_id: str
    sd_id: str
    t_d_s: float
    lat_deg: float
    lon_deg: float
    conf: float
    detector: str
    attempts: int
    next_try_s: float


@dataclass(frozen=True)
class OutboxCounts:
    made: int
    acked: int
    pending: int
    duplicates: int  # acknowledged as the same person as an earlier request
    resent: int  # acknowledged after more than one attempt


def backoff_s(
    attempts: int, *, first_s: float = BACKOFF_FIRST_S, max_s: float = BACKOFF_MAX_S
) -> float:
    """Wait after ``attempts`` failed rounds: ``first_s * 2**(attempts-1)``, capped at ``max_s``."""
    if attempts <= 0:
        return 0.0
    return float(min(max_s, first_s * 2.0 ** min(attempts - 1, 30)))


class Outbox:
    """A durable queue of one SD's unacknowledged detections.

    Parameters
    ----------
    path : the SQLite file (created with its directory).
    sd_id : the owning drone (an outbox file belongs to one SD).
    clock : fleet clock, for backoff (monotonic; a reopened outbox retries at once).
    fsync : fsync every commit (survives an OS crash, not only a killed process).
    """

    def __init__(
        self,
        *,
        path: str | Path,
        sd_id: str,
        clock: Clock,
        first_backoff_s: float = BACKOFF_FIRST_S,
        max_backoff_s: float = BACKOFF_MAX_S,
        fsync: bool = False,
    ) -> None:
        self.path = Path(path)
        self.sd_id = sd_id
        self.clock = clock
        self.first_backoff_s = first_backoff_s
        self.max_backoff_s = max_backoff_s
        self._lock = threading.Lock()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(
                str(self.path), check_same_thread=False, isolation_level=None
            )
            self._db.execute("PRAGMA journal_mode=WAL")
            # NORMAL: a commit is in the WAL file, which outlives the process; FULL also
            # fsyncs it, which only an OS crash needs (then the drone is down anyway).
            self._db.execute(f"PRAGMA synchronous={'FULL' if fsync else 'NORMAL'}")
            self._db.executescript(_SCHEMA)
            other = self._db.execute(
                "SELECT DISTINCT sd_id FROM outbox WHERE sd_id != ?", (sd_id,)
            ).fetchall()
        except sqlite3.Error as exc:
            raise OutboxError(f"cannot open the outbox {self.path}: {exc}") from exc
        if other:
            raise OutboxError(
                f"outbox {self.path} holds detections of {sorted(o[0] for o in other)}, not {sd_id!r}"
            )
        # Monotonic time does not survive a restart: whatever was waiting is due now.
        self._exec("UPDATE outbox SET next_try_s = 0")

    def _exec(self, sql: str, args: tuple[object, ...] = ()) -> list[tuple[object, ...]]:
        with self._lock:
            try:
                return self._db.execute(sql, args).fetchall()
            except sqlite3.Error as exc:
                raise OutboxError(f"outbox {self.path}: {exc}") from exc

    def add(
        self, *, t_d_s: float, lat_deg: float, lon_deg: float, conf: float, detector: str
    ) -> OutboxEntry:
        """Record a new detection (on disk when this returns); it is due at once."""
        key = uuid.uuid4()
        entry = OutboxEntry(
            detection_id=f"{self.sd_id}-{key.hex[:16]}",
            r_id=str(key),
            sd_id=self.sd_id,
            t_d_s=t_d_s,
            lat_deg=lat_deg,
            lon_deg=lon_deg,
            conf=conf,
            detector=detector,
            attempts=0,
            next_try_s=0.0,
        )
        self._exec(
            "INSERT INTO outbox (detection_id, r_id, sd_id, t_d_s, lat_deg, lon_deg, conf, detector)"
            " VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            (
                entry.detection_id,
                entry.r_id,
                entry.sd_id,
                t_d_s,
                lat_deg,
                lon_deg,
                conf,
                detector,
            ),
        )
        return entry

    def due(self, *, limit: int = 64) -> list[OutboxEntry]:
        """Entries whose backoff has run out, oldest detection first."""
        rows = self._exec(
            "SELECT detection_id, r_id, sd_id, t_d_s, lat_deg, lon_deg, conf, detector, attempts,"
            " next_try_s FROM outbox WHERE next_try_s <= ? ORDER BY t_d_s LIMIT ?",
            (self.clock.monotonic(), limit),
        )
        return [_entry(r) for r in rows]

    def pending(self) -> list[OutboxEntry]:
        rows = self._exec(
            "SELECT detection_id, r_id, sd_id, t_d_s, lat_deg, lon_deg, conf, detector, attempts,"
            " next_try_s FROM outbox ORDER BY t_d_s"
        )
        return [_entry(r) for r in rows]

    def begin_attempt(self, detection_id: str) -> int:
        """Count one more send of ``detection_id`` (on disk before sending); returns the count.

        0 means the entry is gone (another thread's send was acknowledged meanwhile).
        """
        with self._lock:
            try:
                self._db.execute(
                    "UPDATE outbox SET attempts = attempts + 1 WHERE detection_id = ?",
                    (detection_id,),
                )
                row = self._db.execute(
                    "SELECT attempts FROM outbox WHERE detection_id = ?", (detection_id,)
                ).fetchone()
            except sqlite3.Error as exc:
                raise OutboxError(f"outbox {self.path}: {exc}") from exc
        return 0 if row is None else int(row[0])

    def acked(self, detection_id: str, *, r_id: str, taken_by: str, duplicate: bool) -> None:
        """An acknowledgement: move the entry to ``acked`` in one transaction."""
        with self._lock:
            try:
                with self._db:
                    self._db.execute("BEGIN IMMEDIATE")
                    row = self._db.execute(
                        "SELECT attempts, t_d_s FROM outbox WHERE detection_id = ?",
                        (detection_id,),
                    ).fetchone()
                    if row is None:
                        self._db.execute("COMMIT")
                        return  # acknowledged already (a late reply to an earlier attempt)
                    self._db.execute(
                        "INSERT OR REPLACE INTO acked VALUES (?, ?, ?, ?, ?, ?)",
                        (detection_id, r_id, taken_by, int(duplicate), int(row[0]), float(row[1])),
                    )
                    self._db.execute("DELETE FROM outbox WHERE detection_id = ?", (detection_id,))
                    self._db.execute("COMMIT")
            except sqlite3.Error as exc:
                raise OutboxError(f"outbox {self.path}: {exc}") from exc

    def failed(self, detection_id: str, *, error: str) -> float:
        """No receiver took it this round: back off; returns the wait (clock s)."""
        self._exec("UPDATE outbox SET rounds = rounds + 1 WHERE detection_id = ?", (detection_id,))
        rows = self._exec("SELECT rounds FROM outbox WHERE detection_id = ?", (detection_id,))
        if not rows:
            return 0.0
        wait = backoff_s(
            int(str(rows[0][0])), first_s=self.first_backoff_s, max_s=self.max_backoff_s
        )
        self._exec(
            "UPDATE outbox SET next_try_s = ?, last_error = ? WHERE detection_id = ?",
            (self.clock.monotonic() + wait, error[:500], detection_id),
        )
        return wait

    def counts(self) -> OutboxCounts:
        (pending,) = self._exec("SELECT COUNT(*) FROM outbox")[0]
        acked, dup, resent = self._exec(
            "SELECT COUNT(*), COALESCE(SUM(duplicate), 0), COALESCE(SUM(attempts > 1), 0) FROM acked"
        )[0]
        p, a = int(str(pending)), int(str(acked))
        return OutboxCounts(
            made=p + a, acked=a, pending=p, duplicates=int(str(dup)), resent=int(str(resent))
        )

    def acked_r_ids(self, *, include_duplicates: bool = False) -> list[str]:
        sql = "SELECT r_id FROM acked" + ("" if include_duplicates else " WHERE duplicate = 0")
        return [str(r[0]) for r in self._exec(sql + " ORDER BY t_d_s")]

    def close(self) -> None:
        with self._lock:
            self._db.close()


def _entry(r: tuple[object, ...]) -> OutboxEntry:
    return OutboxEntry(
        detection_id=str(r[0]),
        r_id=str(r[1]),
        sd_id=str(r[2]),
        t_d_s=float(str(r[3])),
        lat_deg=float(str(r[4])),
        lon_deg=float(str(r[5])),
        conf=float(str(r[6])),
        detector=str(r[7]),
        attempts=int(str(r[8])),
        next_try_s=float(str(r[9])),
    )
