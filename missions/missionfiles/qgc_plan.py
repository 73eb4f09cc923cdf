"""QGroundControl ``.plan`` JSON: mission, geofence and rally points; errors name the JSON path."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from missions.fence import Fence
from missions.items import (
    GLOBAL_FRAMES,
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL_INT,
    MissionItem,
    deg_to_e7,
)
from missions.missionfiles.fields import (
    deg,
    file_frame,
    get_field,
    latlon_field,
    load_json,
    mem_frame,
    param_json,
)
from missions.missionfiles.model import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_TYPE_QUADROTOR,
    MissionFile,
    MissionFileError,
)


def plan_dict(m: MissionFile) -> dict[str, Any]:
    """The QGC ``.plan`` JSON object of a mission file."""
    m.validate()
    home = m.items[0]
    items_json = []
    for it in m.items[1:]:
        glob = it.frame in GLOBAL_FRAMES
        p5 = deg(it.x) if glob else float(it.x)
        p6 = deg(it.y) if glob else float(it.y)
        items_json.append(
            {
                "AMSLAltAboveTerrain": None,
                "Altitude": float(it.z),
                "AltitudeMode": 1,
                "autoContinue": bool(it.autocontinue),
                "command": it.command,
                "doJumpId": it.seq,
                "frame": file_frame(it.frame),
                "params": [
                    param_json(it.param1),
                    param_json(it.param2),
                    param_json(it.param3),
                    param_json(it.param4),
                    p5,
                    p6,
                    float(it.z),
                ],
                "type": "SimpleItem",
            }
        )
    fence: dict[str, Any] = {"circles": [], "polygons": [], "version": 2}
    if m.fence is not None:
        fence["polygons"] = [
            {
                "inclusion": True,
                "polygon": [[lat, lon] for lat, lon in m.fence.inclusion],
                "version": 1,
            }
        ]
        fence["aeroresq_max_alt_m"] = m.fence.max_alt_m
    return {
        "fileType": "Plan",
        "geoFence": fence,
        "groundStation": "AeroResQ",
        "mission": {
            "cruiseSpeed": m.cruise_speed_mps,
            "firmwareType": m.firmware_type,
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": m.hover_speed_mps,
            "items": items_json,
            "plannedHomePosition": [home.lat_deg, home.lon_deg, float(home.z)],
            "vehicleType": m.vehicle_type,
            "version": 2,
        },
        "rallyPoints": {"points": [[lat, lon, alt] for lat, lon, alt in m.rally], "version": 2},
        "version": 1,
    }


def write_plan(path: str | Path, m: MissionFile) -> None:
    """Write a QGroundControl ``.plan`` file."""
    Path(path).write_text(json.dumps(plan_dict(m), indent=2) + "\n")


def parse_plan(data: Any, *, source: str = "<plan>") -> MissionFile:
    """A :class:`MissionFile` from a parsed ``.plan`` object; errors name the JSON path."""
    if not isinstance(data, Mapping) or data.get("fileType") != "Plan":
        raise MissionFileError(f'{source}: fileType: expected "Plan" (is this a QGC .plan file?)')
    mission = get_field(data, "mission", source, dict)
    w = f"{source}: mission"
    home = latlon_field(
        get_field(mission, "plannedHomePosition", w, list), f"{w}.plannedHomePosition", 3
    )
    items = [
        MissionItem(
            seq=0,
            command=MAV_CMD_NAV_WAYPOINT,
            frame=MAV_FRAME_GLOBAL_INT,
            current=1,
            x=deg_to_e7(home[0]),
            y=deg_to_e7(home[1]),
            z=home[2],
        )
    ]
    for i, obj in enumerate(get_field(mission, "items", w, list)):
        wi = f"{w}.items[{i}]"
        kind = get_field(obj, "type", wi, str)
        if kind != "SimpleItem":
            raise MissionFileError(
                f"{wi}.type: {kind!r} items (surveys, corridors) are not supported; only SimpleItem"
            )
        cmd = get_field(obj, "command", wi, int)
        frame = get_field(obj, "frame", wi, int)
        params = get_field(obj, "params", wi, list)
        if len(params) != 7:
            raise MissionFileError(f"{wi}.params: expected 7 values, got {len(params)}")
        pv: list[float] = []
        for k, v in enumerate(params):
            if v is None:
                pv.append(math.nan)
            elif isinstance(v, (int, float)) and not isinstance(v, bool):
                f = float(v) if abs(v) < 1e300 else math.inf
                if not math.isfinite(f):  # null is the file's NaN; Infinity/NaN tokens are not
                    raise MissionFileError(f"{wi}.params[{k}]: {v!r} is not a finite number")
                pv.append(f)
            else:
                raise MissionFileError(f"{wi}.params[{k}]: expected a number or null, got {v!r}")
        auto = obj.get("autoContinue", True)
        if not isinstance(auto, bool):
            raise MissionFileError(f"{wi}.autoContinue: expected true or false, got {auto!r}")
        if frame in GLOBAL_FRAMES:
            if math.isnan(pv[4]) or math.isnan(pv[5]):
                raise MissionFileError(
                    f"{wi}.params[4:6]: a positioned item needs latitude and longitude"
                )
            if not (-90.0 <= pv[4] <= 90.0 and -180.0 <= pv[5] <= 180.0):
                raise MissionFileError(
                    f"{wi}.params[4:6]: latitude/longitude {pv[4]}, {pv[5]} out of range"
                )
            x, y = deg_to_e7(pv[4]), deg_to_e7(pv[5])
        else:
            x = 0 if math.isnan(pv[4]) else int(pv[4])
            y = 0 if math.isnan(pv[5]) else int(pv[5])
        z = 0.0 if math.isnan(pv[6]) else pv[6]
        items.append(
            MissionItem(
                seq=i + 1,
                command=cmd,
                frame=mem_frame(frame),
                autocontinue=int(auto),
                param1=pv[0],
                param2=pv[1],
                param3=pv[2],
                param4=pv[3],
                x=x,
                y=y,
                z=z,
            )
        )
    fence = None
    gf = data.get("geoFence")
    if gf is not None:
        polys = get_field(gf, "polygons", f"{source}: geoFence", list)
        incl = [p for p in polys if isinstance(p, Mapping) and p.get("inclusion", True)]
        if len(polys) != len(incl):
            raise MissionFileError(
                f"{source}: geoFence.polygons: exclusion polygons are not supported"
            )
        if len(incl) > 1:
            raise MissionFileError(
                f"{source}: geoFence.polygons: expected at most one inclusion polygon, "
                f"got {len(incl)}"
            )
        if gf.get("circles"):
            raise MissionFileError(f"{source}: geoFence.circles: circular fences are not supported")
        if incl:
            wp = f"{source}: geoFence.polygons[0]"
            verts = [
                latlon_field(v, f"{wp}.polygon[{k}]", 2)
                for k, v in enumerate(get_field(incl[0], "polygon", wp, list))
            ]
            max_alt = gf.get("aeroresq_max_alt_m", 120.0)
            if not isinstance(max_alt, (int, float)) or isinstance(max_alt, bool):
                raise MissionFileError(f"{source}: geoFence.aeroresq_max_alt_m: expected a number")
            fence = Fence(inclusion=[(v[0], v[1]) for v in verts], max_alt_m=float(max_alt))
    rally: list[tuple[float, float, float]] = []
    rp = data.get("rallyPoints")
    if rp is not None:
        for k, v in enumerate(get_field(rp, "points", f"{source}: rallyPoints", list)):
            a = latlon_field(v, f"{source}: rallyPoints.points[{k}]", 3)
            rally.append((a[0], a[1], a[2]))
    meta: dict[str, float] = {}
    for key, default in (
        ("cruiseSpeed", 5.0),
        ("hoverSpeed", 5.0),
        ("vehicleType", MAV_TYPE_QUADROTOR),
        ("firmwareType", MAV_AUTOPILOT_ARDUPILOTMEGA),
    ):
        v = mission.get(key, default)
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            raise MissionFileError(f"{w}.{key}: expected a number, got {v!r}")
        meta[key] = float(v)
    return MissionFile(
        items=items,
        fence=fence,
        rally=rally,
        cruise_speed_mps=meta["cruiseSpeed"],
        hover_speed_mps=meta["hoverSpeed"],
        vehicle_type=int(meta["vehicleType"]),
        firmware_type=int(meta["firmwareType"]),
    )


def read_plan(path: str | Path) -> MissionFile:
    """Read a QGroundControl ``.plan`` file."""
    return parse_plan(load_json(path), source=str(path))
