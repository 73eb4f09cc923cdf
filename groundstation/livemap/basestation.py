"""``aeroresq gs serve --map HOST:PORT``: the base station's own live map.

The base station knows the fire in force, the safe zones, every fire report and every
lost drone (its BaseStation RPCs); those go on the map as they arrive. Drones and
evacuees appear where a feed gives them (an emulation's ``--map``, a replay).
"""

from __future__ import annotations

import json
import time
from typing import Any

from groundstation.livemap.app import announce, basemap_loader
from groundstation.livemap.outdir import load_safe_zones, mark_burnt, perimeter_features
from groundstation.livemap.server import LiveMapServer, MapConfig
from groundstation.livemap.state import LiveState
from missions.fires import safe_zones_path
from missions.perimeter import Perimeter


def attach_map(svc: Any, cfg: MapConfig, *, perimeter: Perimeter | None) -> LiveMapServer:
    """Serve a map fed by ``svc`` (a BaseStationService): its fire reports and lost drones."""
    state = LiveState(title="AeroResQ base station")
    t0 = time.time()
    fire = perimeter.fire.lower() if perimeter is not None else None
    if perimeter is not None:
        feature = json.loads(json.dumps(perimeter.to_feature()))
        known = fire if fire in ("paradise", "palisades") else None
        state.set_perimeters(perimeter_features(known, feature), in_force=perimeter.version_id)
        if known:
            state.set_safe_zones(load_safe_zones(safe_zones_path(known)))
            mark_burnt(state)
    chained_fire, chained_lost = svc.on_fire_report, svc.on_lost_drone

    def on_fire(msg: Any) -> None:
        state.add_fire_report(
            {
                "sd": msg.sd_id,
                "lat": msg.location.lat_deg,
                "lon": msg.location.lon_deg,
                "label": msg.label,
                "t_s": round(time.time() - t0, 1),
            }
        )
        if chained_fire is not None:
            chained_fire(msg)

    def on_lost(msg: Any) -> None:
        with state.lock():
            d = state.drone(msg.drone_id, role=msg.role)
            d.lost, d.lost_at_s, d.lost_reason = True, round(time.time() - t0, 1), msg.reason
        state.add_event(
            "failure", f"{msg.drone_id} lost (reported by {msg.reported_by}): {msg.reason}"
        )
        if chained_lost is not None:
            chained_lost(msg)

    svc.on_fire_report, svc.on_lost_drone = on_fire, on_lost
    known_fire = fire if fire in ("paradise", "palisades") else None
    server = LiveMapServer(state, cfg, basemap=basemap_loader(None, known_fire)).start()
    announce(server)
    return server
