"""Missions as GeoJSON for map viewers: item points, the route, the fence and the rally points."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from missions.fence import Fence
from missions.items import (
    GLOBAL_FRAMES,
    MissionItem,
    deg_to_e7,
)
from missions.missionfiles.fields import (
    deg,
    get_field,
    latlon_field,
    load_json,
    param_json,
)
from missions.missionfiles.model import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_TYPE_QUADROTOR,
    MissionFile,
    MissionFileError,
)


def geojson_dict(m: MissionFile, *, name: str = "mission") -> dict[str, Any]:
    """A FeatureCollection of a mission: items, route, fence and rally points."""
    m.validate()
    feats: list[dict[str, Any]] = []
    for it in m.items:
        props = {
            "role": "item",
            "mission": name,
            "seq": it.seq,
            "command": it.command,
            "frame": it.frame,
            "current": it.current,
            "autocontinue": it.autocontinue,
            "params": [
                param_json(it.param1),
                param_json(it.param2),
                param_json(it.param3),
                param_json(it.param4),
            ],
            "z": float(it.z),
        }
        if it.frame in GLOBAL_FRAMES:
            geom: dict[str, Any] | None = {"type": "Point", "coordinates": [deg(it.y), deg(it.x)]}
        else:
            geom = None
            props["x"], props["y"] = it.x, it.y
        feats.append({"type": "Feature", "properties": props, "geometry": geom})
    path = [[deg(it.y), deg(it.x)] for it in m.items[1:] if it.frame in GLOBAL_FRAMES]
    if len(path) >= 2:
        feats.append(
            {
                "type": "Feature",
                "properties": {"role": "route", "mission": name},
                "geometry": {"type": "LineString", "coordinates": path},
            }
        )
    if m.fence is not None:
        ring = [[lon, lat] for lat, lon in m.fence.inclusion]
        feats.append(
            {
                "type": "Feature",
                "properties": {"role": "fence", "inclusion": True, "max_alt_m": m.fence.max_alt_m},
                "geometry": {"type": "Polygon", "coordinates": [[*ring, ring[0]]]},
            }
        )
    for lat, lon, alt in m.rally:
        feats.append(
            {
                "type": "Feature",
                "properties": {"role": "rally", "alt_m": alt},
                "geometry": {"type": "Point", "coordinates": [lon, lat]},
            }
        )
    return {
        "type": "FeatureCollection",
        "properties": {
            "cruise_speed_mps": m.cruise_speed_mps,
            "hover_speed_mps": m.hover_speed_mps,
            "vehicle_type": m.vehicle_type,
            "firmware_type": m.firmware_type,
        },
        "features": feats,
    }


def write_mission_geojson(path: str | Path, m: MissionFile, *, name: str = "mission") -> None:
    Path(path).write_text(json.dumps(geojson_dict(m, name=name)) + "\n")


def _point(geom: Any, where: str) -> tuple[float, float]:
    if not isinstance(geom, Mapping) or geom.get("type") != "Point":
        raise MissionFileError(f"{where}.geometry: expected a Point")
    c = geom.get("coordinates")
    a = latlon_field(
        [c[1], c[0]] if isinstance(c, list) and len(c) >= 2 else c,
        f"{where}.geometry.coordinates",
        2,
    )
    return a[0], a[1]


def parse_mission_geojson(data: Any, *, source: str = "<geojson>") -> MissionFile:
    """A :class:`MissionFile` from :func:`geojson_dict` output (route features are ignored)."""
    if not isinstance(data, Mapping) or data.get("type") != "FeatureCollection":
        raise MissionFileError(f"{source}: type: expected a FeatureCollection")
    feats = data.get("features")
    if not isinstance(feats, list):
        raise MissionFileError(f"{source}: features: expected a list")
    items: list[MissionItem] = []
    fence: Fence | None = None
    rally: list[tuple[float, float, float]] = []
    for i, f in enumerate(feats):
        w = f"{source}: features[{i}]"
        try:
            fence, rally = _parse_feature(f, w, items, fence, rally)
        except MissionFileError:
            raise
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            raise MissionFileError(
                f"{w}: malformed feature ({type(exc).__name__}: {exc})"
            ) from None
    if not items:
        raise MissionFileError(f"{source}: no features with role 'item'")
    meta = data.get("properties") or {}
    try:
        return MissionFile(
            items=items,
            fence=fence,
            rally=rally,
            cruise_speed_mps=float(meta.get("cruise_speed_mps", 5.0)),
            hover_speed_mps=float(meta.get("hover_speed_mps", 5.0)),
            vehicle_type=int(meta.get("vehicle_type", MAV_TYPE_QUADROTOR)),
            firmware_type=int(meta.get("firmware_type", MAV_AUTOPILOT_ARDUPILOTMEGA)),
        )
    except (TypeError, ValueError) as exc:
        raise MissionFileError(f"{source}: properties: {exc}") from None


def _parse_feature(
    f: Any,
    w: str,
    items: list[MissionItem],
    fence: Fence | None,
    rally: list[tuple[float, float, float]],
) -> tuple[Fence | None, list[tuple[float, float, float]]]:
    """One feature of a mission GeoJSON; appends items, returns the fence and rally so far."""
    props = get_field(f, "properties", w, dict)
    role = props.get("role")
    if role == "item":
        wp = f"{w}.properties"
        frame = get_field(props, "frame", wp, int)
        params = get_field(props, "params", wp, list)
        if len(params) != 4:
            raise MissionFileError(f"{wp}.params: expected 4 values, got {len(params)}")
        pv = [math.nan if v is None else float(v) for v in params]
        if frame in GLOBAL_FRAMES:
            lat, lon = _point(f.get("geometry"), w)
            x, y = deg_to_e7(lat), deg_to_e7(lon)
        else:
            x, y = get_field(props, "x", wp, int), get_field(props, "y", wp, int)
        seq = get_field(props, "seq", wp, int)
        if seq != len(items):
            raise MissionFileError(f"{wp}.seq: {seq} out of order (expected {len(items)})")
        items.append(
            MissionItem(
                seq=seq,
                command=get_field(props, "command", wp, int),
                frame=frame,
                current=get_field(props, "current", wp, int),
                autocontinue=get_field(props, "autocontinue", wp, int),
                param1=pv[0],
                param2=pv[1],
                param3=pv[2],
                param4=pv[3],
                x=x,
                y=y,
                z=float(get_field(props, "z", wp, (int, float))),
            )
        )
    elif role == "fence":
        geom = f.get("geometry")
        if not isinstance(geom, Mapping) or geom.get("type") != "Polygon":
            raise MissionFileError(f"{w}.geometry: the fence must be a Polygon")
        ring = geom["coordinates"][0]
        verts = [
            latlon_field([c[1], c[0]], f"{w}.geometry.coordinates[0][{k}]", 2)
            for k, c in enumerate(ring[:-1])
        ]
        fence = Fence(
            inclusion=[(v[0], v[1]) for v in verts], max_alt_m=float(props.get("max_alt_m", 120.0))
        )
    elif role == "rally":
        lat, lon = _point(f.get("geometry"), w)
        rally.append((lat, lon, float(props.get("alt_m", 0.0))))
    return fence, rally


def read_mission_geojson(path: str | Path) -> MissionFile:
    return parse_mission_geojson(load_json(path), source=str(path))
