"""The offline base map: the ground map's roads as GeoJSON lines, one feature per road class."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

# Road classes drawn heavier on the page (OSM highway values).
MAJOR = {"motorway", "trunk", "primary", "secondary", "tertiary"}


def roads_geojson(groundmap: str | Path) -> dict[str, Any]:
    """The roads of a ground-map artifact (``aeroresq gs groundmap build``) as a FeatureCollection.

    Each feature is a MultiLineString of one highway class, ``[lon, lat]`` to 5 decimals
    (about a metre), so the page draws thousands of edges without a tile server.
    """
    # deferred: loads scipy, shapely only when needed
    from companion.escape.groundmap import load_groundmap

    gm = load_groundmap(groundmap)
    classes = list(gm.meta.get("highway_classes", []))
    off = gm.geom_offsets
    lon = np.round(gm.geom_lon_deg, 5)
    lat = np.round(gm.geom_lat_deg, 5)
    by_class: dict[str, list[list[list[float]]]] = {}
    for e in range(gm.n_edges):
        a, b = int(off[e]), int(off[e + 1])
        if b - a < 2:
            continue
        hw = int(gm.edge_highway[e])
        name = classes[hw] if 0 <= hw < len(classes) else "road"
        by_class.setdefault(name, []).append(np.column_stack([lon[a:b], lat[a:b]]).tolist())
    w, s, e_, n = gm.bbox_wsen()
    return {
        "type": "FeatureCollection",
        "bbox": [w, s, e_, n],
        "features": [
            {
                "type": "Feature",
                "properties": {"highway": name, "major": name.split("_")[0] in MAJOR},
                "geometry": {"type": "MultiLineString", "coordinates": lines},
            }
            for name, lines in sorted(by_class.items())
        ],
    }
