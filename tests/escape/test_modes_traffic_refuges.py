"""Travel modes, car speeds, traffic, refuges and slope climb on the real Paradise 8 km map."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.escape import GroundMap, NoEscapeRoute, load_groundmap, load_safe_zones
from companion.escape.congestion import TrafficLoad
from companion.escape.modes import CONNECTOR_SPEED_MPS, FOOT_SPEED_MPS, edge_speeds_kph
from companion.escape.planners import make_planner
from groundstation.groundmap.cache import ensure_groundmap
from missions.fires import fire_versions, safe_zones_path


@pytest.fixture(scope="module")
def gm(groundmap_cache: Path) -> GroundMap:
    return load_groundmap(
        ensure_groundmap("paradise", cache_dir=groundmap_cache, progress=False)
    ).warm()


def _origins(gm: GroundMap, n: int, seed: int) -> list[tuple[float, float]]:
    idx = np.random.default_rng(seed).choice(gm.n_nodes, size=n, replace=False)
    return [(float(gm.node_lat_deg[i]), float(gm.node_lon_deg[i])) for i in idx]


def test_shipped_map_has_slope_climb_and_osm_speeds(gm: GroundMap) -> None:
    assert gm.meta["elevation"].startswith("slope:")
    # the slope bound is undirected: the same both ways, and > 0 on a hilly town
    assert np.array_equal(gm.edge_gain_fwd_m, gm.edge_gain_rev_m)
    assert gm.edge_gain_fwd_m.sum() > 0.02 * gm.edge_length_m.sum()
    assert np.all(gm.edge_gain_fwd_m <= gm.edge_length_m * np.tan(np.radians(60)) + 1e-6)
    assert np.isfinite(gm.edge_speed_kph).all()
    classes = gm.meta["highway_classes"]
    trunk = gm.edge_highway == classes.index("trunk")
    res = gm.edge_highway == classes.index("residential")
    assert gm.edge_speed_kph[trunk].mean() > gm.edge_speed_kph[res].mean()


def test_car_travel_time_uses_edge_speeds(gm: GroundMap) -> None:
    zones = load_safe_zones(safe_zones_path("paradise"))
    car = make_planner("fast", gm, zones, mode="car", beta=0.0)
    foot = make_planner("fast", gm, zones, mode="foot", beta=0.0)
    speeds = edge_speeds_kph(gm) / 3.6
    n = 0
    for la, lo in _origins(gm, 30, seed=1):
        rc, rf = car.route(la, lo), foot.route(la, lo)
        e = np.asarray(rc.edges)
        assert len(e) > 0
        connector_m = rc.length_m - gm.edge_length_m[e].sum()
        expect = (gm.edge_length_m[e] / speeds[e]).sum() + connector_m / CONNECTOR_SPEED_MPS
        assert rc.eta_s == pytest.approx(expect, rel=1e-9)
        assert rf.eta_s == pytest.approx(rf.length_m / FOOT_SPEED_MPS, rel=1e-9)
        assert rc.eta_s < rf.eta_s
        n += 1
    assert n == 30


def test_no_route_goes_to_a_burnt_refuge(gm: GroundMap) -> None:
    zones = load_safe_zones(safe_zones_path("paradise"))
    refuges = {z.id for z in zones if z.kind == "refuge"}
    v = {p.version_id: p for p in fire_versions("paradise")}["camp-nist@09:00"]
    for mode in ("foot", "car"):
        p = make_planner("fast", gm, zones, mode=mode, perimeter=v, buffer_m=200.0)
        closed = set(p.unusable_zones) & refuges
        assert closed >= {"tra02", "tra03", "tra04"}
        assert {p.unusable_zones[z] for z in closed} == {"inside the fire (+ buffer)"}
        got = set()
        for la, lo in _origins(gm, 120, seed=2):
            try:
                got.add(p.route(la, lo).safe_zone.id)
            except NoEscapeRoute:
                continue
        assert got and not (got & closed)
        assert "tra01" in got  # the open refuge (Bille Park) is used


def test_congestion_moves_later_cars_to_another_exit(gm: GroundMap) -> None:
    exits = [z for z in load_safe_zones(safe_zones_path("paradise")) if z.kind == "exit"]
    traffic = TrafficLoad(gm, window_s=1800.0)
    p = make_planner("fast", gm, exits, mode="car", traffic=traffic)
    la, lo = 39.7596, -121.6219  # central Paradise
    first = p.route(la, lo).safe_zone.id
    zones_seen = []
    for i in range(1000):  # ~900 cars in 30 min fill the Skyway's two lanes (BPR)
        p.refresh_traffic(float(i))
        r = p.route(la, lo)
        zones_seen.append(r.safe_zone.id)
        traffic.add(r.edges, t_s=float(i))
    assert zones_seen[0] == first
    assert len(set(zones_seen)) >= 2, "load-aware cars never left the first exit"
    assert zones_seen[:100] == [first] * 100  # light traffic: the free-flow best
    assert sum(z != first for z in zones_seen[-100:]) >= 20  # jammed: spread to other exits
    # and without the load every car takes the first exit
    plain = make_planner("fast", gm, exits, mode="car")
    assert {plain.route(la, lo).safe_zone.id for _ in range(3)} == {first}


def test_beta_changes_a_route(gm: GroundMap) -> None:
    zones = load_safe_zones(safe_zones_path("paradise"))
    flat = make_planner("fast", gm, zones, mode="foot", beta=0.0)
    hilly = make_planner("fast", gm, zones, mode="foot", beta=20.0)
    changed = 0
    for la, lo in _origins(gm, 40, seed=4):
        a, b = flat.route(la, lo), hilly.route(la, lo)
        assert b.gain_m <= a.gain_m + 1e-6  # climbing is what beta prices
        assert a.length_m <= b.length_m + 1e-6
        changed += a.node_ids != b.node_ids
    assert changed >= 3


def test_attribution_names_the_terrain_copy() -> None:
    text = (Path(__file__).parents[2] / "missions/data/ATTRIBUTION.md").read_text()
    assert "paradise_landfire_slope_30m.npz" in text and "LANDFIRE" in text


def test_no_route_classes_outside_map_and_few_safe_places(gm: GroundMap) -> None:
    from sitl.evacuate.trapped import classify_no_route

    zones = load_safe_zones(safe_zones_path("paradise"))
    vs = {p.version_id: p for p in fire_versions("paradise")}
    pts = [(39.8083, -121.4544), (39.7596, -121.6219)]  # Concow (off the map), central Paradise
    got = classify_no_route(
        pts,
        groundmap=gm,
        zones=zones,
        fire=vs["camp-nist@09:00"],
        earlier=vs["camp-nist@08:30"],
        buffer_m=200.0,
    )
    assert got["people"] == 2 and got["classes"]["outside_map"] == 1
    assert sum(got["classes"].values()) == got["no_route"]


def test_safe_zone_kind_and_capacity_are_checked() -> None:
    from companion.escape import SafeZoneError, safe_zones_from_geojson

    def fc(**props: object) -> dict[str, object]:
        return {
            "type": "FeatureCollection",
            "features": [
                {
                    "type": "Feature",
                    "geometry": {"type": "Point", "coordinates": [-121.6, 39.7]},
                    "properties": {"id": "a", **props},
                }
            ],
        }

    z = safe_zones_from_geojson(fc(kind="refuge", capacity=75))[0]
    assert (z.kind, z.capacity) == ("refuge", 75)
    assert safe_zones_from_geojson(fc())[0].kind == "exit"
    with pytest.raises(SafeZoneError, match="kind must be"):
        safe_zones_from_geojson(fc(kind="shelter"))
    with pytest.raises(SafeZoneError, match="capacity"):
        safe_zones_from_geojson(fc(capacity=-3))
    shipped = load_safe_zones(safe_zones_path("paradise"))
    assert {z.kind for z in shipped} == {"refuge", "exit"}
    assert sum(z.kind == "refuge" for z in shipped) == 4
