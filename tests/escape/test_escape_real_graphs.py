"""The same agreement on the shipped 8 km Paradise and Palisades graphs with their committed safe zones."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.escape import (
    NoEscapeRoute,
    PaperPlanner,
    load_groundmap,
    load_safe_zones,
    make_planner,
)
from groundstation.groundmap import ensure_groundmap
from missions.fires import fire_versions, safe_zones_path

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("fire", ["paradise", "palisades"])
def test_fast_equals_min_per_zone_astar_on_shipped_graph(fire: str, groundmap_cache: Path) -> None:
    gm = load_groundmap(ensure_groundmap(fire, cache_dir=groundmap_cache, progress=False))
    zones = load_safe_zones(safe_zones_path(fire))
    versions = fire_versions(fire)
    rng = np.random.default_rng(1)
    fast = make_planner("fast", gm, zones, perimeter=versions[0])
    paper = make_planner("paper", gm, zones, perimeter=versions[0])
    assert isinstance(paper, PaperPlanner)
    routed = 0
    for v in (versions[0], versions[len(versions) // 2]):
        fast.update_fire(v)
        paper.update_fire(v)
        for i in rng.choice(gm.n_nodes, 60, replace=False):
            la, lo = float(gm.node_lat_deg[i]) + 2e-4, float(gm.node_lon_deg[i])
            per_zone = [
                r.cost for z in zones if (r := paper.route_to_zone(la, lo, z.id)) is not None
            ]
            try:
                r = fast.route(la, lo)
            except NoEscapeRoute:
                assert per_zone == []
                continue
            assert r.cost == pytest.approx(min(per_zone), rel=1e-6)
            routed += 1
    assert routed > 40
