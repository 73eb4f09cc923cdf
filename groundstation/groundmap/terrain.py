"""Terrain slope as the climb source when no DEM exists: the shipped LANDFIRE slope grid.

No real DEM of Paradise is reachable offline, but a 30 m LANDFIRE slope raster is
(``missions/data/ATTRIBUTION.md``). A slope raster gives how steep the ground is, not
which way it falls, so the climb it gives an edge is

    climb_m = ∫ tan(slope) ds   along the edge's geometry,

an **upper bound on |Δh|** between any two points of the edge, and the same both
ways (no direction). A road that contours along a hillside is charged the hill's
slope although it stays level, so this over-counts cross-slope roads. A real DEM
(``--dem``) gives the signed climb and always wins over this.

The grid ships as ``.npz`` (int16 degrees, its affine transform and CRS) so the
product reads it with numpy + pyproj only; :func:`clip_geotiff_to_npz` (rasterio,
the ``dem`` extra) made it from the source GeoTIFF.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from missions.errors import InputError, MissingDataError
from missions.geodesy import haversine_m_vec

FloatArray = NDArray[np.float64]
TERRAIN_DIR = Path(__file__).resolve().parents[1] / "data" / "terrain"
SHIPPED_SLOPE = {"paradise": TERRAIN_DIR / "paradise_landfire_slope_30m.npz"}


class TerrainError(InputError):
    """A slope grid is unreadable or does not cover the points asked for."""


class SlopeTerrain:
    """Slope in degrees on a regular grid in a projected CRS; bilinear ``tan(slope)`` at points."""

    def __init__(
        self,
        slope_deg: NDArray[Any],
        *,
        transform: tuple[float, float, float, float, float, float],
        crs: str,
        nodata: float | None = None,
        name: str = "slope",
    ) -> None:
        a = np.asarray(slope_deg, dtype=np.float64)
        if a.ndim != 2 or a.size == 0:
            raise TerrainError(f"{name}: slope grid must be a non-empty 2-D array")
        if nodata is not None:
            a = np.where(a == nodata, np.nan, a)
        if np.nanmax(a) > 90 or np.nanmin(a) < 0:
            raise TerrainError(f"{name}: slope values must be degrees in [0, 90]")
        self.tan = np.tan(np.radians(a))
        self.transform = transform
        self.crs = crs
        self.name = name

    @classmethod
    def load(cls, path: str | Path) -> SlopeTerrain:
        p = Path(path)
        if not p.exists():
            raise MissingDataError(f"{p}: no such slope grid")
        try:
            with np.load(p, allow_pickle=False) as z:
                return cls(
                    z["slope_deg"],
                    transform=tuple(float(x) for x in z["transform"]),  # type: ignore[arg-type]
                    crs=str(z["crs"]),
                    nodata=float(z["nodata"]) if "nodata" in z.files else None,
                    name=f"slope:{p.name}",
                )
        except (OSError, ValueError, KeyError) as exc:
            raise TerrainError(
                f"{p}: not a slope grid (.npz with slope_deg/transform/crs): {exc}"
            ) from exc

    def tan_slope(self, lat_deg: FloatArray, lon_deg: FloatArray) -> FloatArray:
        """tan(slope) at each point, bilinear between cell centres."""
        # deferred: loads pyproj only when needed
        from pyproj import Transformer

        tr = Transformer.from_crs("EPSG:4326", self.crs, always_xy=True)
        x, y = (np.asarray(v, float) for v in tr.transform(lon_deg, lat_deg))
        a, b, c, d, e, f = self.transform
        det = a * e - b * d
        col = (e * (x - c) - b * (y - f)) / det - 0.5
        row = (-d * (x - c) + a * (y - f)) / det - 0.5
        h, w = self.tan.shape
        if len(col) and ((row < -1) | (row > h) | (col < -1) | (col > w)).any():
            raise TerrainError(f"{self.name}: points outside the slope grid")
        rr, cc = np.clip(row, 0, h - 1), np.clip(col, 0, w - 1)
        i0, j0 = np.floor(rr).astype(int), np.floor(cc).astype(int)
        i1, j1 = np.minimum(i0 + 1, h - 1), np.minimum(j0 + 1, w - 1)
        fr, fc = rr - i0, cc - j0
        t = self.tan
        v = (
            t[i0, j0] * (1 - fr) * (1 - fc)
            + t[i0, j1] * (1 - fr) * fc
            + t[i1, j0] * fr * (1 - fc)
            + t[i1, j1] * fr * fc
        )
        bad = ~np.isfinite(v)
        if bad.any():
            v[bad] = float(np.nanmedian(v)) if (~bad).any() else 0.0
        return np.asarray(v, dtype=np.float64)

    def climb_m(self, s_lat: FloatArray, s_lon: FloatArray, s_off: NDArray[np.int64]) -> FloatArray:
        """Per edge, ∫ tan(slope) ds over its sampled points (trapezoid between samples)."""
        t = self.tan_slope(s_lat, s_lon)
        ds = haversine_m_vec(s_lat[:-1], s_lon[:-1], s_lat[1:], s_lon[1:])
        piece = 0.5 * (t[:-1] + t[1:]) * ds
        keep = np.ones(len(piece), dtype=bool)
        keep[s_off[1:-1] - 1] = False  # pieces spanning two edges
        cum = np.concatenate([[0.0], np.cumsum(np.where(keep, piece, 0.0))])
        out: FloatArray = cum[s_off[1:] - 1] - cum[s_off[:-1]]
        return out


def shipped_slope(fire: str) -> Path | None:
    """The slope grid shipped for a fire, if any."""
    p = SHIPPED_SLOPE.get(fire.lower())
    return p if p is not None and p.exists() else None


def clip_geotiff_to_npz(
    src: str | Path, out: str | Path, *, bbox_wsen: tuple[float, float, float, float]
) -> Path:
    """Cut a slope GeoTIFF to a lon/lat box and write the shipped ``.npz`` (needs rasterio)."""
    # deferred: rasterio is optional (the dem extra); loads pyproj only when needed
    import rasterio
    import rasterio.windows
    from pyproj import Transformer

    with rasterio.open(src) as ds:
        tr = Transformer.from_crs("EPSG:4326", ds.crs, always_xy=True)
        w, s, e, n = bbox_wsen
        xs, ys = tr.transform([w, e, w, e], [s, s, n, n])
        win = rasterio.windows.from_bounds(min(xs), min(ys), max(xs), max(ys), ds.transform)
        win = win.round_offsets().round_lengths()
        band = ds.read(1, window=win)
        t = ds.window_transform(win)
        nodata = ds.nodata if ds.nodata is not None else -9999
        p = Path(out)
        p.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            p,
            slope_deg=band.astype(np.int16),
            transform=np.array([t.a, t.b, t.c, t.d, t.e, t.f]),
            crs=np.array(str(ds.crs)),
            nodata=np.array(float(nodata)),
            bbox_wsen=np.array(bbox_wsen),
        )
    return p


def _pad(bbox: tuple[float, float, float, float], m: float) -> tuple[float, float, float, float]:
    w, s, e, n = bbox
    dlat = m / 111_195.0
    dlon = dlat / math.cos(math.radians((s + n) / 2))
    return (w - dlon, s - dlat, e + dlon, n + dlat)


if __name__ == "__main__":  # python -m groundstation.groundmap.terrain SRC.tif OUT.npz W S E N
    import sys

    src_, out_, *box = sys.argv[1:]
    b = tuple(float(v) for v in box)
    print(clip_geotiff_to_npz(src_, out_, bbox_wsen=_pad((b[0], b[1], b[2], b[3]), 500.0)))
