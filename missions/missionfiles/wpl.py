"""QGC WPL 110 text (``.waypoints``: Mission Planner, MAVProxy ``wp load``): one line per item."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from missions.items import (
    GLOBAL_FRAMES,
    MissionItem,
    deg_to_e7,
)
from missions.missionfiles.fields import deg, file_frame, mem_frame, num_text
from missions.missionfiles.model import MissionFile, MissionFileError

WPL_HEADER = "QGC WPL 110"


def wpl_text(items: Sequence[MissionItem]) -> str:
    """The QGC WPL 110 text of a mission (home first)."""
    lines = [WPL_HEADER]
    for it in items:
        f = file_frame(it.frame)
        if it.frame in GLOBAL_FRAMES:
            x, y = f"{deg(it.x):.7f}", f"{deg(it.y):.7f}"
        else:
            x, y = str(it.x), str(it.y)
        lines.append(
            "\t".join(
                [
                    str(it.seq),
                    str(it.current),
                    str(f),
                    str(it.command),
                    num_text(it.param1),
                    num_text(it.param2),
                    num_text(it.param3),
                    num_text(it.param4),
                    x,
                    y,
                    num_text(it.z),
                    str(it.autocontinue),
                ]
            )
        )
    return "\n".join(lines) + "\n"


def write_wpl(path: str | Path, items: Sequence[MissionItem]) -> None:
    """Write a ``.waypoints`` file (Mission Planner / MAVProxy ``wp load``)."""
    MissionFile(items=list(items)).validate()
    Path(path).write_text(wpl_text(items))


_WPL_FIELDS = (
    "seq",
    "current",
    "frame",
    "command",
    "param1",
    "param2",
    "param3",
    "param4",
    "x/latitude",
    "y/longitude",
    "z/altitude",
    "autocontinue",
)


def parse_wpl(text: str, *, source: str = "<text>") -> list[MissionItem]:
    """Parse QGC WPL 110 text; errors name the line and field."""
    lines = text.splitlines()
    if not lines or lines[0].strip() != WPL_HEADER:
        got = lines[0].strip() if lines else ""
        raise MissionFileError(f"{source}, line 1: expected header {WPL_HEADER!r}, got {got!r}")
    items: list[MissionItem] = []
    for lineno, raw in enumerate(lines[1:], start=2):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        a = line.split()
        if len(a) != 12:
            raise MissionFileError(f"{source}, line {lineno}: expected 12 fields, got {len(a)}")
        vals: list[float] = []
        for k, s in enumerate(a):
            try:
                vals.append(float(s))
            except ValueError:
                raise MissionFileError(
                    f"{source}, line {lineno}, field {k + 1} ({_WPL_FIELDS[k]}): "
                    f"not a number: {s!r}"
                ) from None
        for k, v in enumerate(vals):
            # NaN params mean "unchanged" in MAVLink; an infinite or NaN position never does.
            if math.isinf(v) or (math.isnan(v) and not 4 <= k <= 7):
                raise MissionFileError(
                    f"{source}, line {lineno}, field {k + 1} ({_WPL_FIELDS[k]}): "
                    f"{a[k]!r} is not a finite number"
                )
        for k in (0, 1, 2, 3, 11):
            if not vals[k].is_integer():
                raise MissionFileError(
                    f"{source}, line {lineno}, field {k + 1} ({_WPL_FIELDS[k]}): "
                    f"expected an integer, got {a[k]!r}"
                )
        seq = int(vals[0])
        if seq != len(items):
            raise MissionFileError(
                f"{source}, line {lineno}: seq {seq} out of order (expected {len(items)})"
            )
        frame = int(vals[2])
        if frame in GLOBAL_FRAMES:
            lat, lon = vals[8], vals[9]
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                raise MissionFileError(
                    f"{source}, line {lineno}: latitude/longitude {lat}, {lon} out of range"
                )
            x, y = deg_to_e7(lat), deg_to_e7(lon)
        else:
            if not (vals[8].is_integer() and vals[9].is_integer()):
                raise MissionFileError(
                    f"{source}, line {lineno}: x/y of frame {frame} must be integers"
                )
            x, y = int(vals[8]), int(vals[9])
        items.append(
            MissionItem(
                seq=seq,
                command=int(vals[3]),
                frame=mem_frame(frame),
                current=int(vals[1]),
                autocontinue=int(vals[11]),
                param1=vals[4],
                param2=vals[5],
                param3=vals[6],
                param4=vals[7],
                x=x,
                y=y,
                z=vals[10],
            )
        )
    if not items:
        raise MissionFileError(f"{source}: no items (a WPL file starts with the home item)")
    return items


def read_wpl(path: str | Path) -> list[MissionItem]:
    """Read a ``.waypoints`` file."""
    p = Path(path)
    try:
        text = p.read_text("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFileError(f"{p}: cannot read: {exc}") from exc
    return parse_wpl(text, source=str(p))
