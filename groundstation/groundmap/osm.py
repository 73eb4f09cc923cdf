"""Reading OSM road data through osmnx, in whatever form a user has it.

==========================  =================================================
input                        how it is read
==========================  =================================================
``.graphml``, ``.graphml.gz`` ``osmnx.load_graphml`` (gunzipped to a temp file)
``.osm``, ``.osm.bz2``, ``.xml`` ``osmnx.graph_from_xml`` (bz2 is read by osmnx)
``.osm.gz``                  gunzipped to a temp file, then as ``.osm``
``.json`` (Overpass JSON)    turned into OSM XML, then as ``.osm``
``.osm.pbf``                 copied to OSM XML with pyosmium (the ``pbf`` extra), then as ``.osm``
==========================  =================================================

``graph_from_xml`` keeps every way of the file; ways without a ``highway``
tag (buildings, land use) are dropped here, and ``network`` keeps only the
ways people can use (:data:`NETWORK_EXCLUDE`).
"""

from __future__ import annotations

import bz2
import gzip
import json
import logging
import shutil
import tempfile
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

import networkx as nx

from missions.errors import InputError, MissingDataError

log = logging.getLogger(__name__)

NETWORKS = ("walk", "drive", "all")
# highway values a network leaves out (cf. osmnx's network_type filters)
NETWORK_EXCLUDE: dict[str, frozenset[str]] = {
    "walk": frozenset(
        {
            "motorway",
            "motorway_link",
            "trunk",
            "trunk_link",
            "construction",
            "proposed",
            "abandoned",
            "platform",
            "raceway",
            "bus_guideway",
            "busway",
        }
    ),
    "drive": frozenset(
        {
            "footway",
            "path",
            "pedestrian",
            "steps",
            "cycleway",
            "bridleway",
            "corridor",
            "elevator",
            "escalator",
            "track",
            "construction",
            "proposed",
            "abandoned",
            "platform",
            "raceway",
            "bus_guideway",
            "busway",
        }
    ),
    "all": frozenset({"construction", "proposed", "abandoned", "platform", "raceway"}),
}


class OSMReadError(InputError):
    """An OSM file cannot be read as a road network; the message says why and what to do."""


def osm_kind(path: Path) -> str:
    """``graphml``, ``graphml.gz``, ``osm``, ``osm.gz``, ``pbf`` or ``overpass-json``."""
    name = path.name.lower()
    for suffix, kind in (
        (".graphml.gz", "graphml.gz"),
        (".graphml", "graphml"),
        (".osm.pbf", "pbf"),
        (".pbf", "pbf"),
        (".osm.bz2", "osm"),
        (".osm.gz", "osm.gz"),
        (".osm", "osm"),
        (".xml", "osm"),
        (".xml.bz2", "osm"),
        (".json", "overpass-json"),
    ):
        if name.endswith(suffix):
            return kind
    raise OSMReadError(
        f"{path}: unknown OSM file type; expected .osm, .osm.bz2, .osm.pbf, .graphml(.gz) "
        "or an Overpass .json response"
    )


def is_raw_osm(path: Path) -> bool:
    """OSM data rather than a road graph: every way is in it, buildings too (see ``filter_network``)."""
    return osm_kind(path) in ("osm", "osm.gz", "overpass-json", "pbf")


@contextmanager
def _gunzipped(path: Path, suffix: str) -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="aeroresq-osm-") as tmp:
        out = Path(tmp) / f"graph{suffix}"
        try:
            with gzip.open(path, "rb") as fi, out.open("wb") as fo:
                shutil.copyfileobj(fi, fo)
        except (OSError, EOFError) as exc:
            raise OSMReadError(f"{path}: not a readable gzip file: {exc}") from exc
        yield out


def overpass_json_to_xml(data: dict[str, Any], out: Path) -> None:
    """Write an Overpass ``[out:json]`` response as OSM XML (nodes and ways only)."""
    elements = data.get("elements")
    if not isinstance(elements, list):
        raise OSMReadError(
            "Overpass JSON has no 'elements' list (is this an Overpass [out:json] response?)"
        )
    root = ET.Element("osm", version="0.6", generator="aeroresq overpass-json")
    n_nodes = n_ways = 0
    for el in elements:
        if not isinstance(el, dict):
            continue
        t = el.get("type")
        if t == "node" and "lat" in el and "lon" in el:
            node = ET.SubElement(
                root, "node", id=str(el["id"]), lat=str(el["lat"]), lon=str(el["lon"])
            )
            for k, v in (el.get("tags") or {}).items():
                ET.SubElement(node, "tag", k=str(k), v=str(v))
            n_nodes += 1
        elif t == "way" and el.get("nodes"):
            way = ET.SubElement(root, "way", id=str(el["id"]))
            for ref in el["nodes"]:
                ET.SubElement(way, "nd", ref=str(ref))
            for k, v in (el.get("tags") or {}).items():
                ET.SubElement(way, "tag", k=str(k), v=str(v))
            n_ways += 1
    if n_nodes == 0 or n_ways == 0:
        raise OSMReadError(
            f"Overpass JSON holds {n_nodes} nodes and {n_ways} ways: no road network "
            "(ask Overpass for `way[highway](bbox); (._;>;); out;`)"
        )
    ET.ElementTree(root).write(out, encoding="utf-8", xml_declaration=True)


def pbf_to_xml(pbf: Path, out: Path) -> None:
    """Copy an ``.osm.pbf`` to OSM XML with pyosmium (osmnx reads XML only)."""
    try:
        # deferred: osmium is optional (the pbf extra)
        import osmium
    except ImportError:
        raise OSMReadError(
            f"{pbf}: osmnx reads OSM XML, not PBF; pip install 'aeroresq[pbf]' (pyosmium), or "
            f"convert it with osmium-tool: `osmium cat {pbf.name} -o "
            f"{pbf.name.removesuffix('.pbf').removesuffix('.osm')}.osm`"
        ) from None
    try:
        with osmium.SimpleWriter(str(out)) as w:
            for obj in osmium.FileProcessor(str(pbf)):
                if isinstance(obj, osmium.osm.Node):
                    w.add_node(obj)
                elif isinstance(obj, osmium.osm.Way):
                    w.add_way(obj)
                elif isinstance(obj, osmium.osm.Relation):
                    w.add_relation(obj)
    except RuntimeError as exc:
        raise OSMReadError(f"{pbf}: not a readable OSM PBF file: {exc}") from exc


def _from_xml(path: Path) -> nx.MultiDiGraph:
    # deferred: loads PIL, geopandas, matplotlib, ... only when needed
    import osmnx as ox

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            G = ox.graph_from_xml(path, simplify=True, retain_all=True)
    except (ET.ParseError, OSError, EOFError, ValueError, KeyError) as exc:
        raise OSMReadError(f"{path}: not readable as OSM XML: {exc}") from exc
    except nx.NetworkXPointlessConcept as exc:  # empty graph
        raise OSMReadError(f"{path}: OSM XML holds no ways to build a graph from") from exc
    return G


def read_osm_graph(path: str | Path) -> nx.MultiDiGraph:
    """Read an OSM road file (see the module table) into an osmnx MultiDiGraph in EPSG:4326.

    Raises
    ------
    MissingDataError
        The file is not there.
    OSMReadError
        The file cannot be read, or holds no road network.
    """
    # deferred: loads PIL, geopandas, matplotlib, ... only when needed
    import osmnx as ox

    p = Path(path)
    if not p.exists():
        raise MissingDataError(f"{p}: no such OSM file")
    kind = osm_kind(p)
    if kind == "pbf":
        with tempfile.TemporaryDirectory(prefix="aeroresq-osm-") as tmp:
            xml = Path(tmp) / "from-pbf.osm"
            pbf_to_xml(p, xml)
            G = _from_xml(xml)
    elif kind in ("graphml", "graphml.gz"):
        try:
            if kind == "graphml.gz":
                with _gunzipped(p, ".graphml") as tmp:
                    G = ox.load_graphml(tmp)
            else:
                G = ox.load_graphml(p)
        except (ET.ParseError, OSError, KeyError, ValueError, nx.NetworkXError) as exc:
            raise OSMReadError(f"{p}: not a readable osmnx GraphML: {exc}") from exc
    elif kind == "osm.gz":
        with _gunzipped(p, ".osm") as tmp:
            G = _from_xml(tmp)
    elif kind == "overpass-json":
        try:
            data = json.loads(p.read_text("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise OSMReadError(f"{p}: not JSON: {exc}") from exc
        if not isinstance(data, dict):
            raise OSMReadError(f"{p}: not an Overpass JSON object")
        with tempfile.TemporaryDirectory(prefix="aeroresq-osm-") as tmp:
            xml = Path(tmp) / "overpass.osm"
            overpass_json_to_xml(data, xml)
            G = _from_xml(xml)
    else:
        if p.name.endswith(".bz2"):
            try:
                with bz2.open(p, "rb") as fh:
                    fh.read(1)
            except OSError as exc:
                raise OSMReadError(f"{p}: not a readable bz2 file: {exc}") from exc
        G = _from_xml(p)
    crs = str(G.graph.get("crs", "epsg:4326")).lower()
    if crs not in ("epsg:4326", "wgs84", "crs84"):
        raise OSMReadError(
            f"{p}: graph CRS is {crs!r}; AeroResQ reads unprojected graphs "
            "(ox.project_graph(G, to_latlong=True) before saving)"
        )
    if len(G) == 0 or G.number_of_edges() == 0:
        raise OSMReadError(f"{p}: the graph has no edges")
    return G


def highway_of(data: dict[str, Any]) -> str:
    """An edge's highway class; a list (merged ways) gives its first entry."""
    hw = data.get("highway")
    if isinstance(hw, list):
        hw = hw[0] if hw else None
    return str(hw) if hw else ""


def filter_network(G: nx.MultiDiGraph, network: str, *, drop_untagged: bool) -> nx.MultiDiGraph:
    """Only the edges a network includes.

    ``graph_from_xml`` keeps every way of a file (buildings too), so for
    OSM XML/JSON input ``drop_untagged`` removes edges without a highway tag.
    GraphML road graphs keep them: there they are roads whose tags were lost
    (the Palisades rebuild's ``reconstructed_length_only`` rows).
    """
    if network not in NETWORKS:
        raise InputError(f"--network must be one of {', '.join(NETWORKS)}, got {network!r}")
    exclude = NETWORK_EXCLUDE[network]
    drop = []
    for u, v, k, d in G.edges(keys=True, data=True):
        hw = highway_of(d)
        if hw in exclude or (not hw and drop_untagged):
            drop.append((u, v, k))
    H = G.copy()
    H.remove_edges_from(drop)
    H.remove_nodes_from([n for n in list(H.nodes) if H.degree(n) == 0])
    return H


def download_request(bbox_wsen: tuple[float, float, float, float], network: str) -> dict[str, Any]:
    """The arguments ``--download`` passes to ``osmnx.graph_from_bbox`` (osmnx ≥ 2)."""
    if network not in NETWORKS:
        raise InputError(f"--network must be one of {', '.join(NETWORKS)}, got {network!r}")
    w, s, e, n = bbox_wsen
    return {
        "bbox": (float(w), float(s), float(e), float(n)),
        "network_type": network,
        "simplify": True,
        "retain_all": False,
        "truncate_by_edge": True,
    }


def download_graph(bbox_wsen: tuple[float, float, float, float], network: str) -> nx.MultiDiGraph:
    """Fetch a road graph from Overpass (the only network access in AeroResQ, behind --download)."""
    # deferred: loads PIL, geopandas, matplotlib, ... only when needed
    import osmnx as ox

    req = download_request(bbox_wsen, network)
    log.warning("downloading the %s network in %s from Overpass", network, req["bbox"])
    return ox.graph_from_bbox(**req)
