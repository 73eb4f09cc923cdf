"""Building a ground-map artifact from an OSM road graph and elevation.

Steps: read (``osm.read_osm_graph``) → keep the chosen network → clip to the
fire bbox + buffer → merge into an undirected foot graph → keep its largest
connected component → lengths along the geometry → uphill gain sampled
along the geometry → write ``groundmap.npz`` + ``groundmap.json`` (format
documented in ``missions.groundmap_artifact``) and a GeoJSON of the graph as
pruned by the build's perimeter.

**People walk both ways.** Evacuees are on foot, so every road is walkable in
both directions, also the one-way streets of a drive graph: each undirected
edge gives two arcs with their own uphill gain. Parallel edges between the
same two nodes are merged, keeping the shortest.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import logging
import math
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from tqdm import tqdm

from companion.escape.groundmap import GroundMap
from groundstation.groundmap.elevation import (
    DemElevation,
    ElevationSource,
    FlatElevation,
    climbs_m,
    densify,
)
from groundstation.groundmap.osm import filter_network, highway_of
from groundstation.groundmap.speeds import add_car_speeds, lanes_per_direction
from groundstation.groundmap.terrain import SlopeTerrain
from missions.errors import InputError, MissingDataError
from missions.geodesy import EARTH_RADIUS_M, haversine_m_vec
from missions.groundmap_artifact import (
    FORMAT,
    GEOJSON_NAME,
    write_artifact_arrays,
    write_artifact_meta,
)
from missions.perimeter import Perimeter

log = logging.getLogger(__name__)

DEFAULT_CLIP_BUFFER_M = 3000.0
DEFAULT_SAMPLE_M = 10.0


@dataclass
class BuildResult:
    """What a build wrote and what it saw."""

    out_dir: Path
    meta: dict[str, Any]
    arrays: dict[str, NDArray[Any]] = field(repr=False)

    @property
    def counts(self) -> dict[str, int]:
        c: dict[str, int] = self.meta["counts"]
        return c


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def buffered_bbox(
    bbox_wsen: tuple[float, float, float, float], buffer_m: float
) -> tuple[float, float, float, float]:
    """A (west, south, east, north) box grown by ``buffer_m`` on every side."""
    w, s, e, n = bbox_wsen
    dlat = math.degrees(buffer_m / EARTH_RADIUS_M)
    dlon = dlat / max(1e-6, math.cos(math.radians((s + n) / 2)))
    return (w - dlon, s - dlat, e + dlon, n + dlat)


def _progress(total: int, desc: str, enabled: bool) -> tqdm:
    return tqdm(
        total=total, desc=desc, file=sys.stderr, disable=not enabled, leave=False, unit="step"
    )


def graph_arrays(
    G: nx.MultiDiGraph,
    *,
    clip_wsen: tuple[float, float, float, float] | None,
    progress: bool = False,
) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
    """The undirected foot graph of ``G`` (clipped, largest component) as flat arrays."""
    ids = np.fromiter(G.nodes, dtype=np.int64, count=len(G))
    lat = np.array([float(G.nodes[n]["y"]) for n in G.nodes], dtype=np.float64)
    lon = np.array([float(G.nodes[n]["x"]) for n in G.nodes], dtype=np.float64)
    elev = np.array([float(G.nodes[n].get("elevation", np.nan)) for n in G.nodes], dtype=np.float64)
    keep = np.ones(len(ids), dtype=bool)
    if clip_wsen is not None:
        w, s, e, n = clip_wsen
        keep = (lon >= w) & (lon <= e) & (lat >= s) & (lat <= n)
    index = {int(i): k for k, i in enumerate(ids)}
    best: dict[
        tuple[int, int], tuple[float, int, int, list[tuple[float, float]], str, float, float]
    ] = {}
    bar = _progress(G.number_of_edges(), "edges", progress)
    for u, v, d in G.edges(data=True):
        bar.update()
        iu, iv = index[int(u)], index[int(v)]
        if iu == iv or not (keep[iu] and keep[iv]):
            continue
        geom = d.get("geometry")
        if geom is not None and len(geom.coords) >= 2:
            coords = [(float(c[1]), float(c[0])) for c in geom.coords]
            # orient from u to v, and end exactly on the nodes
            du = (coords[0][0] - lat[iu]) ** 2 + (coords[0][1] - lon[iu]) ** 2
            dv = (coords[0][0] - lat[iv]) ** 2 + (coords[0][1] - lon[iv]) ** 2
            if dv < du:
                coords.reverse()
            coords[0] = (lat[iu], lon[iu])
            coords[-1] = (lat[iv], lon[iv])
        else:
            coords = [(lat[iu], lon[iu]), (lat[iv], lon[iv])]
        a = np.asarray(coords)
        length = float(haversine_m_vec(a[:-1, 0], a[:-1, 1], a[1:, 0], a[1:, 1]).sum())
        key = (min(iu, iv), max(iu, iv))
        if key not in best or length < best[key][0]:
            best[key] = (
                length,
                iu,
                iv,
                coords,
                highway_of(d),
                float(d.get("speed_kph", math.nan)),
                lanes_per_direction(d),
            )
    bar.close()
    if not best:
        raise InputError("no edges left inside the clip box: does the OSM file cover this fire?")
    edges = list(best.values())
    eu = np.array([e[1] for e in edges], dtype=np.int64)
    ev = np.array([e[2] for e in edges], dtype=np.int64)
    # largest connected component of the foot graph
    n_all = len(ids)
    adj = coo_matrix((np.ones(len(eu)), (eu, ev)), shape=(n_all, n_all))
    _, labels = connected_components(adj, directed=False)
    used = np.zeros(n_all, dtype=bool)
    used[eu] = True
    used[ev] = True
    counts = np.bincount(labels[used], minlength=labels.max() + 1)
    main = int(np.argmax(counts))
    node_keep = used & (labels == main)
    edge_keep = node_keep[eu]
    new_index = np.full(n_all, -1, dtype=np.int64)
    new_index[node_keep] = np.arange(int(node_keep.sum()))
    edges = [e for e, k in zip(edges, edge_keep, strict=True) if k]
    classes = sorted({e[4] for e in edges})
    cls_index = {c: i for i, c in enumerate(classes)}
    geom_counts = np.array([len(e[3]) for e in edges], dtype=np.int64)
    geom = np.array([p for e in edges for p in e[3]], dtype=np.float64)
    arrays: dict[str, NDArray[Any]] = {
        "node_lat_deg": lat[node_keep],
        "node_lon_deg": lon[node_keep],
        "node_osmid": ids[node_keep],
        "node_elev_m": elev[node_keep],
        "edge_u": new_index[np.array([e[1] for e in edges], dtype=np.int64)],
        "edge_v": new_index[np.array([e[2] for e in edges], dtype=np.int64)],
        "edge_length_m": np.array([e[0] for e in edges], dtype=np.float64),
        "edge_highway": np.array([cls_index[e[4]] for e in edges], dtype=np.int64),
        "edge_speed_kph": np.array([e[5] for e in edges], dtype=np.float64),
        "edge_lanes": np.array([e[6] for e in edges], dtype=np.float64),
        "geom_offsets": np.concatenate([[0], np.cumsum(geom_counts)]).astype(np.int64),
        "geom_lat_deg": geom[:, 0].copy(),
        "geom_lon_deg": geom[:, 1].copy(),
    }
    info = {
        "highway_classes": classes,
        "components": int(labels[used].max() + 1) if used.any() else 0,
        "nodes_clipped": int(keep.sum()),
        "nodes_dropped_off_main_component": int((used & ~node_keep).sum()),
    }
    return arrays, info


def elevation_source(
    G: nx.MultiDiGraph,
    *,
    dem: str | Path | None,
    flat: bool,
    slope: str | Path | None = None,
) -> ElevationSource | SlopeTerrain | str:
    """A DEM if given, else the graph's node elevations (``"nodes"``), else a slope grid
    (climb = ∫tan(slope)ds, an undirected upper bound), else flat with ``--flat``."""
    if dem is not None:
        return DemElevation(dem)
    if len(G) and all("elevation" in d for _, d in G.nodes(data=True)):
        return "nodes"
    if slope is not None:
        return SlopeTerrain.load(slope)
    if flat:
        log.warning(
            "no DEM and no node elevations: the ground map is FLAT (gain 0 everywhere); "
            "routes then minimise length only"
        )
        return FlatElevation()
    raise MissingDataError(
        "the graph has no node elevations and no DEM was given: pass --dem FILE "
        "(a GeoTIFF or SRTM .hgt covering the fire bbox, e.g. SRTM tile N34W119 for the LA "
        "fires) or --flat to build without elevation"
    )


def add_gains(
    arrays: dict[str, NDArray[Any]],
    source: ElevationSource | SlopeTerrain | str,
    *,
    sample_m: float = DEFAULT_SAMPLE_M,
) -> None:
    """``edge_gain_fwd_m``/``edge_gain_rev_m`` (and DEM node heights) into ``arrays``."""
    lat, lon, off = arrays["geom_lat_deg"], arrays["geom_lon_deg"], arrays["geom_offsets"]
    lat0 = float((lat.min() + lat.max()) / 2)
    m_lat = math.pi * EARTH_RADIUS_M / 180.0
    s_lat, s_lon, s_off, frac = densify(
        lat,
        lon,
        off,
        sample_m=sample_m,
        m_per_deg_lat=m_lat,
        m_per_deg_lon=m_lat * math.cos(math.radians(lat0)),
    )
    if isinstance(source, SlopeTerrain):
        climb = source.climb_m(s_lat, s_lon, s_off)
        arrays["edge_gain_fwd_m"] = climb
        arrays["edge_gain_rev_m"] = climb.copy()
        arrays["node_elev_m"] = np.zeros(len(arrays["node_lat_deg"]))
        return
    if source == "nodes":
        h_u = arrays["node_elev_m"][arrays["edge_u"]]
        h_v = arrays["node_elev_m"][arrays["edge_v"]]
        counts = np.diff(s_off)
        h = np.repeat(h_u, counts) + (np.repeat(h_v, counts) - np.repeat(h_u, counts)) * frac
    else:
        assert not isinstance(source, str)
        h = source.heights_m(s_lat, s_lon)
        arrays["node_elev_m"] = source.heights_m(arrays["node_lat_deg"], arrays["node_lon_deg"])
    up, down = climbs_m(np.asarray(h, np.float64), s_off)
    arrays["edge_gain_fwd_m"] = up
    arrays["edge_gain_rev_m"] = down
    arrays["node_elev_m"] = np.nan_to_num(np.asarray(arrays["node_elev_m"], np.float64), nan=0.0)


def pruned_geojson(groundmap: Any, pruned: Any, *, fire: Perimeter | None) -> dict[str, Any]:
    """The kept edges as LineStrings (and the fire version) for maps."""
    feats: list[dict[str, Any]] = []
    classes = groundmap.meta.get("highway_classes", [])
    off = groundmap.geom_offsets
    for i in np.flatnonzero(~pruned.edge_removed):
        a, b = int(off[i]), int(off[i + 1])
        coords = [
            [round(x, 6), round(y, 6)]
            for x, y in zip(
                groundmap.geom_lon_deg[a:b].tolist(),
                groundmap.geom_lat_deg[a:b].tolist(),
                strict=True,
            )
        ]
        hw = int(groundmap.edge_highway[i])
        feats.append(
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": coords},
                "properties": {
                    "edge": int(i),
                    "length_m": round(float(groundmap.edge_length_m[i]), 2),
                    "gain_fwd_m": round(float(groundmap.edge_gain_fwd_m[i]), 2),
                    "gain_rev_m": round(float(groundmap.edge_gain_rev_m[i]), 2),
                    "highway": classes[hw] if hw < len(classes) else "",
                },
            }
        )
    if fire is not None:
        f = fire.to_feature()
        f["properties"]["role"] = "fire"
        feats.append(f)
    return {"type": "FeatureCollection", "features": feats}


def build_groundmap(
    G: nx.MultiDiGraph,
    *,
    out_dir: str | Path,
    fire: str,
    perimeter: Perimeter | None,
    clip_bbox_wsen: tuple[float, float, float, float] | None,
    network: str = "all",
    dem: str | Path | None = None,
    flat: bool = False,
    slope: str | Path | None = None,
    prune_buffer_m: float = 0.0,
    source: Mapping[str, Any] | None = None,
    from_xml: bool = False,
    sample_m: float = DEFAULT_SAMPLE_M,
    progress: bool = True,
    echo: bool = False,
) -> BuildResult:
    """Build and write a ground-map artifact.

    Parameters
    ----------
    G : networkx.MultiDiGraph
        An osmnx road graph in EPSG:4326.
    out_dir : path
        Folder for ``groundmap.npz``, ``groundmap.json`` and ``groundmap.geojson``.
    fire : str
        Name recorded in the metadata.
    perimeter : Perimeter, optional
        The fire version used for the build's pruning summary and GeoJSON.
    clip_bbox_wsen : tuple, optional
        Keep only nodes inside this (west, south, east, north) box.
    network : {"walk", "drive", "all"}
        Which ways to keep.
    dem, flat, slope
        Climb source: a DEM raster, else graph node elevations, else a slope grid
        (``groundstation.groundmap.terrain``), else flat (``flat=True``).
    prune_buffer_m : float
        Safety buffer of the build-time pruning summary.
    echo : bool
        Print the before/after summary to stdout.
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    n0, e0 = len(G), G.number_of_edges()
    steps = _progress(5, "ground map", progress)
    elev = elevation_source(G, dem=dem, flat=flat, slope=slope)
    G2 = add_car_speeds(filter_network(G, network, drop_untagged=from_xml))
    steps.update()
    arrays, info = graph_arrays(G2, clip_wsen=clip_bbox_wsen, progress=progress)
    steps.update()
    add_gains(arrays, elev, sample_m=sample_m)
    steps.update()
    lat0 = float((arrays["node_lat_deg"].min() + arrays["node_lat_deg"].max()) / 2)
    lon0 = float((arrays["node_lon_deg"].min() + arrays["node_lon_deg"].max()) / 2)
    meta: dict[str, Any] = {
        "format": FORMAT,
        "fire": fire,
        "network": network,
        "two_way_for_pedestrians": True,
        "elevation": elev if isinstance(elev, str) else elev.name,
        "climb": (
            "undirected upper bound ∫tan(slope)ds from a slope grid"
            if isinstance(elev, SlopeTerrain)
            else "signed climbs sampled along the geometry"
        ),
        "car_speeds": "OSM maxspeed, else highway-class mean (osmnx add_edge_speeds)",
        "flat": isinstance(elev, FlatElevation),
        "sample_m": sample_m,
        "clip_bbox_wsen": list(clip_bbox_wsen) if clip_bbox_wsen else None,
        "enu_origin_deg": [lat0, lon0],
        "highway_classes": info["highway_classes"],
        "source": dict(source or {}),
        "built_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "attribution": "© OpenStreetMap contributors (ODbL 1.0)",
    }
    gm = GroundMap.from_arrays(arrays, meta)
    arrays.update({k: getattr(gm, k) for k in ("arc_indptr", "arc_dst", "arc_edge", "arc_rev")})
    arrays["edge_bbox_wsen"] = gm.edge_bbox_deg
    pruned = gm.with_fire(perimeter, buffer_m=prune_buffer_m)
    steps.update()
    meta["counts"] = {
        "input_nodes": n0,
        "input_edges": e0,
        "network_edges": G2.number_of_edges(),
        "clipped_nodes": info["nodes_clipped"],
        "nodes": gm.n_nodes,
        "edges": gm.n_edges,
        "arcs": gm.n_arcs,
        "dropped_off_main_component": info["nodes_dropped_off_main_component"],
        "pruned_nodes_kept": pruned.n_nodes_kept,
        "pruned_edges_kept": pruned.n_edges_kept,
    }
    meta["build_perimeter"] = perimeter.version_id if perimeter is not None else None
    meta["prune_buffer_m"] = prune_buffer_m
    write_artifact_arrays(out, arrays)
    meta["build_s"] = round(time.perf_counter() - t0, 3)
    write_artifact_meta(out, meta)
    (out / GEOJSON_NAME).write_text(json.dumps(pruned_geojson(gm, pruned, fire=perimeter)))
    steps.update()
    steps.close()
    if echo:
        print(format_summary(meta))
    return BuildResult(out, meta, arrays)


def format_summary(meta: Mapping[str, Any]) -> str:
    c = meta["counts"]
    lines = [
        f"ground map for {meta['fire']} ({meta['network']} network, elevation: {meta['elevation']})",
        f"  input graph        {c['input_nodes']:>8,} nodes {c['input_edges']:>8,} directed edges",
        f"  in the clip box    {c['clipped_nodes']:>8,} nodes {c['network_edges']:>8,} directed edges in the "
        f"{meta['network']} network",
        f"  foot graph         {c['nodes']:>8,} nodes {c['edges']:>8,} two-way edges"
        f" ({c['dropped_off_main_component']} nodes off the main component dropped)",
        f"  pruned by fire     {c['pruned_nodes_kept']:>8,} nodes {c['pruned_edges_kept']:>8,} edges kept"
        f"  [{meta.get('build_perimeter')}, buffer {meta.get('prune_buffer_m', 0):g} m]",
        f"  built in {meta['build_s']:.1f} s",
    ]
    if meta.get("flat"):
        lines.append(
            "  WARNING: flat ground map (no DEM, no node elevations): gain is 0 everywhere"
        )
    return "\n".join(lines)
