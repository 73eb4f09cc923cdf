"""Where the planner puts things: the fire's geometry, the default base station, CD hover points."""

from __future__ import annotations

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import MultiPoint
from shapely.geometry.base import BaseGeometry

from missions.densify import SurveyOutline, Waypoints
from missions.errors import InputError
from missions.geodesy import LocalENU
from missions.perimeter import Perimeter, as_multipolygon
from missions.placement import DEFAULT_CANDIDATES, farthest_first, sample_candidates

DEFAULT_BASE_OFFSET_M = 500.0


def fire_geometry(perimeter: Perimeter | BaseGeometry) -> tuple[str, str, BaseGeometry]:
    """(fire name, version id, (lon, lat) geometry) of a Perimeter or a bare shapely geometry."""
    if isinstance(perimeter, Perimeter):
        return perimeter.fire, perimeter.version_id, perimeter.geometry
    if isinstance(perimeter, BaseGeometry):
        return "unnamed", "geometry", as_multipolygon(perimeter)
    raise InputError(
        f"perimeter must be a missions.perimeter.Perimeter or a shapely geometry, "
        f"got {type(perimeter).__name__}"
    )


def default_base_station(
    outline: SurveyOutline, waypoints: Waypoints, *, offset_m: float = DEFAULT_BASE_OFFSET_M
) -> tuple[tuple[float, float], str]:
    """The minimax point ``offset_m`` outside the flown outline (see the module docstring)."""
    g = outline.geometry
    w, s, e, n = g.bounds
    enu = LocalENU(lat0_deg=(s + n) / 2, lon0_deg=(w + e) / 2)

    def fwd(xy: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.column_stack(enu.to_en(xy[:, 1], xy[:, 0]))

    local = shapely.transform(g, fwd)
    # a coarse offset ring: simplify first so the buffer stays cheap on 10k-vertex outlines
    ring_geom = as_multipolygon(shapely.simplify(local, 20.0).buffer(offset_m, quad_segs=2))
    ex, ny = enu.to_en(waypoints.latlon[:, 0], waypoints.latlon[:, 1])
    hull = MultiPoint(np.column_stack([ex, ny])).convex_hull
    hv = np.asarray(hull.exterior.coords if hasattr(hull, "exterior") else hull.coords)
    cands: list[NDArray[np.float64]] = []
    for poly in ring_geom.geoms:
        ls = poly.exterior
        d = np.arange(0.0, ls.length, 50.0)
        cands.append(shapely.get_coordinates(shapely.line_interpolate_point(ls, d)))
    c = np.concatenate(cands)
    # keep candidates that are really outside the fire (the simplified buffer may cut corners)
    c_lat, c_lon = enu.to_latlon(c[:, 0], c[:, 1])
    outside = ~shapely.contains_xy(g, c_lon, c_lat)
    if outside.any():
        c = c[outside]
    dmax = np.sqrt(((c[:, None, :] - hv[None, :, :]) ** 2).sum(axis=-1)).max(axis=1)
    best = c[int(dmax.argmin())]
    lat, lon = enu.to_latlon(best[0], best[1])
    note = (
        f"auto: {offset_m:g} m outside the flown outline, minimising the farthest waypoint "
        f"({float(dmax.min()) / 1000:.1f} km)"
    )
    return (round(float(lat), 7), round(float(lon), 7)), note


def hover_points(
    *, region: BaseGeometry, n_cd: int, seed: int = 0, n_candidates: int = DEFAULT_CANDIDATES
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``n_cd`` farthest-first hover points in ``region`` and the candidates they came from.

    The RNG (``seed``) draws the candidates and then the first choice.
    """
    if n_cd < 0:
        raise InputError(f"n_cd must be >= 0, got {n_cd}")
    rng = np.random.default_rng(seed)
    cands = sample_candidates(region, n=max(n_candidates, n_cd), rng=rng)
    if n_cd == 0:
        return np.zeros((0, 2)), cands
    first = int(rng.integers(len(cands)))
    idx = farthest_first(cands, k=n_cd, first=first)
    return cands[idx], cands
