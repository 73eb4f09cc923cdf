"""Proposing safe zones for a fire; a person reviews the result and commits it.

Three methods, best first (each candidate's ``method`` property says which):

``osm-amenity``
    Schools, hospitals, fire stations, community centres, parks and large
    parking lots (≥ ``min_parking_m2``) from an OSM XML file (osmnx features),
    at least ``margin_m`` outside the perimeter.
``road-node``
    Where the data has no amenities (the GraphML road graphs): graph nodes on
    major roads (trunk, primary, secondary, tertiary) between ``min_m`` and
    ``max_m`` outside the final perimeter, spread out by farthest-first.
``road-exit``
    The graph node at the map edge of a named egress road (Paradise: Skyway
    toward Chico, Clark Rd, Pentz Rd and Neal Rd toward Oroville).
``perimeter-ring``
    With no road data at all: points on the ring ``ring_m`` outside the
    perimeter, spread out, inside the fire's study box.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np
import shapely
from numpy.typing import NDArray

from groundstation.groundmap.osm import OSMReadError, highway_of
from missions.errors import InputError, MissingDataError
from missions.geodesy import LocalENU
from missions.perimeter import Perimeter

AMENITY_TAGS: dict[str, bool | str | list[str]] = {
    "amenity": [
        "school",
        "hospital",
        "fire_station",
        "community_centre",
        "parking",
        "college",
        "university",
    ],
    "leisure": ["park"],
}
MAJOR_ROADS = frozenset(
    {
        "trunk",
        "primary",
        "secondary",
        "tertiary",
        "trunk_link",
        "primary_link",
        "secondary_link",
        "tertiary_link",
    }
)
PARADISE_EXITS = ("Skyway", "Clark Road", "Pentz Road", "Neal Road")


def _enu(perimeter: Perimeter) -> LocalENU:
    return perimeter.local_enu()


def _fire_enu(perimeter: Perimeter, enu: LocalENU) -> Any:
    def tx(xy: NDArray[np.float64]) -> NDArray[np.float64]:
        e, n = enu.to_en(xy[:, 1], xy[:, 0])
        return np.column_stack([e, n])

    return shapely.transform(perimeter.geometry, tx)


def distances_to_fire_m(
    perimeter: Perimeter, lat: NDArray[np.float64], lon: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Metres from each point to the fire (0 inside)."""
    enu = _enu(perimeter)
    fire = _fire_enu(perimeter, enu)
    e, n = enu.to_en(lat, lon)
    return np.asarray(shapely.distance(fire, shapely.points(e, n)), dtype=np.float64)


def farthest_first(e: NDArray[np.float64], n: NDArray[np.float64], k: int) -> list[int]:
    """``k`` indices spread out: start at the first point, then always the farthest from those chosen."""
    if len(e) == 0:
        return []
    chosen = [0]
    d = np.hypot(e - e[0], n - n[0])
    while len(chosen) < min(k, len(e)):
        i = int(np.argmax(d))
        if d[i] <= 0:
            break
        chosen.append(i)
        d = np.minimum(d, np.hypot(e - e[i], n - n[i]))
    return chosen


def _feature(
    i: int, lat: float, lon: float, name: str, method: str, source: str, **extra: Any
) -> dict[str, Any]:
    props = {
        "id": f"sz{i:02d}",
        "name": name,
        "method": method,
        "source": source,
        "lat": round(lat, 6),
        "lon": round(lon, 6),
        **extra,
    }
    return {
        "type": "Feature",
        "geometry": {"type": "Point", "coordinates": [round(lon, 6), round(lat, 6)]},
        "properties": props,
    }


def amenity_candidates(
    osm_path: str | Path,
    perimeter: Perimeter,
    *,
    margin_m: float = 500.0,
    bbox_wsen: tuple[float, float, float, float] | None = None,
    min_parking_m2: float = 2000.0,
) -> list[dict[str, Any]]:
    """Amenities of an OSM XML file outside the fire + margin, as candidate dicts."""
    # deferred: loads PIL, geopandas, matplotlib, ... only when needed
    import osmnx as ox

    p = Path(osm_path)
    if not p.exists():
        raise MissingDataError(f"{p}: no such OSM file")
    try:
        gdf = ox.features_from_xml(p, tags=AMENITY_TAGS)
    except ox._errors.InsufficientResponseError:
        return []
    except Exception as exc:  # osmnx raises many types on bad XML
        raise OSMReadError(f"{p}: cannot read OSM features: {exc}") from exc
    if gdf.empty:
        return []
    enu = _enu(perimeter)
    out: list[dict[str, Any]] = []
    for (_etype, osmid), row in gdf.iterrows():
        geom = row.geometry
        if geom is None or geom.is_empty:
            continue
        c = geom.representative_point() if geom.geom_type != "Point" else geom
        kind = row.get("amenity") if isinstance(row.get("amenity"), str) else row.get("leisure")
        if not isinstance(kind, str):
            continue
        if kind == "parking":
            area = shapely.area(
                shapely.transform(geom, lambda xy: np.column_stack(enu.to_en(xy[:, 1], xy[:, 0])))
            )
            if area < min_parking_m2:
                continue
        lat, lon = float(c.y), float(c.x)
        if bbox_wsen is not None:
            w, s, e, n = bbox_wsen
            if not (w <= lon <= e and s <= lat <= n):
                continue
        out.append(
            {
                "lat": lat,
                "lon": lon,
                "kind": kind,
                "osmid": int(osmid),
                "name": str(row.get("name"))
                if isinstance(row.get("name"), str)
                else kind.replace("_", " "),
            }
        )
    if not out:
        return []
    d = distances_to_fire_m(
        perimeter, np.array([c["lat"] for c in out]), np.array([c["lon"] for c in out])
    )
    return [
        dict(c, distance_to_fire_m=round(float(x), 1))
        for c, x in zip(out, d, strict=True)
        if x >= margin_m
    ]


def road_candidates(
    G: nx.MultiDiGraph,
    perimeter: Perimeter,
    *,
    min_m: float = 500.0,
    max_m: float = 2000.0,
    n: int = 8,
    region: Any = None,
) -> list[dict[str, Any]]:
    """Major-road nodes ``min_m``..``max_m`` outside the fire, spread out (farthest-first)."""
    nodes: dict[int, str] = {}
    for u, v, d in G.edges(data=True):
        if highway_of(d) in MAJOR_ROADS:
            name = d.get("name")
            label = (name[0] if isinstance(name, list) else name) or highway_of(d)
            nodes.setdefault(int(u), str(label))
            nodes.setdefault(int(v), str(label))
    if not nodes:
        return []
    ids = np.array(list(nodes), dtype=np.int64)
    lat = np.array([float(G.nodes[i]["y"]) for i in ids])
    lon = np.array([float(G.nodes[i]["x"]) for i in ids])
    d = distances_to_fire_m(perimeter, lat, lon)
    keep = (d >= min_m) & (d <= max_m)
    if region is not None:
        keep &= np.asarray(shapely.contains_xy(region, lon, lat))
    idx = np.flatnonzero(keep)
    if len(idx) == 0:
        return []
    enu = _enu(perimeter)
    e, nn = enu.to_en(lat[idx], lon[idx])
    # start from the candidate farthest from the fire, then spread
    order = np.argsort(-d[idx], kind="stable")
    picks = farthest_first(e[order], nn[order], n)
    out = []
    for j in picks:
        k = int(idx[order[j]])
        out.append(
            {
                "lat": float(lat[k]),
                "lon": float(lon[k]),
                "name": f"{nodes[int(ids[k])]} (road node)",
                "osmid": int(ids[k]),
                "distance_to_fire_m": round(float(d[k]), 1),
            }
        )
    return out


def exit_candidates(
    G: nx.MultiDiGraph,
    perimeter: Perimeter,
    roads: Sequence[str] = PARADISE_EXITS,
    *,
    toward: str = "sw",
) -> list[dict[str, Any]]:
    """The node of each named road closest to the graph's edge on the ``toward`` side(s)."""
    lat_all = np.array([float(d["y"]) for _, d in G.nodes(data=True)])
    lon_all = np.array([float(d["x"]) for _, d in G.nodes(data=True)])
    w, s, e, n = lon_all.min(), lat_all.min(), lon_all.max(), lat_all.max()
    m_lat = 111_195.0
    m_lon = m_lat * math.cos(math.radians((s + n) / 2))
    out = []
    for road in roads:
        cands: set[int] = set()
        for u, v, d in G.edges(data=True):
            name = d.get("name")
            names = name if isinstance(name, list) else [name]
            if any(isinstance(x, str) and road.lower() in x.lower() for x in names):
                cands.update((int(u), int(v)))
        if not cands:
            continue
        best, best_score = None, math.inf
        for c in cands:
            la, lo = float(G.nodes[c]["y"]), float(G.nodes[c]["x"])
            gaps = {
                "s": (la - s) * m_lat,
                "w": (lo - w) * m_lon,
                "n": (n - la) * m_lat,
                "e": (e - lo) * m_lon,
            }
            score = min(gaps[k] for k in toward)
            if score < best_score:
                best, best_score = c, score
        assert best is not None
        la, lo = float(G.nodes[best]["y"]), float(G.nodes[best]["x"])
        out.append(
            {
                "lat": la,
                "lon": lo,
                "name": f"{road} exit at the map edge",
                "osmid": best,
                "distance_to_map_edge_m": round(best_score, 1),
            }
        )
    if out:
        d = distances_to_fire_m(
            perimeter, np.array([c["lat"] for c in out]), np.array([c["lon"] for c in out])
        )
        out = [dict(c, distance_to_fire_m=round(float(x), 1)) for c, x in zip(out, d, strict=True)]
    return out


def ring_candidates(
    perimeter: Perimeter,
    *,
    ring_m: float = 1000.0,
    n: int = 8,
    bbox_wsen: tuple[float, float, float, float] | None = None,
) -> list[dict[str, Any]]:
    """Points on the ring ``ring_m`` outside the fire, spread out, inside ``bbox_wsen``."""
    if ring_m <= 0:
        raise InputError(f"ring_m must be > 0, got {ring_m}")
    enu = _enu(perimeter)
    fire = _fire_enu(perimeter, enu)
    # outer rings only: the rings around holes lie in unburned islands inside the fire
    grown = shapely.get_parts(shapely.buffer(fire, ring_m))
    rings = [shapely.get_exterior_ring(g) for g in grown]
    pts = np.concatenate(
        [shapely.line_interpolate_point(r, np.arange(0, r.length, 25.0)) for r in rings]
    )
    xy = shapely.get_coordinates(pts)
    lat, lon = enu.to_latlon(xy[:, 0], xy[:, 1])
    keep = np.ones(len(lat), dtype=bool)
    if bbox_wsen is not None:
        w, s, e, nn = bbox_wsen
        keep = (lon >= w) & (lon <= e) & (lat >= s) & (lat <= nn)
    idx = np.flatnonzero(keep)
    picks = farthest_first(xy[idx, 0], xy[idx, 1], n)
    return [
        {
            "lat": float(lat[idx[j]]),
            "lon": float(lon[idx[j]]),
            "name": f"{ring_m:.0f} m outside the perimeter",
            "distance_to_fire_m": float(ring_m),
        }
        for j in picks
    ]


def to_feature_collection(
    groups: Sequence[tuple[str, str, list[dict[str, Any]]]],
    *,
    fire: str,
    perimeter: Perimeter,
    review: str = "",
    min_spacing_m: float = 300.0,
) -> dict[str, Any]:
    """Candidates of several methods as one reviewed-file-shaped FeatureCollection."""
    feats: list[dict[str, Any]] = []
    kept: list[tuple[float, float]] = []
    enu = _enu(perimeter)
    for method, source, cands in groups:
        for c in cands:
            e, n = enu.to_en(c["lat"], c["lon"])
            if any(math.hypot(float(e) - a, float(n) - b) < min_spacing_m for a, b in kept):
                continue  # the same place found by two methods
            kept.append((float(e), float(n)))
            extra = {k: v for k, v in c.items() if k not in ("lat", "lon", "name")}
            feats.append(
                _feature(len(feats) + 1, c["lat"], c["lon"], c["name"], method, source, **extra)
            )
    return {
        "type": "FeatureCollection",
        "properties": {"fire": fire, "perimeter_version": perimeter.version_id, "review": review},
        "features": feats,
    }
