"""How mission files spell an item's fields, and typed reads of JSON fields that name the place."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from missions.items import INT_TO_PLAIN_FRAME
from missions.jsontext import loads_bounded
from missions.missionfiles.model import MissionFileError

_FROM_FILE = {v: k for k, v in INT_TO_PLAIN_FRAME.items()}


def file_frame(frame: int) -> int:
    """The frame number files use for in-memory (``_INT``) frame ``frame``."""
    return INT_TO_PLAIN_FRAME.get(frame, frame)


def mem_frame(frame: int) -> int:
    """The in-memory (``_INT``) frame of file frame ``frame``."""
    return _FROM_FILE.get(frame, frame)


def deg(e7: int) -> float:
    """Degrees of a degE7 integer."""
    return e7 / 1e7


def num_text(v: float) -> str:
    """The text of ``v`` that reads back to the same double."""
    # repr() is the shortest text that reads back to the same double
    return "nan" if math.isnan(v) else repr(float(v))


def param_json(v: float) -> float | None:
    return None if math.isnan(v) else float(v)


def get_field(obj: Any, key: str, where: str, kinds: type | tuple[type, ...]) -> Any:
    if not isinstance(obj, Mapping):
        raise MissionFileError(f"{where}: expected an object")
    if key not in obj:
        raise MissionFileError(f"{where}.{key}: missing")
    v = obj[key]
    if isinstance(v, bool) and bool not in (kinds if isinstance(kinds, tuple) else (kinds,)):
        raise MissionFileError(f"{where}.{key}: expected {kinds}, got a boolean")
    if not isinstance(v, kinds):
        raise MissionFileError(
            f"{where}.{key}: expected {getattr(kinds, '__name__', kinds)}, got {type(v).__name__}"
        )
    return v


def latlon_field(v: Any, where: str, n: int) -> list[float]:
    if (
        not isinstance(v, list)
        or len(v) != n
        or not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in v)
    ):
        raise MissionFileError(
            f"{where}: expected [{', '.join(['lat', 'lon', 'alt'][:n])}] numbers, got {v!r}"
        )
    lat, lon = float(v[0]), float(v[1])
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise MissionFileError(f"{where}: latitude/longitude {lat}, {lon} out of range")
    return [float(c) for c in v]


def load_json(path: str | Path) -> Any:
    p = Path(path)
    try:
        text = p.read_text("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFileError(f"{p}: cannot read: {exc}") from exc
    return loads_bounded(text, where=str(p), error=MissionFileError)
