"""Ground maps on demand: the shipped graphs, built once and cached.

The cache lives in ``$AERORESQ_CACHE`` or ``~/.cache/aeroresq``; an entry's
folder name carries a hash of the input file and build settings, so a new
graph or a new artifact format builds a new entry.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path

from groundstation.groundmap.build import (
    DEFAULT_CLIP_BUFFER_M,
    buffered_bbox,
    build_groundmap,
    sha256_file,
)
from groundstation.groundmap.osm import is_raw_osm, read_osm_graph
from groundstation.groundmap.terrain import shipped_slope
from missions.errors import MissingDataError
from missions.fires import DATA_DIR, fire_info, load_fire
from missions.groundmap_artifact import FORMAT, META_NAME, NPZ_NAME
from missions.perimeter import Perimeter

OSM_DIR = Path(__file__).resolve().parents[1] / "data" / "osm"
SHIPPED_GRAPHS = {
    "paradise": OSM_DIR / "paradise_camp_osm20181107_drive_service_8km.graphml.gz",
    "palisades": OSM_DIR / "palisades_drive_ignis.graphml.gz",
}
PARADISE_2KM = OSM_DIR / "paradise_camp_osm20181107_drive_service_2km.graphml.gz"


def cache_root(cache_dir: str | Path | None = None) -> Path:
    """Where built ground maps are kept."""
    if cache_dir is not None:
        return Path(cache_dir)
    env = os.environ.get("AERORESQ_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "aeroresq"


def shipped_graph(fire: str) -> Path:
    """The road graph shipped for a fire, or an error saying exactly what to supply."""
    info = fire_info(fire)
    p = SHIPPED_GRAPHS.get(info.name)
    if p is not None and p.exists():
        return p
    w, s, e, n = info.bbox_wsen
    raise MissingDataError(
        f"no OSM road graph is shipped for {info.name}. Supply an OSM extract covering the bbox "
        f"W={w} S={s} E={e} N={n} (the '{info.label}' box of {DATA_DIR / 'study_area_bboxes.geojson'}) as "
        f".osm, .osm.bz2, .graphml(.gz) or Overpass .json, and run `aeroresq gs groundmap build --fire "
        f"{info.name} --osm FILE --out DIR` (add --dem FILE for elevation, or --flat); online, "
        f"`aeroresq gs groundmap build --fire {info.name} --download --out DIR` fetches it with osmnx"
    )


def _key(path: Path, settings: Mapping[str, object]) -> str:
    h = hashlib.sha256()
    h.update(sha256_file(path).encode())
    h.update(json.dumps(settings, sort_keys=True, default=str).encode())
    h.update(FORMAT.encode())
    return h.hexdigest()[:12]


def _valid_entry(d: Path) -> bool:
    try:
        return (d / NPZ_NAME).exists() and json.loads((d / META_NAME).read_text()).get(
            "format"
        ) == FORMAT
    except (OSError, ValueError):
        return False


def cached_build(
    osm: str | Path,
    *,
    name: str,
    perimeter: Perimeter | None,
    clip_bbox_wsen: tuple[float, float, float, float] | None,
    dem: str | Path | None = None,
    network: str = "all",
    flat: bool = True,
    slope: str | Path | None = None,
    cache_dir: str | Path | None = None,
    progress: bool = True,
) -> Path:
    """Build (once) the ground map of an OSM file into the cache; returns the artifact folder."""
    src = Path(osm)
    if not src.exists():
        raise MissingDataError(f"{src}: no such OSM file")
    settings = {
        "clip": clip_bbox_wsen,
        "network": network,
        "flat": flat,
        "dem": sha256_file(Path(dem)) if dem is not None and Path(dem).exists() else dem,
        "slope": sha256_file(Path(slope)) if slope is not None and Path(slope).exists() else None,
        "speeds": "maxspeed-class-mean/1",
    }
    out = cache_root(cache_dir) / "groundmaps" / f"{name}-{_key(src, settings)}"
    if _valid_entry(out):
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    G = read_osm_graph(src)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}-", dir=out.parent))
    try:
        build_groundmap(
            G,
            out_dir=tmp,
            fire=name,
            perimeter=perimeter,
            clip_bbox_wsen=clip_bbox_wsen,
            network=network,
            dem=dem,
            flat=flat,
            slope=slope,
            progress=progress,
            from_xml=is_raw_osm(src),
            source={"file": src.name, "sha256": sha256_file(src)},
        )
        if out.exists():  # another process won the race
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def ensure_groundmap(
    fire: str,
    *,
    cache_dir: str | Path | None = None,
    progress: bool = True,
    osm: str | Path | None = None,
    dem: str | Path | None = None,
) -> Path:
    """The artifact folder of a fire's ground map, built from its shipped graph on first use.

    Parameters
    ----------
    fire : str
        A known fire (``paradise``, ``palisades``; the others need ``osm``).
    cache_dir : path, optional
        Defaults to ``$AERORESQ_CACHE`` or ``~/.cache/aeroresq``.
    osm : path, optional
        Another OSM file for the fire instead of the shipped graph.
    dem : path, optional
        A DEM raster; it wins over the shipped slope grid (Paradise). Without either
        (and without node elevations) the map is flat.

    Raises
    ------
    MissingDataError
        No graph is shipped for the fire and none was given; the message names the bbox to supply.
    """
    info = fire_info(fire)
    src = Path(osm) if osm is not None else shipped_graph(info.name)
    final = load_fire(info.name)
    clip = buffered_bbox(final.bbox_wsen, DEFAULT_CLIP_BUFFER_M)
    # no DEM is available offline: the shipped slope grid gives the climb where one exists
    return cached_build(
        src,
        name=info.name,
        perimeter=final,
        clip_bbox_wsen=clip,
        dem=dem,
        flat=True,
        slope=shipped_slope(info.name) if osm is None else None,
        cache_dir=cache_dir,
        progress=progress,
    )
