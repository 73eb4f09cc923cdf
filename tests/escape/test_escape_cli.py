"""The route command's --json contract, the README main job, ad-hoc inputs, and the routes benchmark."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.escape import GroundMap, SafeZone
from companion.escape.modes import FOOT_SPEED_MPS
from companion.escape.safezones import safe_zones_to_geojson
from groundstation.cli import main
from groundstation.groundmap import PARADISE_2KM
from groundstation.groundmap.bench import bench, synthetic_grid
from missions.fires import load_fire
from missions.geodesy import haversine_m
from missions.perimeter import Perimeter, write_perimeter_geojson

KEYS = {
    "route",
    "length_m",
    "gain_m",
    "cost",
    "mode",
    "travel_time_s",
    "safe_zone",
    "planner",
    "elapsed_ms",
}


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("cache")


@pytest.fixture()
def cache(cache_dir: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """One ground-map cache for this module's commands (each builds once, then reuses)."""
    monkeypatch.setenv("AERORESQ_CACHE", str(cache_dir))
    return cache_dir


@pytest.fixture()
def adhoc(tmp_path: Path, hull_zones: list[SafeZone], fire10: Perimeter) -> list[str]:
    per = tmp_path / "fire.geojson"
    write_perimeter_geojson([fire10], per)
    safe = tmp_path / "safe.geojson"
    safe.write_text(json.dumps(safe_zones_to_geojson(hull_zones)))
    return ["--perimeter", str(per), "--osm", str(PARADISE_2KM), "--safe", str(safe)]


def test_route_json_contract_on_adhoc_inputs(
    capsys: pytest.CaptureFixture[str], cache: Path, adhoc: list[str]
) -> None:
    for planner in ("fast", "paper"):
        rc = main(
            ["gs", "route", *adhoc, "--from", "39.7596,-121.6219", "--planner", planner, "--json"]
        )
        assert rc == 0
        out = json.loads(capsys.readouterr().out)
        assert set(out) == KEYS
        assert out["planner"] == planner
        assert out["route"][0] == [39.7596, -121.6219]
        assert set(out["safe_zone"]) == {"id", "lat", "lon"}
        assert out["route"][-1] == [
            pytest.approx(out["safe_zone"]["lat"]),
            pytest.approx(out["safe_zone"]["lon"]),
        ]
        assert out["length_m"] > haversine_m(
            39.7596, -121.6219, out["safe_zone"]["lat"], out["safe_zone"]["lon"]
        )
        assert out["mode"] == "foot"
        assert out["travel_time_s"] == pytest.approx(out["length_m"] / FOOT_SPEED_MPS, rel=1e-4)
        assert out["cost"] == pytest.approx(out["travel_time_s"] + out["gain_m"], rel=1e-4)
        assert out["elapsed_ms"] >= 0
    assert [p.name.split("-")[0] for p in (cache / "groundmaps").iterdir()] == [
        "adhoc"
    ]  # built once, reused


def test_readme_main_job_draws_a_map(
    capsys: pytest.CaptureFixture[str],
    groundmap_cache: Path,
    monkeypatch: pytest.MonkeyPatch,
    tmp_path: Path,
) -> None:
    # The shipped Paradise map: the session's cache builds it once for every test that needs it.
    monkeypatch.setenv("AERORESQ_CACHE", str(groundmap_cache))
    png = tmp_path / "out" / "route.png"
    rc = main(
        [
            "gs",
            "route",
            "--fire",
            "paradise",
            "--at",
            "08:30",
            "--from",
            "39.7596,-121.6219",
            "--map",
            str(png),
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "safe zone" in out and "ETA" in out
    assert png.stat().st_size > 20_000 and png.read_bytes()[:4] == b"\x89PNG"
    html = tmp_path / "route.html"
    assert (
        main(["gs", "route", "--fire", "paradise", "--at", "08:30", "--map", str(html), "--json"])
        == 0
    )
    assert "<svg" not in html.read_text()[:50] and "data:image/svg+xml;base64," in html.read_text()


def test_route_errors_are_clear(
    capsys: pytest.CaptureFixture[str], cache: Path, adhoc: list[str]
) -> None:
    assert main(["gs", "route", *adhoc, "--from=-121.6,39.76"]) == 2
    assert "swap" in capsys.readouterr().err
    assert main(["gs", "route", *adhoc, "--from", "39.9,-121.6", "--max-snap-m", "200"]) == 2
    assert "outside this ground map" in capsys.readouterr().err
    assert main(["gs", "route", "--perimeter", adhoc[1], "--from", "39.76,-121.6"]) == 2
    assert "--osm" in capsys.readouterr().err
    assert main(["gs", "route", "--fire", "kenneth", "--from", "34.17,-118.68"]) == 2
    assert "no OSM road graph is shipped for kenneth" in capsys.readouterr().err


def test_routes_benchmark_reports_every_planner(
    gm2km: GroundMap, hull_zones: list[SafeZone]
) -> None:
    fire = load_fire("paradise", at="09:00")
    res = bench(
        gm2km, fire, hull_zones, n=25, versions=[load_fire("paradise", at="10:00")], progress=False
    )
    for k in ("fast", "paper", "networkx"):
        assert set(res[k]) == {"p50_ms", "p99_ms", "cpu_p50_ms", "cpu_p99_ms", "n"}
        assert res[k]["n"] + res["no_route"][k] == 25
    assert res["no_route"]["fast"] == res["no_route"]["paper"] == res["no_route"]["networkx"]
    assert res["graph"] == res["graph"] | {"nodes": gm2km.n_nodes, "edges": gm2km.n_edges}
    assert res["rebuild_ms"]["versions"] == 1


def test_synthetic_grid_is_road_like() -> None:
    gm, fire, zones = synthetic_grid(2500, seed=1)
    assert gm.n_nodes == 2500 and 0.8 * 2 * 50 * 49 < gm.n_edges < 0.9 * 2 * 50 * 49
    assert len(zones) == 16 and fire.area_acres > 0
    res = bench(gm, fire, zones, n=10, progress=False)
    assert res["fast"]["n"] == res["paper"]["n"] == 10
