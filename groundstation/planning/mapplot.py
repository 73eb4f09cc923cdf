"""A map of a fleet plan: the fire, each SD's route in its own colour, CD hover points, fence, base."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from shapely.geometry import MultiPolygon

from groundstation.planning.fleet_plan import FleetPlan


def plot_plan(
    plan: FleetPlan,
    *,
    geometry: MultiPolygon | None = None,
    path: str | Path,
    title: str | None = None,
    dpi: int = 130,
) -> Path:
    """Draw ``plan`` to a PNG at ``path`` and return the path.

    ``geometry`` is the fire as published (drawn grey); the flown outline is
    drawn either way.
    """
    fig, ax = plt.subplots(figsize=(10, 8))
    fire = geometry if geometry is not None else plan.outline.geometry
    for poly in fire.geoms:
        x, y = poly.exterior.xy
        ax.fill(x, y, color="#f4c7a1", alpha=0.6, lw=0)
    for poly in plan.outline.geometry.geoms:
        x, y = poly.exterior.xy
        ax.plot(x, y, color="0.55", lw=0.5)
    cmap = plt.get_cmap("tab20" if len(plan.sd) <= 20 else "hsv")
    n = max(1, len(plan.sd))
    for k, s in enumerate(plan.sd):
        if not s.route_latlon:
            continue
        r = np.asarray(s.route_latlon)
        colour = cmap(k / n if len(plan.sd) > 20 else k % 20)
        ax.plot(
            r[:, 1],
            r[:, 0],
            "-",
            color=colour,
            lw=1.6,
            label=s.drone_id if len(plan.sd) <= 12 else None,
        )
        ax.plot(
            [plan.base_latlon[1], r[0, 1]],
            [plan.base_latlon[0], r[0, 0]],
            ":",
            color=colour,
            lw=0.6,
        )
        mid = r[len(r) // 2]
        ax.annotate(s.drone_id.removeprefix("sd-"), (mid[1], mid[0]), fontsize=6, color=colour)
    f = np.asarray(plan.fence.inclusion + plan.fence.inclusion[:1])
    ax.plot(
        f[:, 1], f[:, 0], "--", color="0.4", lw=0.8, label=f"fence (max {plan.fence.max_alt_m:g} m)"
    )
    if plan.cd:
        h = np.asarray([c.hover_latlon for c in plan.cd])
        ax.plot(
            h[:, 1],
            h[:, 0],
            "^",
            color="crimson",
            ms=9,
            mec="k",
            label=f"CD hover ({plan.cd_alt_m:g} m)",
        )
        for c in plan.cd:
            ax.annotate(
                c.drone_id,
                (c.hover_latlon[1], c.hover_latlon[0]),
                xytext=(4, 4),
                textcoords="offset points",
                fontsize=7,
                color="crimson",
            )
    ax.plot(plan.base_latlon[1], plan.base_latlon[0], "*", color="k", ms=14, label="base station")
    lat0 = plan.base_latlon[0]
    return _finish(
        fig,
        ax,
        lat0_deg=lat0,
        path=path,
        dpi=dpi,
        title=title
        or f"{plan.fire}: {len(plan.sd)} SD + {len(plan.cd)} CD, seed {plan.seed}, "
        f"{plan.iterations} k-means iteration(s)",
    )


def _finish(fig: Any, ax: Any, *, lat0_deg: float, title: str, path: str | Path, dpi: int) -> Path:
    """Equal-distance aspect, labels, legend; save and close."""
    ax.set_aspect(1.0 / math.cos(math.radians(lat0_deg)))
    ax.set_xlabel("longitude")
    ax.set_ylabel("latitude")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=7)
    ax.grid(alpha=0.3)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return out


def plot_replan(
    plan: FleetPlan,
    *,
    assignment: Mapping[str, Sequence[tuple[float, float]]],
    survivors: Mapping[str, tuple[float, float]],
    lost: Sequence[str],
    hover_after: Sequence[tuple[float, float]] | None = None,
    path: str | Path,
    dpi: int = 130,
) -> Path:
    """The re-partition after losses: each survivor's new route from its position, lost drones' CDs.

    ``hover_after`` (optional) draws the re-placed CD hover points beside the planned ones.
    """
    fig, ax = plt.subplots(figsize=(10, 8))
    for poly in plan.outline.geometry.geoms:
        x, y = poly.exterior.xy
        ax.fill(x, y, color="#f4c7a1", alpha=0.5, lw=0)
    cmap = plt.get_cmap("hsv")
    n = max(1, len(assignment))
    for k, (sid, route) in enumerate(assignment.items()):
        colour = cmap(k / n)
        here = survivors[sid]
        if route:
            r = np.asarray(route)
            ax.plot(r[:, 1], r[:, 0], "-", color=colour, lw=1.6)
            ax.plot([here[1], r[0, 1]], [here[0], r[0, 0]], ":", color=colour, lw=0.8)
        ax.plot(here[1], here[0], "o", color=colour, ms=5, mec="k", mew=0.5)
    lost_pos = [s.route_latlon[0] for s in plan.sd if s.drone_id in set(lost) and s.route_latlon]
    if lost_pos:
        lp = np.asarray(lost_pos)
        ax.plot(
            lp[:, 1],
            lp[:, 0],
            "x",
            color="k",
            ms=8,
            label=f"lost SDs' first waypoints ({len(lost)})",
        )
    h0 = np.asarray([c.hover_latlon for c in plan.cd]) if plan.cd else np.zeros((0, 2))
    if len(h0):
        ax.plot(h0[:, 1], h0[:, 0], "^", color="crimson", ms=9, mec="k", label="CD hover, planned")
    if hover_after:
        h1 = np.asarray(hover_after)
        ax.plot(
            h1[:, 1],
            h1[:, 0],
            "^",
            color="limegreen",
            ms=9,
            mec="k",
            label="CD hover, after re-placement",
        )
    ax.plot(plan.base_latlon[1], plan.base_latlon[0], "*", color="k", ms=14, label="base station")
    return _finish(
        fig,
        ax,
        lat0_deg=plan.base_latlon[0],
        path=path,
        dpi=dpi,
        title=f"{plan.fire}: re-partition among {len(assignment)} surviving SDs after {len(lost)} lost",
    )


__all__ = ["plot_plan", "plot_replan"]
