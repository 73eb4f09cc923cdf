"""The ground-map artifact's format, read and written: ``aeroresq-groundmap/1``.

The artifact is written by ``aeroresq gs groundmap build`` (``groundstation.groundmap``)
as a folder with ``groundmap.npz`` (arrays) and ``groundmap.json`` (metadata). Its
layout, format ``aeroresq-groundmap/1``:

================== ======= ==========================================================
array              shape   meaning
================== ======= ==========================================================
node_lat_deg       (N,)    node latitude
node_lon_deg       (N,)    node longitude
node_osmid         (N,)    OSM node id (or a synthetic id)
node_elev_m        (N,)    node elevation (0 with ``--flat``)
edge_u, edge_v     (E,)    end nodes of each undirected edge; geometry runs u → v
edge_length_m      (E,)    haversine length along the geometry
edge_gain_fwd_m    (E,)    summed climbs walking u → v (sampled along the geometry); with
                           a slope grid as the source: ∫tan(slope)ds, both ways alike
edge_gain_rev_m    (E,)    summed climbs walking v → u
edge_highway       (E,)    index into ``meta["highway_classes"]``
edge_speed_kph     (E,)    car speed: OSM maxspeed, else class mean (optional; NaN unknown)
edge_lanes         (E,)    lanes per direction from OSM ``lanes`` (optional; default 1)
geom_offsets       (E+1,)  edge i's vertices are ``geom_*[geom_offsets[i]:geom_offsets[i+1]]``
geom_lat_deg/lon   (G,)    edge vertices, first = u, last = v
arc_indptr         (N+1,)  CSR over directed arcs (two per edge: people on foot walk
arc_dst            (2E,)   both ways on every road, also one-way roads of a drive graph)
arc_edge           (2E,)   the edge each arc walks
arc_rev            (2E,)   True when the arc walks the edge v → u
edge_bbox_wsen     (E, 4)  each edge geometry's west, south, east, north (optional)
================== ======= ==========================================================

The builder (``groundstation.groundmap.build``) writes it; the coordinators load it
(``companion.escape.groundmap``); both go through this module.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from missions.errors import InputError, MissingDataError

FORMAT = "aeroresq-groundmap/1"
NPZ_NAME = "groundmap.npz"
META_NAME = "groundmap.json"
GEOJSON_NAME = "groundmap.geojson"

REQUIRED_ARRAYS = (
    "node_lat_deg",
    "node_lon_deg",
    "node_osmid",
    "node_elev_m",
    "edge_u",
    "edge_v",
    "edge_length_m",
    "edge_gain_fwd_m",
    "edge_gain_rev_m",
    "edge_highway",
    "geom_offsets",
    "geom_lat_deg",
    "geom_lon_deg",
    "arc_indptr",
    "arc_dst",
    "arc_edge",
    "arc_rev",
)


class GroundMapError(InputError):
    """A ground-map artifact is missing pieces, from another format, or inconsistent."""


def arcs_from_edges(
    n_nodes: int, edge_u: NDArray[np.int64], edge_v: NDArray[np.int64]
) -> dict[str, NDArray[Any]]:
    """The CSR arc arrays (two arcs per undirected edge), sorted by source node."""
    e = np.arange(len(edge_u), dtype=np.int64)
    src = np.concatenate([edge_u, edge_v]).astype(np.int64)
    dst = np.concatenate([edge_v, edge_u]).astype(np.int64)
    arc_edge = np.concatenate([e, e])
    arc_rev = np.concatenate([np.zeros(len(e), bool), np.ones(len(e), bool)])
    order = np.argsort(src, kind="stable")
    indptr = np.zeros(n_nodes + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=n_nodes), out=indptr[1:])
    return {
        "arc_indptr": indptr,
        "arc_dst": dst[order],
        "arc_edge": arc_edge[order],
        "arc_rev": arc_rev[order],
    }


def artifact_paths(path: str | Path) -> tuple[Path, Path]:
    """The ``.npz`` and metadata paths of the artifact at ``path`` (its folder or its npz)."""
    p = Path(path)
    if p.is_dir():
        return p / NPZ_NAME, p / META_NAME
    if p.name.endswith(".npz"):
        return p, p.with_name(META_NAME) if p.name == NPZ_NAME else p.with_suffix(".json")
    raise GroundMapError(f"{p}: expected a ground-map folder or its {NPZ_NAME}")


def read_artifact(path: str | Path) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
    """The arrays and metadata of the ground-map artifact at ``path`` (its folder, or its npz).

    Raises
    ------
    MissingDataError
        The files are not there.
    GroundMapError
        They are not a ground map of this format.
    """
    npz, meta_path = artifact_paths(path)
    if not npz.exists():
        raise MissingDataError(
            f"{npz}: no ground map here; build one with "
            "`aeroresq gs groundmap build --fire F --osm FILE --out DIR`"
        )
    meta: dict[str, Any] = {}
    if meta_path.exists():
        try:
            meta = json.loads(meta_path.read_text("utf-8"))
        except json.JSONDecodeError as exc:
            raise GroundMapError(f"{meta_path}: not JSON: {exc.msg} at line {exc.lineno}") from exc
        if meta.get("format") != FORMAT:
            raise GroundMapError(
                f"{meta_path}: format {meta.get('format')!r}, this version reads {FORMAT!r}; "
                "rebuild the ground map"
            )
    try:
        with np.load(npz, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise GroundMapError(f"{npz}: not a readable .npz ground map: {exc}") from exc
    return arrays, meta


def write_artifact_arrays(out_dir: Path, arrays: dict[str, NDArray[Any]]) -> None:
    """Write the artifact's arrays (``groundmap.npz``) into ``out_dir`` (made if missing)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    np.savez(out_dir / NPZ_NAME, **arrays)  # type: ignore[arg-type]


def write_artifact_meta(out_dir: Path, meta: dict[str, Any]) -> None:
    """Write the artifact's metadata (``groundmap.json``) into ``out_dir``."""
    (out_dir / META_NAME).write_text(json.dumps(meta, indent=1))
