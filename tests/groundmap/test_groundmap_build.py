"""Building ground maps from real OSM data: readers, clip, elevation, artifact, bad inputs."""

from __future__ import annotations

import bz2
import gzip
import json
import math
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from shapely.geometry import Polygon

from companion.escape import load_groundmap
from groundstation.cli import main
from groundstation.groundmap import (
    PARADISE_2KM,
    OSMReadError,
    buffered_bbox,
    build_groundmap,
    download_request,
    read_osm_graph,
)
from groundstation.groundmap.elevation import DemElevation, ElevationError, climbs_m, densify
from missions.errors import InputError, MissingDataError
from missions.fires import fire_info, load_fire
from missions.geodesy import haversine_m_vec
from missions.groundmap_artifact import GroundMapError
from missions.perimeter import Perimeter, as_multipolygon


@pytest.fixture(scope="module")
def oakland(shared_data: Path) -> Path:
    return shared_data / "fixtures" / "West-Oakland.osm.bz2"


def _overpass_json_of(xml_path: Path) -> dict[str, object]:
    """The Overpass [out:json] shape of an OSM XML file (what Overpass returns for the same data)."""
    root = ET.fromstring(bz2.decompress(xml_path.read_bytes()))
    els: list[dict[str, object]] = []
    for el in root:
        tags = {t.get("k"): t.get("v") for t in el.findall("tag")}
        if el.tag == "node":
            els.append(
                {
                    "type": "node",
                    "id": int(el.get("id", 0)),
                    "lat": float(el.get("lat", 0)),
                    "lon": float(el.get("lon", 0)),
                    "tags": tags,
                }
            )
        elif el.tag == "way":
            els.append(
                {
                    "type": "way",
                    "id": int(el.get("id", 0)),
                    "nodes": [int(nd.get("ref", 0)) for nd in el.findall("nd")],
                    "tags": tags,
                }
            )
    return {"version": 0.6, "generator": "Overpass API", "elements": els}


def test_west_oakland_osm_bz2_builds_a_foot_graph(oakland: Path, tmp_path: Path) -> None:
    G = read_osm_graph(oakland)
    assert len(G) > 50 and G.number_of_edges() > 100
    res = build_groundmap(
        G,
        out_dir=tmp_path,
        fire="oakland",
        perimeter=None,
        clip_bbox_wsen=None,
        flat=True,
        from_xml=True,
        progress=False,
    )
    gm = load_groundmap(tmp_path)
    # buildings and other untagged ways are not roads
    classes = gm.meta["highway_classes"]
    assert "" not in classes and {"residential", "footway"} <= set(classes)
    assert gm.n_nodes == res.counts["nodes"] and gm.n_arcs == 2 * gm.n_edges
    assert gm.meta["flat"] and np.all(gm.edge_gain_fwd_m == 0)
    walk = build_groundmap(
        G,
        out_dir=tmp_path / "drive",
        fire="oakland",
        perimeter=None,
        clip_bbox_wsen=None,
        network="drive",
        flat=True,
        from_xml=True,
        progress=False,
    )
    assert "footway" not in walk.meta["highway_classes"]


def test_overpass_json_reads_like_the_same_xml(oakland: Path, tmp_path: Path) -> None:
    js = tmp_path / "overpass.json"
    js.write_text(json.dumps(_overpass_json_of(oakland)))
    a, b = read_osm_graph(oakland), read_osm_graph(js)
    assert (len(a), a.number_of_edges()) == (len(b), b.number_of_edges())
    assert set(a.nodes) == set(b.nodes)


def test_osm_pbf_reads_like_the_same_xml(oakland: Path, tmp_path: Path) -> None:
    osmium = pytest.importorskip("osmium")
    pbf = tmp_path / "west-oakland.osm.pbf"
    with osmium.SimpleWriter(str(pbf)) as w:  # the same data, written as PBF by libosmium
        for obj in osmium.FileProcessor(str(oakland)):
            if obj.is_node():
                w.add_node(obj)
            elif obj.is_way():
                w.add_way(obj)
    a, b = read_osm_graph(oakland), read_osm_graph(pbf)
    assert (len(a), a.number_of_edges()) == (len(b), b.number_of_edges())
    assert set(a.nodes) == set(b.nodes)


def test_graph_edge_lengths_follow_the_geometry(tmp_path: Path) -> None:
    G = read_osm_graph(PARADISE_2KM)
    build_groundmap(
        G,
        out_dir=tmp_path,
        fire="paradise",
        perimeter=load_fire("paradise", at="09:00"),
        clip_bbox_wsen=None,
        flat=True,
        progress=False,
    )
    gm = load_groundmap(tmp_path)
    chord = haversine_m_vec(
        gm.node_lat_deg[gm.edge_u],
        gm.node_lon_deg[gm.edge_u],
        gm.node_lat_deg[gm.edge_v],
        gm.node_lon_deg[gm.edge_v],
    )
    assert np.all(gm.edge_length_m >= chord - 1e-6)
    # close to osmnx's own lengths of the same (undirected) edges
    total_osmnx = sum(d["length"] for u, v, d in G.edges(data=True) if u < v) + sum(
        d["length"] for u, v, d in G.edges(data=True) if u > v and not G.has_edge(v, u)
    )
    assert gm.edge_length_m.sum() == pytest.approx(total_osmnx, rel=0.02)
    # geometry starts at edge_u and ends at edge_v
    a, b = gm.geom_offsets[:-1], gm.geom_offsets[1:] - 1
    np.testing.assert_array_equal(gm.geom_lat_deg[a], gm.node_lat_deg[gm.edge_u])
    np.testing.assert_array_equal(gm.geom_lon_deg[b], gm.node_lon_deg[gm.edge_v])
    bb = gm.edge_bbox_deg  # stored in the artifact
    for k, lo_lat in ((0, gm.geom_lon_deg), (1, gm.geom_lat_deg)):
        assert np.all(bb[:, k] == np.minimum.reduceat(lo_lat, gm.geom_offsets[:-1]))
    assert np.all(bb[:, 2] >= np.maximum(gm.node_lon_deg[gm.edge_u], gm.node_lon_deg[gm.edge_v]))
    fc = json.loads((tmp_path / "groundmap.geojson").read_text())
    lines = [f for f in fc["features"] if f["geometry"]["type"] == "LineString"]
    assert len(lines) == gm.meta["counts"]["pruned_edges_kept"] < gm.n_edges
    assert fc["features"][-1]["properties"]["role"] == "fire"


def test_clip_to_fire_bbox_plus_buffer() -> None:
    G = read_osm_graph(PARADISE_2KM)
    # a small fire in the middle of the town
    sq = Polygon([(-121.612, 39.760), (-121.605, 39.760), (-121.605, 39.765), (-121.612, 39.765)])
    fire = Perimeter(fire="t", geometry=as_multipolygon(sq), version_id="t", source="test")
    box = buffered_bbox(fire.bbox_wsen, 500.0)
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        res = build_groundmap(
            G,
            out_dir=d,
            fire="paradise",
            perimeter=fire,
            clip_bbox_wsen=box,
            flat=True,
            progress=False,
        )
        gm = load_groundmap(d)
    w, s, _e, n = box
    assert gm.n_nodes < len(G) and res.counts["clipped_nodes"] < len(G)
    assert gm.node_lon_deg.min() >= w and gm.node_lat_deg.max() <= n
    # 500 m grows the box by 500 m on each side
    assert (fire.bbox_wsen[1] - s) * 111_195 == pytest.approx(500, rel=0.01)


def _write_dem(
    path: Path, bbox: tuple[float, float, float, float], fn, crs: str = "EPSG:4326"
) -> Path:  # type: ignore[no-untyped-def]
    import rasterio
    from pyproj import Transformer
    from rasterio.transform import from_origin

    w, s, e, n = bbox
    if crs == "EPSG:4326":
        res, x0, y0 = 1 / 3600, w - 0.005, n + 0.005
        cols, rows = int((e - w + 0.01) / res), int((n - s + 0.01) / res)
        xs = x0 + (np.arange(cols) + 0.5) * res
        ys = y0 - (np.arange(rows) + 0.5) * res
        lon, lat = np.meshgrid(xs, ys)
    else:
        tr = Transformer.from_crs("EPSG:4326", crs, always_xy=True)
        (x_w, x_e), (y_s, y_n) = tr.transform([w - 0.005, e + 0.005], [s - 0.005, n + 0.005])
        res, x0, y0 = 30.0, x_w, y_n
        cols, rows = int((x_e - x_w) / res), int((y_n - y_s) / res)
        xx, yy = np.meshgrid(x0 + (np.arange(cols) + 0.5) * res, y0 - (np.arange(rows) + 0.5) * res)
        lon, lat = Transformer.from_crs(crs, "EPSG:4326", always_xy=True).transform(xx, yy)
    h = fn(np.asarray(lat), np.asarray(lon))
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=cols,
        height=rows,
        count=1,
        dtype="float64",
        crs=crs,
        transform=from_origin(x0, y0, res, res),
    ) as ds:
        ds.write(h, 1)
    return path


@pytest.mark.parametrize("crs", ["EPSG:4326", "EPSG:32610"])
def test_dem_gain_on_a_tilted_plane(tmp_path: Path, crs: str) -> None:
    """On a plane rising 5 m per 100 m north, each edge climbs exactly its northward run x 0.05."""
    G = read_osm_graph(PARADISE_2KM)
    lat = [float(d["y"]) for _, d in G.nodes(data=True)]
    lon = [float(d["x"]) for _, d in G.nodes(data=True)]
    box = (min(lon), min(lat), max(lon), max(lat))
    lat0 = box[1]
    dem = _write_dem(
        tmp_path / "plane.tif", box, lambda la, lo: 100.0 + 0.05 * (la - lat0) * 111_195.0, crs
    )
    build_groundmap(
        G,
        out_dir=tmp_path / "a",
        fire="p",
        perimeter=None,
        clip_bbox_wsen=None,
        dem=dem,
        progress=False,
    )
    gm = load_groundmap(tmp_path / "a")
    assert gm.meta["elevation"] == "dem:plane.tif"
    h = 100.0 + 0.05 * (gm.node_lat_deg - lat0) * 111_195.0
    np.testing.assert_allclose(gm.node_elev_m, h, atol=0.3 if crs == "EPSG:4326" else 1.0)
    # net climb u -> v equals the height difference whatever the path's wiggles
    np.testing.assert_allclose(
        gm.edge_gain_fwd_m - gm.edge_gain_rev_m,
        h[gm.edge_v] - h[gm.edge_u],
        atol=0.6 if crs == "EPSG:4326" else 2.0,
    )


def test_sampled_gain_counts_a_ridge_the_end_points_miss() -> None:
    # one 1 km east-west edge over a 50 m ridge, both ends at the same height
    lat = np.array([39.75, 39.75])
    lon = np.array([-121.62, -121.62 + 1000 / (111_195 * math.cos(math.radians(39.75)))])
    s_lat, _s_lon, off, frac = densify(
        lat,
        lon,
        np.array([0, 2]),
        sample_m=10.0,
        m_per_deg_lat=111_195.0,
        m_per_deg_lon=111_195.0 * math.cos(math.radians(39.75)),
    )
    assert len(s_lat) in (101, 102) and frac[0] == 0 and frac[-1] == pytest.approx(1.0)
    h = 50.0 * np.sin(np.pi * frac)
    up, down = climbs_m(h, off)
    assert up[0] == pytest.approx(50.0, abs=0.1) and down[0] == pytest.approx(50.0, abs=0.1)


def test_dem_that_misses_the_map_is_refused(tmp_path: Path) -> None:
    dem = _write_dem(
        tmp_path / "la.tif", (-118.6, 34.0, -118.55, 34.05), lambda la, lo: la * 0 + 10.0
    )
    with pytest.raises(ElevationError, match="does not cover"):
        DemElevation(dem).heights_m(np.array([39.75]), np.array([-121.6]))
    bad = tmp_path / "bad.tif"
    bad.write_bytes(b"not a tiff")
    with pytest.raises(ElevationError, match="rasterio"):
        DemElevation(bad)


def test_no_elevation_without_flat_names_what_to_supply(tmp_path: Path) -> None:
    G = read_osm_graph(PARADISE_2KM)
    with pytest.raises(MissingDataError, match=r"--dem FILE.*--flat"):
        build_groundmap(
            G, out_dir=tmp_path, fire="p", perimeter=None, clip_bbox_wsen=None, progress=False
        )


def test_graph_node_elevations_are_used(tmp_path: Path) -> None:
    G = read_osm_graph(PARADISE_2KM)
    for _n, d in G.nodes(data=True):
        d["elevation"] = 500.0 + (float(d["y"]) - 39.74) * 10_000
    build_groundmap(
        G, out_dir=tmp_path, fire="p", perimeter=None, clip_bbox_wsen=None, progress=False
    )
    gm = load_groundmap(tmp_path)
    assert gm.meta["elevation"] == "nodes"
    dh = gm.node_elev_m[gm.edge_v] - gm.node_elev_m[gm.edge_u]
    np.testing.assert_allclose(gm.edge_gain_fwd_m, np.maximum(dh, 0), atol=1e-6)


@pytest.mark.parametrize(
    "name,content,match",
    [
        ("roads.osm.pbf", b"\x00\x00\x00\x09garbage", "PBF"),
        ("roads.osm", b"<osm><node id='1' lat='x'", "not readable as OSM XML"),
        ("roads.graphml.gz", b"not gzip", "gzip"),
        ("roads.json", b'{"elements": []}', "no road network"),
        ("roads.json", b"[1, 2]", "not an Overpass"),
        ("roads.shp", b"", "unknown OSM file type"),
    ],
)
def test_bad_osm_files_get_clear_errors(
    tmp_path: Path, name: str, content: bytes, match: str
) -> None:
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(OSMReadError, match=match):
        read_osm_graph(p)


def test_missing_osm_file(tmp_path: Path) -> None:
    with pytest.raises(MissingDataError, match="no such OSM file"):
        read_osm_graph(tmp_path / "nope.osm")


def test_artifact_errors(tmp_path: Path) -> None:
    with pytest.raises(MissingDataError, match="groundmap build"):
        load_groundmap(tmp_path)
    (tmp_path / "groundmap.npz").write_bytes(b"junk")
    (tmp_path / "groundmap.json").write_text(json.dumps({"format": "aeroresq-groundmap/1"}))
    with pytest.raises(GroundMapError, match="npz"):
        load_groundmap(tmp_path)
    (tmp_path / "groundmap.json").write_text(json.dumps({"format": "other/9"}))
    with pytest.raises(GroundMapError, match="rebuild"):
        load_groundmap(tmp_path)


def test_download_request_is_the_fires_bbox_plus_buffer() -> None:
    box = buffered_bbox(load_fire("kenneth").bbox_wsen, 3000.0)
    req = download_request(box, "walk")
    assert req["network_type"] == "walk" and req["bbox"] == box
    w, s, e, n = req["bbox"]
    sw, ss, se, sn = fire_info("kenneth").bbox_wsen  # the study box is the same perimeter + 3 km
    assert (w, s, e, n) == pytest.approx((sw, ss, se, sn), abs=0.003)
    with pytest.raises(InputError):
        download_request(box, "bike")


def test_cli_download_dry_run_prints_the_request(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    rc = main(
        [
            "gs",
            "groundmap",
            "build",
            "--fire",
            "eaton",
            "--download",
            "--dry-run",
            "--network",
            "walk",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    req = json.loads(capsys.readouterr().out)["osmnx.graph_from_bbox"]
    assert req["network_type"] == "walk"
    assert req["bbox"][0] < load_fire("eaton").bbox_wsen[0]


def test_cli_without_osm_for_kenneth_names_the_file_to_supply(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    rc = main(["gs", "groundmap", "build", "--fire", "kenneth", "--out", str(tmp_path)])
    assert rc == 2
    err = capsys.readouterr().err
    w, _s, _e, n = fire_info("kenneth").bbox_wsen
    assert (
        f"W={w}" in err
        and f"N={n}" in err
        and "study_area_bboxes.geojson" in err
        and "--osm" in err
    )


def test_cli_build_prints_before_and_after(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    gz = tmp_path / "g.graphml.gz"
    gz.write_bytes(PARADISE_2KM.read_bytes())
    with gzip.open(gz) as fh:
        assert fh.read(5) == b"<?xml"
    rc = main(
        [
            "gs",
            "groundmap",
            "build",
            "--fire",
            "paradise",
            "--at",
            "10:00",
            "--osm",
            str(gz),
            "--flat",
            "--prune-buffer-m",
            "20",
            "--quiet",
            "--out",
            str(tmp_path / "out"),
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    meta = json.loads((tmp_path / "out" / "groundmap.json").read_text())
    c = meta["counts"]
    assert f"{c['pruned_nodes_kept']:,} nodes" in out and f"{c['nodes']:,} nodes" in out
    assert c["pruned_nodes_kept"] < c["nodes"] and meta["prune_buffer_m"] == 20
    assert "WARNING: flat" in out
