"""Maps for the failure report: hover points before/after a CD loss, SD re-partition."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.axes import Axes

from missions.perimeter import Perimeter

LatLon = tuple[float, float]


def _draw_perimeter(ax: Axes, perimeter: Perimeter | None) -> None:
    if perimeter is None:
        return
    for i, ring in enumerate(perimeter.exterior_rings_latlon()):
        lats = [p[0] for p in ring]
        lons = [p[1] for p in ring]
        ax.fill(lons, lats, color="#f4a582", alpha=0.35, lw=0)
        ax.plot(lons, lats, color="#b2182b", lw=1.0, label="fire perimeter" if i == 0 else None)


def _finite(pts: Sequence[LatLon]) -> list[LatLon]:
    """The points with a finite latitude and longitude (NaN or inf cannot be placed)."""
    return [p for p in pts if math.isfinite(p[0]) and math.isfinite(p[1])]


def _finish(ax: Axes, title: str, path: str | Path, *, legend: bool = True) -> Path:
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("longitude (deg)")
    ax.set_ylabel("latitude (deg)")
    ax.set_aspect("equal", adjustable="box")
    if legend:
        ax.legend(loc="best", fontsize=7)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig = ax.figure
    for a in fig.axes:
        a.ticklabel_format(useOffset=False, style="plain")
    fig.tight_layout()  # type: ignore[union-attr]
    fig.savefig(out, dpi=130)  # type: ignore[union-attr]
    plt.close(fig)  # type: ignore[arg-type]
    return out


def plot_hover_map(
    *,
    before: Mapping[str, LatLon],
    after: Mapping[str, LatLon],
    lost: Iterable[str],
    path: str | Path,
    perimeter: Perimeter | None = None,
    title: str | None = None,
) -> Path:
    """The paper's figure: old hover points (red), new ones (green), the lost CD crossed out."""
    lost = set(lost)
    _fig, ax = plt.subplots(figsize=(6.5, 6))
    _draw_perimeter(ax, perimeter)
    for i, (cd, (lat, lon)) in enumerate(sorted(before.items())):
        ax.scatter(
            [lon],
            [lat],
            c="#d7301f",
            s=60,
            marker="x" if cd in lost else "o",
            label="before" if i == 0 else None,
            zorder=3,
        )
        ax.annotate(
            cd, (lon, lat), fontsize=7, color="#d7301f", xytext=(3, 3), textcoords="offset points"
        )
    for i, (cd, (lat, lon)) in enumerate(sorted(after.items())):
        ax.scatter(
            [lon], [lat], c="#1a9850", s=60, marker="o", label="after" if i == 0 else None, zorder=4
        )
        if cd in before:
            b = before[cd]
            ax.annotate(
                "",
                xy=(lon, lat),
                xytext=(b[1], b[0]),
                arrowprops={"arrowstyle": "->", "color": "#666666", "lw": 0.8},
            )
    return _finish(
        ax, title or f"hover points after losing {', '.join(sorted(lost)) or 'none'}", path
    )


def plot_repartition_map(
    *,
    before: Mapping[str, Sequence[LatLon]],
    after: Mapping[str, Sequence[LatLon]],
    lost: Iterable[str],
    path: str | Path,
    positions: Mapping[str, LatLon] | None = None,
    perimeter: Perimeter | None = None,
    title: str | None = None,
) -> Path:
    """Each SD's unsurveyed waypoints before (thin) and after (thick) the re-partition.

    Points that cannot be placed (NaN or infinite) are left out and counted in the title; a
    side with no waypoint says so.
    """
    lost = set(lost)
    unplaced = 0
    cmap = plt.get_cmap("tab20")
    fig, axes = plt.subplots(1, 2, figsize=(12, 6), sharex=True, sharey=True)
    names = sorted(set(before) | set(after))
    colors = {sd: cmap(i % 20) for i, sd in enumerate(names)}
    for ax, parts, label in ((axes[0], before, "before"), (axes[1], after, "after")):
        _draw_perimeter(ax, perimeter)
        drawn = 0
        for sd in sorted(parts):
            pts = _finite(parts[sd])
            unplaced += len(parts[sd]) - len(pts)
            if not pts:
                continue
            drawn += len(pts)
            ax.scatter(
                [p[1] for p in pts],
                [p[0] for p in pts],
                s=3,
                color="black" if sd in lost else colors[sd],
                label=f"{sd} ({len(pts)})" + (" lost" if sd in lost else ""),
            )
        if not drawn:
            ax.text(0.5, 0.5, "no unsurveyed waypoints", transform=ax.transAxes, ha="center")
        for sd, (lat, lon) in sorted((positions or {}).items()):
            if not (math.isfinite(lat) and math.isfinite(lon)):
                unplaced += 1
                continue
            ax.scatter(
                [lon],
                [lat],
                marker="^",
                s=40,
                color="black" if sd in lost else colors.get(sd, "grey"),
                edgecolors="white",
                zorder=4,
            )
        ax.set_title(label)
    # Beyond a dozen drones a per-drone legend covers the map: name only the lost ones then.
    if len(names) <= 12:
        if axes[0].get_legend_handles_labels()[0]:
            axes[0].legend(loc="best", fontsize=6, ncol=2)
    else:
        handles, labels = axes[0].get_legend_handles_labels()
        keep = [(h, lab) for h, lab in zip(handles, labels, strict=True) if lab.endswith(" lost")]
        if keep:
            axes[0].legend(
                *zip(*keep, strict=True),
                loc="best",
                fontsize=7,
                title=f"{len(names)} SDs, one colour each",
                title_fontsize=7,
            )
    text = title or (
        f"unsurveyed waypoints re-partitioned after losing {', '.join(sorted(lost)) or 'none'}"
    )
    if unplaced:
        text += f" ({unplaced} points with no finite position not drawn)"
    fig.suptitle(text)
    return _finish(axes[1], "after", path, legend=False)
