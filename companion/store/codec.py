"""Shared by every backend: the fencing rules and the text encoding of list fields."""

from __future__ import annotations

import json
import math
import uuid
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

from companion.store.base import LatLon, Request, RequestStatus, StaleOwner, StoreError


def latlons_to_json(points: Sequence[LatLon]) -> str:
    """``[[lat, lon], ...]`` as compact JSON text."""
    return json.dumps([[float(a), float(b)] for a, b in points], separators=(",", ":"))


def latlons_from_json(text: str | None) -> list[LatLon]:
    if not text:
        return []
    return [(float(p[0]), float(p[1])) for p in json.loads(text)]


def stamps_to_json(stamps: dict[str, float]) -> str:
    return json.dumps({str(k): float(v) for k, v in stamps.items()}, separators=(",", ":"))


def stamps_from_json(text: str | None) -> dict[str, float]:
    return {str(k): float(v) for k, v in json.loads(text).items()} if text else {}


def request_fields(r: Request) -> dict[str, Any]:
    """``r`` as the flat values every backend stores, by field name (lists and stamps as JSON).

    A backend writes them in its own column order; :func:`request_from_fields` reads them back.
    """
    f = r.lambda_f
    return {
        "r_id": r.r_id,
        "epoch": int(r.epoch),
        "t_d_s": float(r.t_d_s),
        "t_e_s": r.t_e_s,
        "lambda_d_lat": float(r.lambda_d[0]),
        "lambda_d_lon": float(r.lambda_d[1]),
        "lambda_s": latlons_to_json(r.lambda_s),
        "s_id": r.s_id,
        "c_id_e": r.c_id_e,
        "c_id_p": r.c_id_p,
        "lambda_esc": latlons_to_json(r.lambda_esc),
        "lambda_f_lat": None if f is None else float(f[0]),
        "lambda_f_lon": None if f is None else float(f[1]),
        "t_f_s": r.t_f_s,
        "ind": int(r.ind),
        "len_m": float(r.len_m),
        "status": r.status.value,
        "safe_zone_id": r.safe_zone_id,
        "reroutes": int(r.reroutes),
        "stamps": stamps_to_json(r.stamps),
        "travel_mode": r.travel_mode,
    }


class Fields(Protocol):
    """Stored fields by name: a dict, or a ``sqlite3.Row``."""

    def __getitem__(self, key: str, /) -> Any: ...


def _optional(d: Fields, key: str) -> Any:
    # a field added after the first schema: absent from older rows (sqlite3.Row: IndexError)
    try:
        return d[key]
    except (KeyError, IndexError):
        return None


def request_from_fields(
    d: Fields,
    *,
    r_id: str | None = None,
    epoch: int | None = None,
    c_id_p: str | None = None,
) -> Request:
    """The request stored as :func:`request_fields` ``d``; ``r_id``, ``epoch``, ``c_id_p``
    given when the backend keeps ownership apart (IoTDB's owner log)."""
    f_lat = d["lambda_f_lat"]
    return Request(
        r_id=str(d["r_id"]) if r_id is None else r_id,
        t_d_s=float(d["t_d_s"]),
        t_e_s=d["t_e_s"],
        lambda_d=(float(d["lambda_d_lat"]), float(d["lambda_d_lon"])),
        lambda_s=latlons_from_json(d["lambda_s"]),
        s_id=str(d["s_id"]),
        c_id_e=str(d["c_id_e"]),
        c_id_p=str(d["c_id_p"]) if c_id_p is None else c_id_p,
        lambda_esc=latlons_from_json(d["lambda_esc"]),
        lambda_f=None if f_lat is None else (float(f_lat), float(d["lambda_f_lon"])),
        t_f_s=d["t_f_s"],
        ind=int(d["ind"]),
        len_m=float(d["len_m"]),
        status=check_status(d["status"]),
        safe_zone_id=d["safe_zone_id"],
        epoch=int(d["epoch"]) if epoch is None else epoch,
        reroutes=int(d["reroutes"]),
        stamps=stamps_from_json(d["stamps"]),
        travel_mode=_optional(d, "travel_mode") or None,
    )


def validate(request: Request) -> None:
    """Refuse a request a backend could not store faithfully (typed, before anything is written)."""
    if not request.r_id or "'" in request.r_id:
        raise StoreError(f"invalid rID {request.r_id!r}: must be non-empty and quote-free")
    for name in ("s_id", "c_id_e", "c_id_p"):
        if not getattr(request, name):
            raise StoreError(f"request {request.r_id}: {name} is empty")
    if not isinstance(request.status, RequestStatus):
        raise StoreError(
            f"request {request.r_id}: status {request.status!r} is not a RequestStatus"
        )
    if request.epoch < 0:
        raise StoreError(f"request {request.r_id}: epoch {request.epoch} < 0")
    if not math.isfinite(request.t_d_s):
        raise StoreError(f"request {request.r_id}: t_d_s {request.t_d_s} is not finite")


def check_put(stored_epoch: int | None, request: Request) -> None:
    if stored_epoch is not None and request.epoch < stored_epoch:
        raise StaleOwner(
            f"put of {request.r_id} at epoch {request.epoch} refused: "
            f"the store holds epoch {stored_epoch}"
        )


def check_progress(r_id: str, stored_epoch: int, epoch: int) -> None:
    if epoch < stored_epoch:
        raise StaleOwner(
            f"update of {r_id} at epoch {epoch} refused: the request was moved "
            f"(stored epoch {stored_epoch})"
        )
    if epoch > stored_epoch:
        raise StoreError(
            f"update of {r_id} at epoch {epoch}: the store only knows epoch "
            f"{stored_epoch} (reassign first)"
        )


def reassign_action(
    r_id: str, stored_epoch: int, stored_c_id_p: str, *, new_c_id_p: str, epoch: int
) -> bool:
    """True: write the move; False: already done (idempotent retry). Raises StaleOwner."""
    if epoch == stored_epoch and stored_c_id_p == new_c_id_p:
        return False
    if epoch <= stored_epoch:
        raise StaleOwner(
            f"reassign of {r_id} to {new_c_id_p} at epoch {epoch} refused: the store "
            f"holds epoch {stored_epoch} (owner {stored_c_id_p})"
        )
    return True


def flatten_moves(moves: Mapping[str, Sequence[str]]) -> dict[str, str]:
    """``{new_c_id_p: r_ids}`` -> ``{r_id: new_c_id_p}``; an rID sent to two owners is refused."""
    out: dict[str, str] = {}
    for cd, r_ids in moves.items():
        if not cd:
            raise StoreError("reassign_many: empty new_c_id_p")
        if isinstance(r_ids, str):
            raise StoreError(f"reassign_many: the rIDs for {cd} must be a sequence, not a string")
        for r_id in r_ids:
            prev = out.setdefault(r_id, cd)
            if prev != cd:
                raise StoreError(f"reassign_many: {r_id} moved to both {prev} and {cd}")
    return out


def check_status(status: Any) -> RequestStatus:
    try:
        return RequestStatus(status)
    except ValueError as e:
        raise StoreError(f"unknown request status {status!r}") from e


def id_wall_ms(r_id: str) -> int | None:
    """The creation time (wall ms) a UUIDv7 rID carries, or None for any other rID.

    >>> from companion.store.base import Request
    >>> import time
    >>> abs(id_wall_ms(Request.new_id()) - time.time() * 1000) < 5000
    True
    >>> id_wall_ms("r-1") is None
    True
    """
    try:
        u = uuid.UUID(r_id)
    except ValueError:
        return None
    return (u.int >> 80) if u.version == 7 else None
