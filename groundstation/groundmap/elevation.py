"""Elevation for ground maps: a DEM raster, the graph's node elevations, or flat.

Per-edge uphill gain is the sum of the climbs between points sampled along
the edge geometry (every ``sample_m``), not just the end-point difference:
a road over a ridge climbs even when both ends are at the same height.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from missions.errors import InputError, MissingDataError

FloatArray = NDArray[np.float64]


class ElevationError(InputError):
    """A DEM cannot be read or does not cover the ground map."""


class ElevationSource(Protocol):
    name: str

    def heights_m(self, lat_deg: FloatArray, lon_deg: FloatArray) -> FloatArray:
        """Height above the datum at each point."""
        ...


@dataclass
class FlatElevation:
    """Everything at 0 m (``--flat``): costs are then length only."""

    name: str = "flat"

    def heights_m(self, lat_deg: FloatArray, lon_deg: FloatArray) -> FloatArray:
        return np.zeros(len(lat_deg))


class DemElevation:
    """Bilinear heights from a DEM raster (GeoTIFF or SRTM ``.hgt``, any CRS) read with rasterio."""

    def __init__(self, path: str | Path) -> None:
        try:
            # deferred: rasterio is optional (the dem extra)
            import rasterio
        except ImportError as exc:  # pragma: no cover - rasterio is a declared dependency
            raise MissingDataError(
                "reading a DEM needs rasterio: pip install 'aeroresq[dem]'"
            ) from exc
        p = Path(path)
        if not p.exists():
            raise MissingDataError(f"{p}: no such DEM file")
        try:
            self._ds = rasterio.open(p)
        except rasterio.errors.RasterioIOError as exc:
            raise ElevationError(
                f"{p}: not a raster rasterio can read (GeoTIFF, .hgt): {exc}"
            ) from exc
        if self._ds.crs is None:
            raise ElevationError(f"{p}: the raster has no CRS; cannot place it on the map")
        self.path = p
        self.name = f"dem:{p.name}"

    def heights_m(self, lat_deg: FloatArray, lon_deg: FloatArray) -> FloatArray:
        # deferred: rasterio is optional (the dem extra); loads pyproj only when needed
        import rasterio.windows
        from pyproj import Transformer

        ds = self._ds
        if ds.crs.to_epsg() == 4326:
            x, y = np.asarray(lon_deg, float), np.asarray(lat_deg, float)
        else:
            tr = Transformer.from_crs("EPSG:4326", ds.crs, always_xy=True)
            x, y = (np.asarray(a, float) for a in tr.transform(lon_deg, lat_deg))
        inv = ~ds.transform
        col = inv.a * x + inv.b * y + inv.c - 0.5  # fractional pixel, 0 at the first cell's centre
        row = inv.d * x + inv.e * y + inv.f - 0.5
        if len(col) == 0:
            return np.zeros(0)
        outside = (row < -1) | (row > ds.height) | (col < -1) | (col > ds.width)
        if outside.any():
            raise ElevationError(
                f"{self.path}: the DEM (bounds {tuple(round(b, 5) for b in ds.bounds)}) does not "
                f"cover {int(outside.sum())} of {len(col)} sampled points; supply a DEM for the "
                "whole fire bbox"
            )
        r0 = max(int(np.floor(row.min())), 0)
        c0 = max(int(np.floor(col.min())), 0)
        r1 = min(int(np.floor(row.max())) + 2, ds.height)
        c1 = min(int(np.floor(col.max())) + 2, ds.width)
        band = ds.read(1, window=rasterio.windows.Window(c0, r0, c1 - c0, r1 - r0), masked=True)
        arr = np.ma.filled(band.astype(np.float64), np.nan)
        rr = np.clip(row - r0, 0, arr.shape[0] - 1)
        cc = np.clip(col - c0, 0, arr.shape[1] - 1)
        i0 = np.floor(rr).astype(int)
        j0 = np.floor(cc).astype(int)
        i1 = np.minimum(i0 + 1, arr.shape[0] - 1)
        j1 = np.minimum(j0 + 1, arr.shape[1] - 1)
        fr, fc = rr - i0, cc - j0
        h = (
            arr[i0, j0] * (1 - fr) * (1 - fc)
            + arr[i0, j1] * (1 - fr) * fc
            + arr[i1, j0] * fr * (1 - fc)
            + arr[i1, j1] * fr * fc
        )
        bad = ~np.isfinite(h)
        if bad.mean() > 0.01:
            raise ElevationError(
                f"{self.path}: {bad.mean():.0%} of the sampled points fall on no-data cells"
            )
        if bad.any():
            h[bad] = np.nanmedian(h)
        return np.asarray(h, dtype=np.float64)


def densify(
    geom_lat: FloatArray,
    geom_lon: FloatArray,
    offsets: NDArray[np.int64],
    *,
    sample_m: float,
    m_per_deg_lat: float,
    m_per_deg_lon: float,
) -> tuple[FloatArray, FloatArray, NDArray[np.int64], FloatArray]:
    """Points every ≤ ``sample_m`` along each edge's polyline, vertices included.

    Returns (lat, lon, per-edge offsets into them, fraction along the edge).
    """
    n_edges = len(offsets) - 1
    seg_start = np.ones(len(geom_lat), dtype=bool)
    seg_start[offsets[1:] - 1] = False  # an edge's last vertex starts no segment
    i = np.flatnonzero(seg_start)
    dlat = (geom_lat[i + 1] - geom_lat[i]) * m_per_deg_lat
    dlon = (geom_lon[i + 1] - geom_lon[i]) * m_per_deg_lon
    seg_len = np.hypot(dlat, dlon)
    pieces = np.maximum(1, np.ceil(seg_len / sample_m).astype(np.int64))
    seg_edge = np.repeat(np.arange(n_edges), np.diff(offsets) - 1)
    # samples: for each segment its start + interior points; then each edge's last vertex
    rep = np.repeat(np.arange(len(i)), pieces)
    k = np.arange(len(rep)) - np.repeat(np.cumsum(pieces) - pieces, pieces)
    t = k / pieces[rep]
    lat = geom_lat[i[rep]] + (geom_lat[i[rep] + 1] - geom_lat[i[rep]]) * t
    lon = geom_lon[i[rep]] + (geom_lon[i[rep] + 1] - geom_lon[i[rep]]) * t
    samp_edge = seg_edge[rep]
    last = offsets[1:] - 1
    lat = np.concatenate([lat, geom_lat[last]])
    lon = np.concatenate([lon, geom_lon[last]])
    samp_edge = np.concatenate([samp_edge, np.arange(n_edges)])
    # distance along the edge, for node-elevation interpolation
    along_seg = np.concatenate([[0.0], np.cumsum(seg_len)])
    edge_first_seg = np.concatenate([[0], np.cumsum(np.diff(offsets) - 1)])
    d = along_seg[rep] + seg_len[rep] * t - along_seg[edge_first_seg[seg_edge[rep]]]
    total = along_seg[edge_first_seg[1:]] - along_seg[edge_first_seg[:-1]]
    d = np.concatenate([d, total])
    order = np.lexsort((d, samp_edge))
    counts = np.bincount(samp_edge, minlength=n_edges)
    out_off = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    frac = d[order] / np.maximum(np.repeat(total, counts), 1e-9)
    return lat[order], lon[order], out_off, frac


def climbs_m(heights: FloatArray, offsets: NDArray[np.int64]) -> tuple[FloatArray, FloatArray]:
    """Summed climbs per edge walking forward and backward over sampled heights."""
    dh = np.diff(heights)
    # drop the differences that span two edges
    keep = np.ones(len(dh), dtype=bool)
    keep[offsets[1:-1] - 1] = False
    up = np.where(keep, np.maximum(dh, 0.0), 0.0)
    down = np.where(keep, np.maximum(-dh, 0.0), 0.0)
    cum_up = np.concatenate([[0.0], np.cumsum(up)])
    cum_down = np.concatenate([[0.0], np.cumsum(down)])
    a, b = offsets[:-1], offsets[1:] - 1
    return cum_up[b] - cum_up[a], cum_down[b] - cum_down[a]
