"""The ground map at run time: a road graph in flat arrays, pruned by a fire perimeter.

:func:`load_groundmap` reads the artifact of ``aeroresq gs groundmap build``; its format
(``aeroresq-groundmap/1``: the arrays, their shapes and meanings) is
:mod:`missions.groundmap_artifact`, shared with the builder in ``groundstation.groundmap``.

Pruning (:meth:`GroundMap.with_fire`) happens on every perimeter version, so it is
vectorised: the edge LineStrings live in a local metric frame
(:class:`missions.geodesy.LocalENU`) in an STRtree built once per map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from shapely.geometry.base import BaseGeometry

from missions.errors import InputError
from missions.geodesy import LocalENU
from missions.groundmap_artifact import (
    FORMAT,
    REQUIRED_ARRAYS,
    GroundMapError,
    arcs_from_edges,
    read_artifact,
)
from missions.perimeter import Perimeter

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


class GroundMap:
    """A walkable road graph with per-edge length and uphill gain, in flat arrays.

    Build one with :func:`load_groundmap` (from an artifact folder) or
    :meth:`from_arrays` (synthetic graphs, tests).
    """

    def __init__(self, arrays: dict[str, NDArray[Any]], meta: dict[str, Any]) -> None:
        missing = [k for k in REQUIRED_ARRAYS if k not in arrays]
        if missing:
            raise GroundMapError(f"ground map lacks arrays {missing}")
        self.meta = meta
        self.node_lat_deg: FloatArray = np.asarray(arrays["node_lat_deg"], np.float64)
        self.node_lon_deg: FloatArray = np.asarray(arrays["node_lon_deg"], np.float64)
        self.node_osmid: IntArray = np.asarray(arrays["node_osmid"], np.int64)
        self.node_elev_m: FloatArray = np.asarray(arrays["node_elev_m"], np.float64)
        self.edge_u: IntArray = np.asarray(arrays["edge_u"], np.int64)
        self.edge_v: IntArray = np.asarray(arrays["edge_v"], np.int64)
        self.edge_length_m: FloatArray = np.asarray(arrays["edge_length_m"], np.float64)
        self.edge_gain_fwd_m: FloatArray = np.asarray(arrays["edge_gain_fwd_m"], np.float64)
        self.edge_gain_rev_m: FloatArray = np.asarray(arrays["edge_gain_rev_m"], np.float64)
        self.edge_highway: IntArray = np.asarray(arrays["edge_highway"], np.int64)
        self.geom_offsets: IntArray = np.asarray(arrays["geom_offsets"], np.int64)
        self.geom_lat_deg: FloatArray = np.asarray(arrays["geom_lat_deg"], np.float64)
        self.geom_lon_deg: FloatArray = np.asarray(arrays["geom_lon_deg"], np.float64)
        self.arc_indptr: IntArray = np.asarray(arrays["arc_indptr"], np.int64)
        self.arc_dst: IntArray = np.asarray(arrays["arc_dst"], np.int64)
        self.arc_edge: IntArray = np.asarray(arrays["arc_edge"], np.int64)
        self.arc_rev: BoolArray = np.asarray(arrays["arc_rev"], np.bool_)
        self._check()
        e = self.n_edges
        self.edge_speed_kph: FloatArray = np.asarray(
            arrays.get("edge_speed_kph", np.full(e, np.nan)), np.float64
        )
        self.edge_lanes: FloatArray = np.asarray(arrays.get("edge_lanes", np.ones(e)), np.float64)
        if len(self.edge_speed_kph) != e or len(self.edge_lanes) != e:
            raise GroundMapError("edge_speed_kph/edge_lanes differ in length from the edges")
        if "edge_bbox_wsen" in arrays:
            self.__dict__["edge_bbox_deg"] = np.asarray(arrays["edge_bbox_wsen"], np.float64)
        lat0 = meta.get("enu_origin_deg", [None, None])[0]
        lon0 = meta.get("enu_origin_deg", [None, None])[1]
        if lat0 is None or lon0 is None:
            lat0 = float((self.node_lat_deg.min() + self.node_lat_deg.max()) / 2)
            lon0 = float((self.node_lon_deg.min() + self.node_lon_deg.max()) / 2)
        self.enu = LocalENU(lat0_deg=float(lat0), lon0_deg=float(lon0))
        self.node_e_m, self.node_n_m = self.enu.to_en(self.node_lat_deg, self.node_lon_deg)
        self.arc_src: IntArray = np.repeat(
            np.arange(self.n_nodes, dtype=np.int64), np.diff(self.arc_indptr)
        )
        self.arc_length_m: FloatArray = self.edge_length_m[self.arc_edge]
        self.arc_gain_m: FloatArray = np.where(
            self.arc_rev, self.edge_gain_rev_m[self.arc_edge], self.edge_gain_fwd_m[self.arc_edge]
        )

    def _check(self) -> None:
        n, e = len(self.node_lat_deg), len(self.edge_u)
        problems = []
        if not (len(self.node_lon_deg) == len(self.node_osmid) == len(self.node_elev_m) == n):
            problems.append("node arrays differ in length")
        if not (
            len(self.edge_v)
            == len(self.edge_length_m)
            == len(self.edge_gain_fwd_m)
            == len(self.edge_gain_rev_m)
            == e
        ):
            problems.append("edge arrays differ in length")
        if len(self.geom_offsets) != e + 1:
            problems.append(f"geom_offsets has {len(self.geom_offsets)} entries, expected {e + 1}")
        elif e and self.geom_offsets[-1] != len(self.geom_lat_deg):
            problems.append("geom_offsets do not end at the vertex count")
        if len(self.arc_indptr) != n + 1 or (n and self.arc_indptr[-1] != len(self.arc_dst)):
            problems.append("arc_indptr does not match the node/arc counts")
        if e and (self.edge_u.min() < 0 or max(self.edge_u.max(), self.edge_v.max()) >= n):
            problems.append("edge end points out of range")
        if e and (not np.all(np.isfinite(self.edge_length_m)) or self.edge_length_m.min() < 0):
            problems.append("edge lengths must be finite and >= 0")
        if problems:
            raise GroundMapError("inconsistent ground map: " + "; ".join(problems))

    @classmethod
    def from_arrays(
        cls, arrays: dict[str, NDArray[Any]], meta: dict[str, Any] | None = None
    ) -> GroundMap:
        """A map from in-memory arrays; the ``arc_*`` arrays are derived when absent."""
        a = dict(arrays)
        if "arc_indptr" not in a:
            a.update(
                arcs_from_edges(
                    len(a["node_lat_deg"]),
                    np.asarray(a["edge_u"], np.int64),
                    np.asarray(a["edge_v"], np.int64),
                )
            )
        n_e = len(a["edge_u"])
        a.setdefault("edge_highway", np.zeros(n_e, np.int64))
        a.setdefault("node_elev_m", np.zeros(len(a["node_lat_deg"])))
        a.setdefault("node_osmid", np.arange(len(a["node_lat_deg"]), dtype=np.int64))
        return cls(a, dict(meta or {"format": FORMAT}))

    # sizes -----------------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        return len(self.node_lat_deg)

    @property
    def n_edges(self) -> int:
        return len(self.edge_u)

    @property
    def n_arcs(self) -> int:
        return len(self.arc_dst)

    # spatial indexes, built once per map --------------------------------------
    @cached_property
    def kdtree(self) -> cKDTree:
        """Nodes in the local metric frame."""
        return cKDTree(np.column_stack([self.node_e_m, self.node_n_m]))

    @cached_property
    def node_tree(self) -> shapely.STRtree:
        return shapely.STRtree(shapely.points(self.node_e_m, self.node_n_m))

    @cached_property
    def edge_lines_enu(self) -> NDArray[np.object_]:
        """One shapely LineString per edge, in metres (local ENU)."""
        ge, gn = self.enu.to_en(self.geom_lat_deg, self.geom_lon_deg)
        counts = np.diff(self.geom_offsets)
        idx = np.repeat(np.arange(self.n_edges), counts)
        lines = shapely.linestrings(np.column_stack([ge, gn]), indices=idx)
        return np.asarray(lines, dtype=object)

    @cached_property
    def edge_tree(self) -> shapely.STRtree:
        return shapely.STRtree(self.edge_lines_enu)

    @cached_property
    def edge_bbox_deg(self) -> FloatArray:
        """(E, 4) west, south, east, north of each edge's geometry."""
        starts = self.geom_offsets[:-1]
        return np.column_stack(
            [
                np.minimum.reduceat(self.geom_lon_deg, starts),
                np.minimum.reduceat(self.geom_lat_deg, starts),
                np.maximum.reduceat(self.geom_lon_deg, starts),
                np.maximum.reduceat(self.geom_lat_deg, starts),
            ]
        )

    def warm(self) -> GroundMap:
        """Build the spatial indexes now rather than on the first query."""
        _ = self.kdtree, self.edge_tree, self.node_tree
        return self

    # geometry helpers -------------------------------------------------------
    def edge_vertices(self, edge: int, *, reverse: bool = False) -> list[tuple[float, float]]:
        """The ``(lat, lon)`` vertices of one edge, in walking order."""
        a, b = int(self.geom_offsets[edge]), int(self.geom_offsets[edge + 1])
        pts = list(
            zip(self.geom_lat_deg[a:b].tolist(), self.geom_lon_deg[a:b].tolist(), strict=True)
        )
        return pts[::-1] if reverse else pts

    def arc_between(self, u: int, v: int) -> int:
        """The cheapest-length arc u → v (parallel edges are merged at build time)."""
        a, b = int(self.arc_indptr[u]), int(self.arc_indptr[u + 1])
        hits = np.flatnonzero(self.arc_dst[a:b] == v)
        if len(hits) == 0:
            raise KeyError(f"no arc {u} -> {v}")
        if len(hits) > 1:
            return a + int(hits[np.argmin(self.arc_length_m[a + hits])])
        return a + int(hits[0])

    def bbox_wsen(self) -> tuple[float, float, float, float]:
        return (
            float(self.node_lon_deg.min()),
            float(self.node_lat_deg.min()),
            float(self.node_lon_deg.max()),
            float(self.node_lat_deg.max()),
        )

    def fire_to_enu(self, fire: Perimeter | BaseGeometry) -> BaseGeometry:
        """A (lon, lat) fire geometry in this map's metric frame."""
        geom = fire.geometry if isinstance(fire, Perimeter) else fire
        enu = self.enu

        def _tx(xy: NDArray[np.float64]) -> NDArray[np.float64]:
            e, n = enu.to_en(xy[:, 1], xy[:, 0])
            return np.column_stack([e, n])

        return shapely.transform(geom, _tx)

    def with_fire(
        self, fire: Perimeter | BaseGeometry | None, *, buffer_m: float = 0.0
    ) -> PrunedMap:
        """This map with every node inside the fire (+ ``buffer_m``) and every edge crossing it removed.

        Parameters
        ----------
        fire : Perimeter or shapely geometry in (lon, lat), or None
            The fire version; None keeps the whole map.
        buffer_m : float
            Safety margin around the fire in metres.
        """
        if buffer_m < 0 or not math.isfinite(buffer_m):
            raise InputError(f"buffer_m must be a finite number >= 0, got {buffer_m}")
        node_removed = np.zeros(self.n_nodes, dtype=bool)
        edge_removed = np.zeros(self.n_edges, dtype=bool)
        version = getattr(fire, "version_id", "geometry") if fire is not None else "no-fire"
        if fire is None:
            return PrunedMap(
                self,
                None,
                np.empty(0, dtype=object),
                None,
                node_removed,
                edge_removed,
                buffer_m,
                version,
            )
        fire_enu = self.fire_to_enu(fire)
        # the fire's polygons one by one, tested with "within buffer_m" (GEOS dwithin on
        # prepared polygons): no buffer is ever computed, and no union of the parts is needed
        parts = np.asarray(shapely.get_parts(fire_enu), dtype=object)
        tree = shapely.STRtree(parts)
        shapely.prepare(parts)  # per-request tests run part-vs-line with the (large) part prepared
        if len(parts):
            kw = _predicate(buffer_m)
            _, hit_nodes = self.node_tree.query(parts, **kw)
            node_removed[hit_nodes] = True
            _, hit_edges = self.edge_tree.query(parts, **kw)
            edge_removed[hit_edges] = True
        # an edge touching a removed node is gone too (its geometry may stop short of the node)
        edge_removed |= node_removed[self.edge_u] | node_removed[self.edge_v]
        return PrunedMap(self, fire_enu, parts, tree, node_removed, edge_removed, buffer_m, version)


@dataclass
class PrunedMap:
    """A ground map with one fire version applied.

    ``fire_enu`` is the fire in the map's metric frame; ``zone_parts`` are its
    polygons (indexed by ``zone_tree``). A point is "in the fire" when it lies
    within ``buffer_m`` of one of them.
    """

    groundmap: GroundMap
    fire_enu: BaseGeometry | None
    zone_parts: NDArray[np.object_]
    zone_tree: shapely.STRtree | None
    node_removed: BoolArray
    edge_removed: BoolArray
    buffer_m: float
    version_id: str
    _cache: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def arc_ok(self) -> BoolArray:
        if "arc_ok" not in self._cache:
            self._cache["arc_ok"] = ~self.edge_removed[self.groundmap.arc_edge]
        ok: BoolArray = self._cache["arc_ok"]
        return ok

    @property
    def zone_enu(self) -> BaseGeometry | None:
        """The fire grown by the buffer as one geometry (for maps; computed on demand)."""
        if self.fire_enu is None:
            return None
        if "zone" not in self._cache:
            self._cache["zone"] = (
                shapely.buffer(self.fire_enu, self.buffer_m) if self.buffer_m > 0 else self.fire_enu
            )
        zone: BaseGeometry = self._cache["zone"]
        return zone

    @property
    def n_nodes_kept(self) -> int:
        return int((~self.node_removed).sum())

    @property
    def n_edges_kept(self) -> int:
        return int((~self.edge_removed).sum())

    def _hits(self, geoms: NDArray[np.object_]) -> BoolArray:
        """Which of ``geoms`` touch the fire (+ buffer).

        The tree only narrows by bounding box; the exact test then runs with
        the fire polygon as the *prepared* side, which for a fire of thousands
        of vertices is what keeps a request under a millisecond.
        """
        out = np.zeros(len(geoms), dtype=bool)
        if self.zone_tree is None or len(geoms) == 0:
            return out
        b = self.buffer_m
        boxes = (
            geoms
            if b <= 0
            else np.asarray(
                shapely.buffer(shapely.envelope(geoms), b, quad_segs=1, join_style="mitre"),
                dtype=object,
            )
        )
        i, t = self.zone_tree.query(boxes)
        if len(i):
            parts = self.zone_parts[t]
            hit = (
                shapely.dwithin(parts, geoms[i], b)
                if b > 0
                else shapely.intersects(parts, geoms[i])
            )
            out[i[hit]] = True
        return out

    def _touches(self, geom: BaseGeometry) -> bool:
        return bool(self._hits(np.asarray([geom], dtype=object))[0])

    def inside_fire(self, lat_deg: float, lon_deg: float) -> bool:
        """Whether a point is inside the fire or its safety buffer."""
        e, n = self.groundmap.enu.to_en(lat_deg, lon_deg)
        return self._touches(shapely.points(float(e), float(n)))

    def segment_crosses_fire(self, e0: float, n0: float, e1: float, n1: float) -> bool:
        """Whether a straight walk between two metric points touches the fire (+ buffer)."""
        return self._touches(shapely.linestrings([[e0, n0], [e1, n1]]))

    def segments_cross_fire(
        self, e0: float, n0: float, e1: FloatArray, n1: FloatArray
    ) -> BoolArray:
        """For each straight walk from one point to many, whether it touches the fire (+ buffer)."""
        out = np.zeros(len(e1), dtype=bool)
        if self.zone_tree is None or len(e1) == 0:
            return out
        coords = np.empty((len(e1), 2, 2))
        coords[:, 0, 0], coords[:, 0, 1] = e0, n0
        coords[:, 1, 0], coords[:, 1, 1] = e1, n1
        return self._hits(np.asarray(shapely.linestrings(coords), dtype=object))

    def summary(self) -> dict[str, int]:
        gm = self.groundmap
        return {
            "nodes": gm.n_nodes,
            "edges": gm.n_edges,
            "nodes_kept": self.n_nodes_kept,
            "edges_kept": self.n_edges_kept,
        }


def _predicate(buffer_m: float) -> dict[str, Any]:
    if buffer_m > 0:
        return {"predicate": "dwithin", "distance": buffer_m}
    return {"predicate": "intersects"}


def load_groundmap(path: str | Path) -> GroundMap:
    """Load a ground-map artifact written by ``aeroresq gs groundmap build``.

    ``path`` is the artifact folder or its ``groundmap.npz``; errors are those of
    :func:`missions.groundmap_artifact.read_artifact`.
    """
    arrays, meta = read_artifact(path)
    return GroundMap(arrays, meta)
