"""The request of §4.3 and the ``RequestStore`` contract every backend passes.

The paper's tuple ``⟨rID, t_d, t_e, λ_d, [λ_s], sID, cID_e, cID_p, [λ_esc], λ_f, t_f, ind, len, status⟩``
maps one to one onto :class:`Request`; times are wall-clock epoch seconds.
"""

from __future__ import annotations

import enum
import os
import time
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol, runtime_checkable

from missions.errors import AeroResQError

LatLon = tuple[float, float]


class RequestStatus(enum.StrEnum):
    PENDING = "PENDING"
    ACTIVE = "ACTIVE"
    PROCESSED = "PROCESSED"


@dataclass
class Request:
    """One evacuation request (the paper's tuple, plus our bookkeeping).

    Attributes
    ----------
    r_id : rID, a UUID.
    t_d_s : t_d, when the SD detected the person (epoch s).
    t_e_s : t_e, when the request was logged into the store (epoch s).
    lambda_d : λ_d, detection location (lat, lon).
    lambda_s : [λ_s], the safe locations considered.
    s_id : sID, the detecting service drone.
    c_id_e : cID_e, the coordinator that first received it.
    c_id_p : cID_p, the coordinator processing it now.
    lambda_esc : [λ_esc], the escape route's waypoints.
    lambda_f : λ_f, last known location of the person.
    t_f_s : t_f, when λ_f was updated (epoch s).
    ind : index of the next waypoint of λ_esc to walk to.
    len_m : len, route length in metres.
    status : PENDING, ACTIVE or PROCESSED.
    safe_zone_id : the chosen safe zone.
    epoch : ownership epoch; a reassignment bumps it, so a partitioned old owner's
        late writes can be fenced off.
    reroutes : how many times a moving fire forced a new route.
    travel_mode : "foot" or "car" as the request was routed; None in rows stored before
        the mode was recorded (the coordinator then draws it from the rID).
    stamps : stage -> monotonic seconds, for latency reports (not persisted by every backend).
    """

    r_id: str
    t_d_s: float
    lambda_d: LatLon
    s_id: str
    c_id_e: str
    c_id_p: str
    status: RequestStatus = RequestStatus.PENDING
    t_e_s: float | None = None
    lambda_s: list[LatLon] = field(default_factory=list)
    lambda_esc: list[LatLon] = field(default_factory=list)
    lambda_f: LatLon | None = None
    t_f_s: float | None = None
    ind: int = 0
    len_m: float = 0.0
    safe_zone_id: str | None = None
    epoch: int = 0
    reroutes: int = 0
    stamps: dict[str, float] = field(default_factory=dict)
    travel_mode: str | None = None

    @staticmethod
    def new_id(*, wall_s: float | None = None) -> str:
        """A UUIDv7 (RFC 9562): the creation wall time in ms, then 74 random bits.

        Stores bound their lookups of a request by that time (``id_wall_ms``), so it is the
        real clock's (``time.time()``, the clock of the stores' row times), never a fleet
        clock's; ``wall_s`` overrides it (tests, ids minted elsewhere).
        """
        t_s = time.time() if wall_s is None else wall_s
        ms = int(t_s * 1000) & ((1 << 48) - 1)
        rand = int.from_bytes(os.urandom(10), "big")
        value = (ms << 80) | (0x7 << 76) | ((rand >> 62) & 0xFFF) << 64
        value |= (0b10 << 62) | (rand & ((1 << 62) - 1))
        return str(uuid.UUID(int=value))

    def copy(self, **changes: object) -> Request:
        fresh: dict[str, object] = {
            "lambda_s": list(self.lambda_s),
            "lambda_esc": list(self.lambda_esc),
            "stamps": dict(self.stamps),
        }
        return replace(self, **(fresh | changes))  # type: ignore[arg-type]


@dataclass(frozen=True)
class ProgressUpdate:
    """One location update of the guided walk, for :meth:`RequestStore.update_many`."""

    r_id: str
    lambda_f: LatLon
    t_f_s: float
    ind: int
    status: RequestStatus
    epoch: int


@dataclass(frozen=True)
class Ownership:
    """Who processes a request now, and what it weighs: the failover's light listing.

    ``len_m`` is the route length (0 for a PENDING request), the bin-packing size.
    """

    r_id: str
    c_id_p: str
    epoch: int
    status: RequestStatus
    len_m: float


class StoreError(AeroResQError):
    """The store could not be reached or refused an operation."""


class StaleOwner(StoreError):
    """A write carried an ownership epoch older than the stored one (the request was moved)."""


class StoreUnavailable(StoreError):
    """The store cannot be reached right now (a retry later may succeed; ``BufferedStore`` does)."""


class UnknownRequest(StoreError, KeyError):
    """An update named an rID the store has never seen."""


@runtime_checkable
class RequestStore(Protocol):
    """What coordinators need from a datastore; every backend runs the same contract tests."""

    def put(self, request: Request) -> None:
        """Insert or replace the whole request (a new row version).

        Raises StaleOwner if the store holds the request under a newer epoch.
        """
        ...

    def put_many(self, requests: Sequence[Request]) -> None:
        """Several ``put`` calls in one batch; every request is checked before any is written.

        One StaleOwner refuses the whole batch (one transaction on SQLite; one fence read and
        one tablet per table on IoTDB).
        """
        ...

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
        """Record a location update of the guided walk; raises StaleOwner on an old epoch.

        The update is appended (history is kept); the current location is the update with
        the latest ``t_f_s`` (an older one is history only). ``epoch`` must equal the stored epoch:
        older raises StaleOwner, newer raises StoreError (no such ownership), an unknown rID
        raises UnknownRequest.
        """
        ...

    def reassign(self, r_ids: Sequence[str], *, new_c_id_p: str, epoch: int) -> None:
        """Move requests to another coordinator under a new ownership epoch.

        ``epoch`` must be greater than each request's stored epoch (the same epoch with the same
        ``new_c_id_p`` is an idempotent retry); otherwise StaleOwner, and no request is moved.
        """
        ...

    def update_many(self, updates: Sequence[ProgressUpdate]) -> dict[str, StoreError]:
        """Several ``update_progress`` calls in one round (the tracker's batch).

        Each update is judged on its own, by ``update_progress``'s rules; the refused ones
        are returned as ``{r_id: error}`` (StaleOwner, UnknownRequest, StoreError) and the
        others are written. Only StoreUnavailable raises, and then nothing is written.
        """
        ...

    def reassign_many(
        self, moves: Mapping[str, Sequence[str]], *, epoch: int, from_c_id_p: str | None = None
    ) -> None:
        """Several ``reassign`` calls under one epoch in one batch: ``moves[new_c_id_p] = r_ids``.

        The rules are ``reassign``'s, over the whole batch: every request is checked before any
        is written, so one StaleOwner (or UnknownRequest) moves none. An rID under two owners
        raises StoreError. Backends do it in one round of reads and writes (one transaction on
        SQLite; one fence read and one tablet on IoTDB). ``from_c_id_p`` is a hint (the
        failover moves one lost CD's requests): a backend may read less with it, and a
        request that turns out to be elsewhere is still judged on its real owner.
        """
        ...

    def owned(
        self, *, c_id_p: str, statuses: Sequence[RequestStatus] | None = None
    ) -> list[Ownership]:
        """The requests ``c_id_p`` processes now, without their routes (sorted by rID).

        What the failover needs to bin-pack a lost CD's requests, cheaper than ``list``.
        """
        ...

    def get(self, r_id: str) -> Request | None: ...

    def get_many(self, r_ids: Sequence[str]) -> dict[str, Request]:
        """The current state of each known rID of ``r_ids`` (unknown ones left out), read in
        a few bounded queries rather than one per request (a failover's take-over)."""
        ...

    def list(
        self, *, c_id_p: str | None = None, statuses: Sequence[RequestStatus] | None = None
    ) -> list[Request]:
        """Current state of requests, filtered by processing coordinator and status."""
        ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class ZoneChange:
    """One operator change of the safe zones, kept so a restarted (or later) CD applies it.

    ``kind`` ``"added"``: ``key`` is the zone id, ``payload`` the zone (``id``, ``lat``,
    ``lon``, ``name``, ``added_by``). ``kind`` ``"perimeter"``: ``key`` is ``"perimeter"``,
    ``payload`` the last ``UpdatePerimeter`` applied (``version_id``, ``geojson``,
    ``t_wall_s``), which carries the closed zones' no-go discs (an open zone has none).
    The newest change of each key wins.
    """

    key: str
    kind: str
    payload: dict[str, Any]
    t_wall_s: float


@runtime_checkable
class ZoneChangeLog(Protocol):
    """The safe-zone changes of the fleet, in the same datastore as its requests."""

    def put_zone_change(self, change: ZoneChange) -> None:
        """Record ``change`` (it replaces the change of the same key)."""
        ...

    def zone_changes(self) -> list[ZoneChange]:
        """The newest change of each key, oldest first."""
        ...
