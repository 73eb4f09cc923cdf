"""Of the people with no route, who is truly trapped and who is an artefact of the inputs?

Each person the fleet could not route (on the given fire version, on foot, with
the given safe zones) is put in the first class that explains it:

================  ==============================================================
outside_map       farther than the snap distance from the 8 km ground map
margin            routable once the pruning margin is 0 m (the margin closed them in)
few_safe_places   routable once the documented refuges are added to the exits
moving_fire       routable on an earlier fire version (the fleet found them late)
trapped           none of these: every way from their roads to every refuge and
                  exit crosses the fire version in force
================  ==============================================================

Run: ``python -m sitl.evacuate.trapped --store sqlite:PATH [--at 08:30] [--buffer-m 0]``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from typing import Any

from companion.escape import (
    NoEscapeRoute,
    OutsideGroundMap,
    load_groundmap,
    load_safe_zones,
    make_planner,
)
from companion.escape.groundmap import GroundMap
from companion.escape.route import SafeZone
from missions.cliutil import number
from missions.fires import fire_versions, load_fire, safe_zones_path
from missions.perimeter import Perimeter
from sitl.emulate.report import _open_store

CLASSES = ("outside_map", "margin", "few_safe_places", "moving_fire", "trapped")


def _ok(planner: Any, p: tuple[float, float]) -> str:
    try:
        planner.route(p[0], p[1])
        return "route"
    except OutsideGroundMap:
        return "outside"
    except NoEscapeRoute:
        return "none"


def classify_no_route(
    points: Sequence[tuple[float, float]],
    *,
    groundmap: GroundMap,
    zones: Sequence[SafeZone],
    fire: Perimeter,
    earlier: Perimeter | None,
    buffer_m: float,
) -> dict[str, Any]:
    """Counts per class for the ``points`` that get no route with exits only (see module notes)."""
    exits = [z for z in zones if z.kind == "exit"]
    base = make_planner("fast", groundmap, exits, perimeter=fire, buffer_m=buffer_m)
    no_margin = make_planner("fast", groundmap, exits, perimeter=fire, buffer_m=0.0)
    all_zones = make_planner("fast", groundmap, zones, perimeter=fire, buffer_m=buffer_m)
    before = (
        make_planner("fast", groundmap, zones, perimeter=earlier, buffer_m=buffer_m)
        if earlier is not None
        else None
    )
    counts = {c: 0 for c in CLASSES}
    routed = 0
    for p in points:
        got = _ok(base, p)
        if got == "route":
            routed += 1
            continue
        if got == "outside":
            counts["outside_map"] += 1
        elif buffer_m > 0 and _ok(no_margin, p) == "route":
            counts["margin"] += 1
        elif _ok(all_zones, p) == "route":
            counts["few_safe_places"] += 1
        elif before is not None and _ok(before, p) == "route":
            counts["moving_fire"] += 1
        else:
            counts["trapped"] += 1
    return {
        "people": len(points),
        "routed_to_exits": routed,
        "no_route": len(points) - routed,
        "classes": counts,
        "fire": fire.version_id,
        "earlier": earlier.version_id if earlier is not None else None,
        "buffer_m": buffer_m,
    }


def main(argv: Sequence[str] | None = None) -> int:
    # deferred: loads networkx only when needed
    from groundstation.groundmap.cache import ensure_groundmap

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--store", action="append", required=True, help="store URI(s) of a run")
    ap.add_argument("--fire", default="paradise")
    ap.add_argument("--at", default="08:30", help="the fire version the run routed on")
    ap.add_argument("--buffer-m", type=number(lo=0, what="a margin in metres >= 0"), default=0.0)
    a = ap.parse_args(argv)
    pts: dict[str, tuple[float, float]] = {}
    for uri in a.store:
        st = _open_store(uri)
        try:
            for r in st.list():
                pts[r.r_id] = (float(r.lambda_d[0]), float(r.lambda_d[1]))
        finally:
            st.close()
    fire = load_fire(a.fire, at=a.at)
    vs = [
        v
        for v in fire_versions(a.fire)
        if v.time_utc and fire.time_utc and v.time_utc < fire.time_utc
    ]
    gm = load_groundmap(ensure_groundmap(a.fire, progress=False)).warm()
    zones = load_safe_zones(safe_zones_path(a.fire))
    print(
        json.dumps(
            classify_no_route(
                list(pts.values()),
                groundmap=gm,
                zones=zones,
                fire=fire,
                earlier=vs[-1] if vs else None,
                buffer_m=a.buffer_m,
            ),
            indent=1,
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
